"""The wrench's reference point: the moment about the TCP, in base axes, everywhere.

A tool whose TCP is offset from the flange (and so from the F/T sensor) and a lateral force at the
TCP: the sensor reads a moment r x F about its own origin; moved to the TCP the moment vanishes. The
leader's force feedback J^T F with that wrench equals the joint torques the force produces (virtual
work, by finite differences of the TCP position): with the moment about the flange it would not.
"""

import numpy as np
import pinocchio as pin
import pytest

from actors.leader import feedback_torque
from core.follower import FollowerController
from core.robot import HOME_Q, Kinematics
from core.safety import SafetyLimits
from core.se3 import WrenchAtTcp

TOOL = pin.SE3(np.eye(3), np.array([0.03, 0.0, 0.15]))  # flange -> TCP: 15 cm long, 3 cm off-axis
FORCE_TCP = np.array([6.0, -4.0, 0.0])  # lateral, in TCP (= sensor) axes


def sensor_reading() -> np.ndarray:
    """What a flange sensor reads for FORCE_TCP acting at the TCP: the force and r x F."""
    r = TOOL.translation
    return np.concatenate([FORCE_TCP, np.cross(r, FORCE_TCP)])


def test_moving_the_wrench_to_the_tcp_removes_the_lever_arm():
    w_s = sensor_reading()
    assert np.linalg.norm(w_s[3:]) > 0.5  # the lever arm matters here
    w_tcp = WrenchAtTcp(TOOL).tcp(w_s)
    np.testing.assert_allclose(w_tcp, np.concatenate([FORCE_TCP, np.zeros(3)]), atol=1e-12)
    rot = pin.exp3(np.array([0.3, -0.2, 1.0]))
    np.testing.assert_allclose(WrenchAtTcp(TOOL).base(w_s, rot), np.concatenate([rot @ FORCE_TCP, np.zeros(3)]), atol=1e-12)


class _StillArm:
    """An arm at HOME_Q whose sensor reads `wrench` (the follower's backend interface)."""

    def __init__(self, wrench: np.ndarray) -> None:
        self._w = wrench

    def q(self) -> np.ndarray:
        return HOME_Q.copy()

    def wrench(self) -> np.ndarray:
        return self._w

    def command(self, q: np.ndarray) -> None:
        pass

    def step(self) -> None:
        pass


def test_the_follower_publishes_the_wrench_about_the_tcp_and_the_leader_feedback_agrees():
    arm = _StillArm(sensor_reading())
    c = FollowerController(arm, TOOL, SafetyLimits(force_limit_n=1e3), 0.0)
    for k in range(2000):  # the F/T filter settles on the constant reading
        c.step(k * c.dt, watchdog=False)
    rot = Kinematics(TOOL).fk(HOME_Q).rotation
    f_base = rot @ FORCE_TCP
    np.testing.assert_allclose(c.wrench_base, np.concatenate([f_base, np.zeros(3)]), atol=1e-6)
    # Virtual work: tau_i = F . d p_tcp / d q_i (a pure force at the TCP point).
    kin = Kinematics(TOOL)
    eps = 1e-7
    tau_fd = np.array(
        [f_base @ (kin.fk(HOME_Q + eps * e).translation - kin.fk(HOME_Q - eps * e).translation) / (2 * eps) for e in np.eye(6)]
    )
    tau = feedback_torque(kin, HOME_Q, c.wrench_base, gain=1.0)
    np.testing.assert_allclose(tau, tau_fd, atol=1e-5)
    # The old convention (moment about the flange, base axes) renders a different, wrong torque.
    w_s = sensor_reading()
    flange_moment = np.concatenate([rot @ w_s[:3], rot @ w_s[3:]])
    assert np.abs(feedback_torque(kin, HOME_Q, flange_moment, gain=1.0) - tau_fd).max() > 0.3


def test_a_graver_controller_fault_renames_the_stop_a_lesser_one_does_not():
    c = FollowerController(_StillArm(np.zeros(6)), TOOL, SafetyLimits(force_limit_n=1e3), 0.0)
    c.arm_fault("script_stopped")  # the program's stop seen on one package, the e-stop's bits on the next
    assert c.fault == "script_stopped" and c.gate.stopped
    c.arm_fault("emergency_stop")
    assert c.fault == "emergency_stop"
    c.arm_fault("protective_stop")  # the stop goes on: an emergency stop stays one
    c.arm_fault("disconnected")
    assert c.fault == "emergency_stop" and c.gate.stopped
    with pytest.raises(ValueError, match="'ok' is not one of"):
        c.arm_fault("ok")
