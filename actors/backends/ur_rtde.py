"""The real UR5e follower through RTDE (SDU's `ur_rtde`): servoJ at 500 Hz. UNTESTED ON HARDWARE.

No robot is reachable from where this project is developed: the backend runs against
`tools/ur_emulator.py`, a UR e-Series controller whose robot is the simulated UR5e, through the
real ur_rtde 1.6.5 client (tests/test_ur_emulator.py); a real controller has never driven it. Try it
first with the robot in reduced mode and a hand on the e-stop.

Set-up expected on the robot: the TCP configured as the flange (all zero) so that
`getActualTCPForce()` is the wrench at the flange, in base axes; the payload set to the tool's mass,
so the controller's own gravity compensation matches. `zeroFtSensor()` runs once at start, with the
tool in free space.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from core.robot import Kinematics
from core.timing import CONTROL_RATE_HZ

SERVOJ_LOOKAHEAD_S = 0.1  # ur_rtde defaults: lookahead 0.03-0.2 s, gain 100-2000
SERVOJ_GAIN = 300
# The RTDE outputs the backend reads (names as ur_rtde's receive interface knows them).
RECEIVED = ["actual_q", "actual_TCP_force", "robot_status_bits", "safety_status_bits", "runtime_state"]


def ur_tool_offset(tcp_z_m: float = 0.08) -> pin.SE3:
    """Flange -> TCP of the real tool (a straight tool along the flange's z axis)."""
    return pin.SE3(np.eye(3), np.array([0.0, 0.0, tcp_z_m]))


def flange_wrench_from_base(wrench_base: np.ndarray, rot_base_flange: np.ndarray) -> np.ndarray:
    """RTDE's TCP force (flange origin, base axes) into the sensor frame FDCC expects (flange axes)."""
    w = np.asarray(wrench_base, float)
    return np.concatenate([rot_base_flange.T @ w[:3], rot_base_flange.T @ w[3:]])


class UrRtdeArm:
    """The `ArmBackend` of core/follower.py for a real UR e-Series arm."""

    def __init__(self, robot_ip: str, rate_hz: float = CONTROL_RATE_HZ) -> None:
        if not robot_ip:
            raise ValueError("follower backend ur_rtde needs robot_ip (e.g. 192.168.1.10)")
        try:
            import rtde_control
            import rtde_receive
        except ImportError as exc:
            raise RuntimeError("the ur_rtde backend needs the ur-rtde package: pip install 'hasten[ur]'") from exc
        self.dt = 1.0 / rate_hz
        self.control = rtde_control.RTDEControlInterface(robot_ip, rate_hz)
        # Only what this backend reads (the default asks for every output the client knows).
        self.receive = rtde_receive.RTDEReceiveInterface(robot_ip, rate_hz, RECEIVED)
        self.kin = Kinematics()
        if not self.control.zeroFtSensor():
            self.close()
            raise RuntimeError(
                f"{robot_ip}: zeroFtSensor failed (is the controller's program running, the arm out of a protective stop?)"
            )

    def q(self) -> np.ndarray:
        return np.array(self.receive.getActualQ())

    def wrench(self) -> np.ndarray:
        q = self.q()
        rot = self.kin.fk(q, "flange_site").rotation
        return flange_wrench_from_base(np.array(self.receive.getActualTCPForce()), rot)

    def command(self, q: np.ndarray) -> None:
        self.control.servoJ(list(map(float, q)), 0.0, 0.0, self.dt, SERVOJ_LOOKAHEAD_S, SERVOJ_GAIN)

    def step(self) -> None:
        """Nothing to advance: the follower actor's loop keeps the 500 Hz period."""

    def close(self) -> None:
        """Stop servoing and the control script, then disconnect both interfaces (whatever failed)."""
        try:
            self.control.servoStop()
            self.control.stopScript()
        finally:
            self.control.disconnect()
            self.receive.disconnect()
