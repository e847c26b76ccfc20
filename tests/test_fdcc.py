"""FDCC measured in the simulator: step response, static stiffness, contact force, speed effect."""

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from scipy.signal import butter, lfilter

from core.fdcc import Fdcc, FdccGains, WrenchFilter
from core.metrics import dtw
from core.robot import HOME_Q
from core.safety import SafetyLimits
from core.se3 import PoseTrajectory
from core.sim.demos import REF_RATE_HZ, min_jerk, tool_down_rotation
from core.sim.env import FtNoise, SimArm
from core.sim.playback import SimFollower
from core.sim.profile import IDEAL
from core.sim.scenes import HOLDER_SPRING_N_PER_M, build_scene

KC = FdccGains().stiffness[0]


def hold(position: np.ndarray, seconds: float) -> PoseTrajectory:
    n = int(seconds * REF_RATE_HZ)
    return PoseTrajectory(np.repeat(position[None], n, 0), np.repeat(tool_down_rotation()[None], n, 0))


def follower(task: str, force_limit_n: float = SafetyLimits.force_limit_n) -> SimFollower:
    return SimFollower(SimArm(build_scene(task), IDEAL, FtNoise(0.0, 0.0)), limits=SafetyLimits(force_limit_n=force_limit_n))


def free_space_start(fol: SimFollower) -> np.ndarray:
    return fol.arm.scene.center + np.array([0.0, 0.0, 0.12])


def test_servo_follows_a_small_joint_step_within_milliseconds():
    fol = follower("peg-in-hole")
    q0 = fol.controller.kin.ik(fol.controller.kin.fk(HOME_Q), HOME_Q)
    for joint in range(6):
        fol.arm.reset(q0)
        q_cmd = q0.copy()
        q_cmd[joint] += 0.002
        fol.arm.command(q_cmd)
        for _ in range(6):  # 12 ms
            fol.arm.step()
        assert abs(fol.arm.q()[joint] - q_cmd[joint]) < 0.15 * 0.002, f"joint {joint} lags"


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_free_space_step_converges_without_overshoot(axis):
    fol = follower("peg-in-hole")
    start = free_space_start(fol)
    step = np.zeros(3)
    step[axis] = 0.02
    fol.execute(hold(start, 0.5))
    ex = fol.execute(hold(start + step, 2.0), start=False)
    travel = (ex.measured.positions - start)[:, axis] / 0.02
    assert travel[-1] == pytest.approx(1.0, abs=0.01)  # within 0.2 mm of the target
    assert travel.max() < 1.01  # overshoot below 1 % (0.2 mm): the paper's gains are over-damped
    # and the response is not a crawl: 90 % within 0.8 s (the virtual model runs 10x real time)
    assert np.argmax(travel > 0.9) / REF_RATE_HZ < 0.8


@pytest.mark.parametrize("direction", [(1, 0, 0), (0, 1, 0), (0, 0, 1)])
def test_static_stiffness_matches_kc(direction):
    fol = follower("peg-in-hole")
    start = free_space_start(fol)
    fol.execute(hold(start, 0.5))
    force = 5.0 * np.array(direction, float)
    fol.arm.data.xfrc_applied[mujoco.mj_name2id(fol.arm.model, mujoco.mjtObj.mjOBJ_BODY, "tool"), :3] = force
    ex = fol.execute(hold(start, 3.0), start=False)
    moved = ex.measured.positions[-25:].mean(0) - start
    expected = force / KC  # 16.7 mm for 5 N at 300 N/m
    assert np.linalg.norm(moved - expected) < 0.05 * np.linalg.norm(expected)


def test_stiffness_is_in_the_tcp_frame():
    """Kc is given in the compliance (TCP) frame; the tool points down, so TCP x is world y."""
    gains = FdccGains(stiffness=(600.0, 300.0, 300.0, 100.0, 100.0, 100.0))
    fol = SimFollower(SimArm(build_scene("peg-in-hole"), IDEAL, FtNoise(0.0, 0.0)), gains=gains)
    tcp_x_in_world = fol.controller.kin.fk(HOME_Q).rotation[:, 0]
    assert abs(tcp_x_in_world[1]) == pytest.approx(1.0, abs=1e-3)
    start = free_space_start(fol)
    tool = mujoco.mj_name2id(fol.arm.model, mujoco.mjtObj.mjOBJ_BODY, "tool")
    for direction, k in (((0.0, 1.0, 0.0), 600.0), ((1.0, 0.0, 0.0), 300.0)):
        fol.execute(hold(start, 0.5))
        force = 5.0 * np.array(direction)
        fol.arm.data.xfrc_applied[tool, :3] = force
        ex = fol.execute(hold(start, 3.0), start=False)
        moved = ex.measured.positions[-25:].mean(0) - start
        assert np.linalg.norm(moved - force / k) < 0.05 * np.linalg.norm(force / k)
        fol.arm.data.xfrc_applied[tool, :3] = 0.0


def test_force_above_the_limit_is_a_protective_stop_and_the_arm_holds():
    fol = follower("peg-in-hole", force_limit_n=20.0)
    start = free_space_start(fol)
    fol.execute(hold(start, 0.5))
    fol.arm.data.xfrc_applied[mujoco.mj_name2id(fol.arm.model, mujoco.mjtObj.mjOBJ_BODY, "tool"), :3] = (25.0, 0, 0)
    ex = fol.execute(hold(start, 2.0), start=False)
    assert ex.protective_stop and ex.stop_index is not None
    assert len(ex.measured) == ex.stop_index + 1 < 100  # the run ended at the stop
    assert ex.peak_force_n > 20.0
    # Held: after the stop the virtual velocity is gone and the command is the measured pose.
    assert np.abs(fol.controller.fdcc.state.v).max() == 0.0


def test_pressing_into_the_board_matches_stiffness_in_series_with_the_holder_spring():
    fol = follower("flat-erase")
    surface = fol.arm.scene.center
    depth = 0.02
    fol.execute(hold(surface + np.array([0, 0, 0.03]), 0.5))
    ex = fol.execute(hold(surface - np.array([0, 0, depth]), 3.0), start=False)
    f_z = ex.forces[-25:, 2].mean()
    # The pad's weight (0.05 kg) preloads the spring-side by m g; tare removed it from the reading.
    k_h = HOLDER_SPRING_N_PER_M
    expected = KC * (depth + 0.05 * 9.81 / k_h) / (1 + KC / k_h)
    assert f_z == pytest.approx(expected, rel=0.05)
    assert f_z < 0.85 * KC * depth  # the spring matters: FDCC alone would give Kc * depth = 6 N


def _arc_reference(center: np.ndarray, seconds: float) -> PoseTrajectory:
    s = min_jerk(np.linspace(0, 1, int(seconds * REF_RATE_HZ)))
    ang = np.deg2rad(30) + np.deg2rad(120) * s
    pts = center + np.stack([0.12 * np.cos(ang), 0.12 * np.sin(ang) - 0.08, np.zeros_like(ang)], 1)
    return PoseTrajectory(pts, np.repeat(tool_down_rotation()[None], len(pts), 0))


def test_arc_at_10x_tracks_worse_than_at_1x():
    fol = follower("peg-in-hole")
    ref = _arc_reference(free_space_start(fol), 20.0)
    errors = {}
    for n in (1, 10):
        r = ref.downsample(n)
        errors[n] = dtw(fol.execute(r).measured.positions, r.positions).mean
    assert errors[1] < 0.001  # 1x: sub-millimetre
    assert errors[10] > 4 * errors[1]


def test_wrench_filter_matches_scipy_and_attenuates_noise():
    filt = WrenchFilter(cutoff_hz=10.0, rate_hz=500.0)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((2000, 6))
    filt.reset()
    y = np.array([filt(xi) for xi in x])
    b, a = butter(2, 10.0, fs=500.0)
    assert np.abs(y - lfilter(b, a, x, axis=0)).max() < 1e-12
    assert y[200:].std() < 0.3 * x.std()
    filt.reset(np.ones(6) * 4.0)  # steady state: a constant passes unchanged
    assert filt(np.ones(6) * 4.0) == pytest.approx(np.ones(6) * 4.0)


def test_gains_validation_names_the_field():
    with pytest.raises(ValueError, match="stiffness"):
        FdccGains(stiffness=(300.0, 300.0))
    with pytest.raises(ValueError, match="p must be"):
        FdccGains(p=(0.1, 0.1, 0.1, 0.1, 0.1, float("nan")))


def test_error_clamp_caps_the_spring_wrench():
    scene = build_scene("peg-in-hole")
    fdcc = Fdcc(scene.tcp_offset)
    fdcc.reset(HOME_Q)
    pose = fdcc.tcp_pose(HOME_Q)
    far = pose.translation + np.array([5.0, 0.0, 0.0])
    turned = pin.exp3(np.array([0.0, 0.0, 2.5])) @ pose.rotation
    fdcc.step(HOME_Q, far, turned, np.zeros(6))
    net = fdcc.state.prev_net_wrench
    assert np.linalg.norm(net[:3]) == pytest.approx(300.0)  # Kc * 1 m
    assert np.linalg.norm(net[3:]) == pytest.approx(100.0)  # Kr * 1 rad


def test_virtual_model_is_a_unit_mass_end_effector_when_links_are_light():
    """FZI's virtual model: J H^-1 J^T -> I as link_mass -> 0 (and the real arm's rotor inertia
    must not leak into it)."""
    scene = build_scene("flat-erase")
    fdcc = Fdcc(scene.tcp_offset, gains=FdccGains(link_mass=1e-6))
    m, d = fdcc.model, fdcc.data
    jac = pin.computeFrameJacobian(m, d, HOME_Q, fdcc.tcp_id, pin.LOCAL_WORLD_ALIGNED)
    admittance = jac @ np.linalg.solve(pin.crba(m, d, HOME_Q), jac.T)
    assert np.abs(admittance - np.eye(6)).max() < 1e-3
