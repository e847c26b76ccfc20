"""The rig profile's effects, each measured: servo delay and lag, F/T bias and drift per session,
OMRON's filter and zeroing, Preston ink wear, the operator's visual correction, profile handling."""

from __future__ import annotations

import collections

import numpy as np
import pinocchio as pin
import pytest
from scipy.signal import butter, lfilter

from core.fdcc import WrenchFilter
from core.ft_filter import OmronFtFilter
from core.refine import SessionClock
from core.robot import HOME_Q
from core.sim.demos import tool_down_rotation
from core.sim.env import FtNoise, SimArm
from core.sim.ink import ERASED_BELOW, InkGrid, blue_mask
from core.sim.plant import arm_for
from core.sim.playback import SimFollower
from core.sim.profile import IDEAL, RIG, get_profile, profile_table_md
from core.sim.scenes import build_scene
from core.sim.teleop import VisualCorrection, record_demonstration
from core.timing import CONTROL_DT

QUIET = {
    "ft.bias_force_std_n": 0.0,
    "ft.bias_torque_std_nm": 0.0,
    "ft.drift_force_std_n_per_min": 0.0,
    "ft.drift_torque_std_nm_per_min": 0.0,
}


# --- servo -------------------------------------------------------------------------------------
def test_servo_delay_and_lag_measured_from_a_joint_step():
    prof = get_profile("rig", QUIET)
    arm = SimArm(build_scene("peg-in-hole"), prof, FtNoise(0.0, 0.0))
    arm.reset(HOME_Q)
    q0 = arm.q()
    target = q0.copy()
    target[5] += 0.02  # wrist 3: a small joint step
    moved = []
    for _ in range(100):
        arm.command(target)
        arm.step()
        moved.append((arm.q()[5] - q0[5]) / 0.02)
    moved = np.array(moved)
    first_motion = int(np.argmax(np.abs(moved) > 1e-3))  # steps after the first command
    t63 = (int(np.argmax(moved >= 0.632)) + 1) * CONTROL_DT
    assert first_motion == round(prof.servo.total_delay_s / CONTROL_DT)  # 2 periods: 4 ms
    # delay + first-order lag reach 63 % at delay + tau = 34 ms (the stiff actuator adds ~1 ms)
    assert t63 == pytest.approx(prof.servo.total_delay_s + prof.servo.lag_s, abs=0.004)
    ideal = SimArm(build_scene("peg-in-hole"), IDEAL, FtNoise(0.0, 0.0))
    ideal.reset(HOME_Q)
    ideal.command(target)
    ideal.step()
    assert abs(ideal.q()[5] - q0[5]) / 0.02 > 1e-3  # no servo model: moves in the first period


# --- F/T bias, drift, sessions -----------------------------------------------------------------
def test_bias_is_drawn_per_session_seeded_and_bounded():
    arm = SimArm(build_scene("peg-in-hole"), profile=RIG)
    arm.reset(HOME_Q, session=0)
    b0 = arm.session_bias.copy()
    arm.reset(HOME_Q, session=5)
    b5 = arm.session_bias.copy()
    assert np.linalg.norm(b0[:3] - b5[:3]) > 0.05
    again = SimArm(build_scene("peg-in-hole"), profile=RIG)
    again.reset(HOME_Q, session=5)
    np.testing.assert_array_equal(again.session_bias, b5)  # (seed, session) -> the same draw
    for _ in range(10):  # the session's clock runs with the steps ...
        arm.step()
    assert arm.session_time == pytest.approx(0.02)
    arm.reset(HOME_Q, session=5, session_time_s=42.0)  # ... and a reset puts it where the producer says
    assert arm.session_time == 42.0
    arm.reset(HOME_Q, session=5)  # (or at the session's start)
    assert arm.session_time == 0.0
    clock = SessionClock(RIG.ft.reset_duration_s)  # the producer's: playbacks and resets in a session
    assert [clock.start(7, 2.6), clock.start(7, 2.6), clock.start(8, 26.0)] == pytest.approx([0.0, 7.6, 0.0])
    arm.session_time = 3600.0  # an hour of drift stays within the datasheet's accuracy
    assert np.all(np.abs(arm.sensor_error()[:3]) <= RIG.ft.max_error_force_n)
    assert np.all(SimArm(build_scene("peg-in-hole"), profile=IDEAL).sensor_error() == 0)


def _hold_in_free_space(prof, bias: np.ndarray, seconds: float = 4.0) -> tuple[np.ndarray, np.ndarray]:
    """The arm's shift after holding a pose with a sensor bias (sensor frame), and the bias in base axes."""
    arm = arm_for("peg-in-hole", (0.0, 0.0), prof, FtNoise(0.0, 0.0))
    follower = SimFollower(arm)
    ctl = follower.controller
    p0 = arm.scene.center + np.array([0.0, 0.0, 0.08])
    ctl.reset_scene(pin.SE3(tool_down_rotation(), p0), 0, 0.0, session=0)
    arm._sensor_errors = True
    arm.session_bias = np.asarray(bias, float)
    arm.session_drift = np.zeros(6)
    for tick in range(int(seconds * 50)):
        ctl.run_tick(tick, p0, tool_down_rotation())
    return ctl.pose.translation - p0, ctl.pose.rotation @ np.asarray(bias, float)[:3]


def test_a_force_bias_b_shifts_the_arm_by_b_over_kc_in_free_space():
    prof = get_profile("rig", QUIET)
    shift, bias_base = _hold_in_free_space(prof, [1.5, 0.0, 0.0, 0.0, 0.0, 0.0])
    kc = 300.0  # the paper's translational stiffness
    # The sensed bias acts as an environment force on the tool: FDCC yields along it, by b / Kc.
    np.testing.assert_allclose(shift, bias_base / kc, atol=0.25e-3)
    assert np.linalg.norm(shift) == pytest.approx(1.5 / kc, rel=0.05)
    none, _ = _hold_in_free_space(prof, np.zeros(6))
    assert np.linalg.norm(none) < 0.1e-3


# --- filters and zeroing ------------------------------------------------------------------------
def test_omron_filter_is_what_its_node_computes():
    """ft_filter.py: lfilter over the last 10 samples at each sample, the state kept between calls."""
    b, a = butter(2, 10 / 250)
    rng = np.random.default_rng(3)
    x = rng.standard_normal((200, 6))
    window = collections.deque(maxlen=10)
    zi = np.zeros((2, 6))
    expected = []
    for sample in x:
        window.append(sample)
        if len(window) < 10:
            expected.append(np.zeros(6))
            continue
        y, zi = lfilter(b, a, np.array(window), zi=zi, axis=0)
        expected.append(y[-1])
    f = OmronFtFilter()
    np.testing.assert_allclose([f(s) for s in x], expected, atol=1e-12)


def _gain_at(filt, hz: float) -> float:
    t = np.arange(4000) * CONTROL_DT
    out = np.array([filt(np.full(6, np.sin(2 * np.pi * hz * ti)))[0] for ti in t])
    return float(out[2000:].std() * np.sqrt(2))


def test_omron_filter_passes_much_more_than_its_nominal_10_hz():
    assert _gain_at(OmronFtFilter(), 10.0) == pytest.approx(0.95, abs=0.02)
    assert _gain_at(WrenchFilter(), 10.0) == pytest.approx(0.71, abs=0.02)


def test_zeroing_takes_one_filtered_sample_at_the_start_of_a_session():
    prof = get_profile("rig", QUIET)
    arm = arm_for("peg-in-hole", (0.0, 0.0), prof)
    ctl = SimFollower(arm).controller
    p0 = arm.scene.center + np.array([0.0, 0.0, 0.08])
    pose = pin.SE3(tool_down_rotation(), p0)
    ctl.reset_scene(pose, 0, 0.0, session=0)
    first = ctl.ft_offset.copy()
    assert np.any(first != 0)  # the filtered noise of that one sample: zeroing is not perfect
    assert np.linalg.norm(first[:3]) < 1.0  # 1 N white noise filtered at 10 Hz: ~0.25 N per axis
    ctl.reset_scene(pose, 1, 1.0, session=0)
    np.testing.assert_array_equal(ctl.ft_offset, first)  # same session: not zeroed again
    ctl.reset_scene(pose, 2, 2.0, session=1)
    assert np.any(ctl.ft_offset != first)


# --- ink ----------------------------------------------------------------------------------------
def test_preston_wear_grows_with_pressure_and_sliding_and_needs_the_threshold():
    def worn(force_n: float, slide_m: float, beside_m: float = 0.0) -> float:
        grid = InkGrid((0.1, 0.1))
        grid.ink[45:55, :] = 1.0  # a 10 mm line along u
        grid.initial_count = int((grid.ink > 0).sum())
        half = (0.006, 0.004)
        area = 4 * half[0] * half[1]
        k, p0 = RIG.ink.preston_k_per_pa_m, RIG.ink.pressure_threshold_pa
        steps = 20
        for i in range(steps):
            u = -0.01 + slide_m * (i + 1) / steps
            depth = k * max(force_n / area - p0, 0.0) * slide_m / steps
            grid.wear(u, beside_m, 0.0, half, depth)
        return 1.0 - float(grid.ink[45:55, 35:60].sum()) / grid.ink[45:55, 35:60].size

    removed = [worn(f, 0.02) for f in (0.5, 1.5, 2.5, 4.0, 6.0)]
    assert removed[0] == 0.0  # below ~1 N (10 kPa on the pad) nothing comes off
    assert all(b >= a for a, b in zip(removed, removed[1:], strict=False)) and removed[-1] > removed[1]
    assert worn(5.0, 0.0) == 0.0  # pressing without sliding
    assert worn(5.0, 0.02, beside_m=0.02) == 0.0  # sliding beside the line


def test_thin_ink_is_not_segmented_as_ink():
    grid = InkGrid((0.02, 0.02))
    grid.ink[:, :10] = ERASED_BELOW + 0.02
    grid.ink[:, 10:] = ERASED_BELOW - 0.02
    grid.initial_count = grid.ink.size
    mask = blue_mask(grid.texture_rgb())
    assert mask[:, :10].all() and not mask[:, 10:].any()
    assert grid.erased_fraction == pytest.approx(0.5)


# --- the operator sees the follower -------------------------------------------------------------
def test_visual_correction_brings_a_biased_follower_onto_the_intended_path():
    prof = get_profile("rig", QUIET)
    arm = arm_for("peg-in-hole", (0.0, 0.0), prof, FtNoise(0.0, 0.0))
    follower = SimFollower(arm)
    p0 = arm.scene.center + np.array([0.0, 0.0, 0.08])
    from core.se3 import PoseTrajectory

    hold = PoseTrajectory(np.repeat(p0[None], 400, 0), np.repeat(tool_down_rotation()[None], 400, 0), 50.0)
    arm.reset(HOME_Q, session=0)
    arm._sensor_errors = True
    arm.session_bias = np.array([1.5, 0.0, 0.0, 0.0, 0.0, 0.0])  # sensor x: across the table in base axes
    arm.session_drift = np.zeros(6)
    sent, ex = record_demonstration(follower.controller, hold, session=0, correction=VisualCorrection())
    bias_base = ex.measured.rotations[-1] @ arm.session_bias[:3]
    assert abs(bias_base[2]) < 0.01  # the tool points down: the bias lies in the table's plane
    assert np.linalg.norm(ex.measured.positions[-1] - p0) < 0.5e-3  # the person put it where they wanted
    lead = sent.positions[-1] - p0
    np.testing.assert_allclose(lead, -bias_base / 300.0, atol=0.5e-3)  # by leading the bias away


# --- profiles -----------------------------------------------------------------------------------
def test_profile_overrides_are_validated_by_name():
    p = get_profile("rig", {"servo.lag_s": 0.05, "seed": 3})
    assert p.servo.lag_s == 0.05 and p.seed == 3 and RIG.servo.lag_s == 0.03
    with pytest.raises(ValueError, match="servo.lagg"):
        get_profile("rig", {"servo.lagg": 0.05})
    with pytest.raises(ValueError, match="ft.filter"):
        get_profile("rig", {"ft.filter": "kalman"})
    with pytest.raises(ValueError, match="must be a number"):
        get_profile("rig", {"servo.lag_s": "slow"})
    with pytest.raises(ValueError, match="unknown rig profile"):
        get_profile("fancy")
    table = profile_table_md()
    assert "`servo.lag_s`" in table and "lookahead" in table


def test_the_ideal_profile_is_the_arm_as_it_was():
    scene = build_scene("flat-erase")
    a, b = SimArm(scene, IDEAL), SimArm(build_scene("flat-erase"), profile=IDEAL)
    for arm in (a, b):
        arm.reset(HOME_Q)
        for _ in range(50):
            arm.command(HOME_Q + 0.01)
            arm.step()
    np.testing.assert_array_equal(a.q(), b.q())
    np.testing.assert_array_equal(a.wrench(), b.wrench())


@pytest.mark.parametrize(("profile", "most_mm"), [("rig", 3.0), ("ideal", 1.0)])
def test_a_stale_stream_stops_the_tool_where_it_is_not_where_it_was_headed(profile, most_mm):
    """Wiping in contact at 4x, the reference stream stops mid-wipe: the follower holds (watchdog)
    and the tool stops, although its target led it by over a centimetre (holding that target, as
    the follower once did, carried the tool on by 16 mm). On the rig the tool still settles by up to
    its sensor's tangential offset over the stiffness (~1 N / 300 N/m: the hold cannot know it)."""
    from core.sim.demos import demo_reference

    follower = SimFollower(arm_for("flat-erase", (0.0, 0.0), get_profile(profile)))
    ref = demo_reference(follower.arm.scene).downsample(4)
    c = follower.controller
    follower.start_at(ref)
    t0 = c.step_index * c.dt
    stop_at = len(ref) // 2  # mid-wipe
    lag_at_stop, held_from, positions, force = None, None, [], None
    for k in range(stop_at + 75):
        if k < stop_at:
            pose = ref.pose(k)
            c.offer(pose.translation, pose.rotation, t0 + k * 0.02)
        for _ in range(c.steps_per_tick):
            c.step(c.step_index * c.dt, watchdog=True)
            if c.gate.stale and held_from is None:
                held_from = len(positions)
            positions.append(c.kin.fk(c.q).translation.copy())
            if held_from is not None and len(positions) == held_from + 500:
                force = float(np.linalg.norm(c.wrench_base[:3]))
        if k == stop_at - 1:
            lag_at_stop = float(np.linalg.norm(c.gate.target_p - positions[-1]))
    assert held_from is not None and c.gate.stale
    held = np.array(positions[held_from:])
    travel_mm = float(np.max(np.linalg.norm(held - held[0], axis=1)) * 1000)
    assert lag_at_stop * 1000 > 10.0  # the target led the tool by over a centimetre
    assert travel_mm < most_mm
    assert force > 2.0  # and it still presses on the board: the hold did not lift it off
