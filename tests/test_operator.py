"""The simulated operator (core/sim/operator.py): seeded human variability of the demonstrations,
feasible demonstrations, the leader's encoder quantisation, and the scripted path kept exactly."""

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from scipy.signal import welch

from core.robot import HOME_Q, Kinematics
from core.safety import SafetyLimits
from core.se3 import PoseTrajectory
from core.sim.demos import (
    HOVER_M,
    PEG_HOVER_M,
    PEG_PUSH_DEPTH_M,
    PRESS_DEPTH_M,
    REF_RATE_HZ,
    _rot_y,
    _segment,
    demo_reference,
    erase_reference,
    peg_reference,
    tool_down_rotation,
)
from core.sim.operator import Operator, quantise_joints, quantise_through_encoders
from core.sim.scenes import build_scene

TASKS = ("flat-erase", "curved-erase", "peg-in-hole")
SCRIPTED_S = {"flat-erase": 26.0, "curved-erase": 26.0, "peg-in-hole": 16.5}


@pytest.fixture(scope="module")
def scenes():
    return {task: build_scene(task) for task in TASKS}


# The scripted demonstrations as they were before the operator existed, kept verbatim as the oracle
# of "no operator / Operator.ideal() changes nothing".
def _scripted_erase(scene, duration_s=26.0):
    surf, arc = scene.surface, scene.arc
    t_hold0, t_down, t_lift, t_hold1 = 1.5, 3.0, 2.5, 1.0
    t_wipe = duration_s - (t_hold0 + t_down + t_lift + t_hold1)
    s_wipe = _segment(t_wipe)
    phase = np.concatenate(
        [
            np.zeros(int(t_hold0 * REF_RATE_HZ)),
            np.zeros(len(_segment(t_down))),
            s_wipe,
            np.ones(len(_segment(t_lift))),
            np.ones(int(t_hold1 * REF_RATE_HZ)),
        ]
    )
    height = np.concatenate(
        [
            np.full(int(t_hold0 * REF_RATE_HZ), HOVER_M),
            HOVER_M + (-PRESS_DEPTH_M - HOVER_M) * _segment(t_down),
            np.full(len(s_wipe), -PRESS_DEPTH_M),
            -PRESS_DEPTH_M + (HOVER_M + PRESS_DEPTH_M) * _segment(t_lift),
            np.full(int(t_hold1 * REF_RATE_HZ), HOVER_M),
        ]
    )
    uv = arc.points(phase)
    pts = surf.point(uv[:, 0], uv[:, 1]) + height[:, None] * surf.normal(uv[:, 0], uv[:, 1])
    down = tool_down_rotation()
    if surf.curved:
        rots = _rot_y(uv[:, 0] / surf.radius) @ down
    else:
        rots = np.repeat(down[None], len(pts), axis=0)
    return PoseTrajectory(pts, rots, REF_RATE_HZ)


def _scripted_peg(scene):
    c = scene.center
    start = c + np.array([0.012, -0.008, PEG_HOVER_M])
    above = c + np.array([0.0, 0.0, 0.008])
    inserted = c + np.array([0.0, 0.0, -PEG_PUSH_DEPTH_M])
    segs = [np.repeat(start[None], int(1.5 * REF_RATE_HZ), 0)]
    segs.append(start + (above - start) * _segment(5.0)[:, None])
    segs.append(np.repeat(above[None], int(2.0 * REF_RATE_HZ), 0))
    segs.append(above + (inserted - above) * _segment(6.0)[:, None])
    segs.append(np.repeat(inserted[None], int(2.0 * REF_RATE_HZ), 0))
    pts = np.concatenate(segs)
    rots = np.repeat(tool_down_rotation()[None], len(pts), axis=0)
    return PoseTrajectory(pts, rots, REF_RATE_HZ)


def _heights(scene, ref):
    return np.array([scene.surface.project(p)[2] for p in ref.positions])


@pytest.mark.parametrize("offset", [(0.0, 0.0), (0.03, -0.02)])
def test_no_operator_and_the_ideal_one_are_the_scripted_demo_bit_for_bit(offset):
    for task in TASKS:
        scene = build_scene(task, offset)
        scripted = _scripted_peg(scene) if task == "peg-in-hole" else _scripted_erase(scene)
        for ref in (demo_reference(scene), demo_reference(scene, Operator.ideal()), demo_reference(scene, None)):
            np.testing.assert_array_equal(ref.positions, scripted.positions)
            np.testing.assert_array_equal(ref.rotations, scripted.rotations)
    scene = build_scene("flat-erase", offset)
    np.testing.assert_array_equal(erase_reference(scene, 30.0).positions, _scripted_erase(scene, 30.0).positions)
    # The seed does not matter to an operator without variability.
    assert erase_reference(scene, operator=Operator.ideal().with_seed(7)).digest() == _scripted_erase(scene).digest()


@pytest.mark.parametrize("task", TASKS)
def test_same_seed_same_demo_other_seed_another(scenes, task):
    scene = scenes[task]
    a, a_again, b = (demo_reference(scene, Operator(seed=s)) for s in (1, 1, 2))
    np.testing.assert_array_equal(a.positions, a_again.positions)
    np.testing.assert_array_equal(a.rotations, a_again.rotations)
    n = min(len(a), len(b))  # the timing differs too, so the lengths may
    diff = np.linalg.norm(a.positions[:n] - b.positions[:n], axis=1)
    assert diff.mean() > 0.5e-3
    assert a.digest() != b.digest()


@pytest.mark.parametrize("task", ["flat-erase", "curved-erase"])
def test_press_depth_varies_across_demos_by_the_stated_spread(scenes, task):
    scene = scenes[task]
    op = Operator()
    depths, wanders = [], []
    for seed in range(10):
        ref = demo_reference(scene, op.with_seed(seed))
        h = _heights(scene, ref)
        wiping = h < -0.01  # pressed in: the wipe (and the bottom of descent and lift)
        depths.append(-np.median(h[wiping]))
        wanders.append(np.std(h[wiping]))
        assert h[wiping].min() >= -op.press_depth_limits_mm[1] / 1000 - 1e-9
    depths = np.array(depths) * 1000
    # 10 draws of N(20, 3) mm: their mean within ~2 sigma/sqrt(10), their spread of the order 3 mm.
    assert abs(depths.mean() - op.press_depth_mm) < 2.5
    assert 1.5 < depths.std(ddof=1) < 5.0
    assert len(np.unique(np.round(depths, 3))) == 10
    # Within one demo the depth wanders (1.5 mm slow drift plus the hand's ~0.46 mm normal jitter).
    assert 0.8e-3 < np.median(wanders) < 3.0e-3


def test_jitter_has_the_stated_rms_and_a_tremor_band_spectrum(scenes):
    """Only jitter on: the demo minus the scripted one is the jitter (on the flat board u, v, n are x, y, z)."""
    scene = scenes["flat-erase"]
    scripted = demo_reference(scene)
    op = replace(Operator.ideal(), jitter_rms_mm=0.8)
    for seed in range(3):
        jit = demo_reference(scene, op.with_seed(seed)).positions - scripted.positions
        rms_mm = np.sqrt(np.mean(np.sum(jit**2, axis=1))) * 1000
        assert rms_mm == pytest.approx(0.8, rel=0.02)
        f, pxx = welch(jit, fs=REF_RATE_HZ, nperseg=256, axis=0)
        power = pxx.sum(axis=1)
        assert power[f < 5.0].sum() / power.sum() > 0.95  # most power below 5 Hz
        assert power[(f >= 0.5) & (f <= 4.0)].sum() / power.sum() > 0.85
        assert 0.8 <= f[np.argmax(power)] <= 3.2  # its peak in the 1-3 Hz band
        assert power[f < 0.3].sum() / power.sum() < 0.02  # no drift: that is the path offset's


def test_path_offset_is_a_slow_lateral_deviation_of_the_stated_size(scenes):
    scene = scenes["flat-erase"]
    arc = scene.arc
    scripted = demo_reference(scene)
    op = replace(Operator.ideal(), path_offset_rms_mm=1.5)
    dev = demo_reference(scene, op.with_seed(3)).positions - scripted.positions
    # Across the arc: along its radius at the scripted point; nothing along it, nothing vertical.
    radial = scripted.positions[:, :2] - (scene.center[:2] + np.array(arc.center))
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    across = np.sum(dev[:, :2] * radial, axis=1)
    assert np.sqrt(np.mean(across**2)) * 1000 == pytest.approx(1.5, rel=0.01)
    np.testing.assert_allclose(dev[:, :2] - across[:, None] * radial, 0.0, atol=1e-12)
    assert np.abs(dev[:, 2]).max() == 0.0
    assert np.abs(np.diff(across)).max() * REF_RATE_HZ < 0.005  # slow: < 5 mm/s


@pytest.mark.parametrize("task", TASKS)
def test_demos_stay_feasible_and_their_durations_within_20_percent(scenes, task):
    scene = scenes[task]
    limits = SafetyLimits()
    lo, hi = np.array(limits.workspace_min), np.array(limits.workspace_max)
    durations = []
    for seed in range(8):
        ref = demo_reference(scene, Operator(seed=seed))
        durations.append(ref.duration_s)
        assert ((ref.positions > lo) & (ref.positions < hi)).all()
        steps = np.linalg.norm(np.diff(ref.positions, axis=0), axis=1)
        assert steps.max() < 3e-3  # per 20 ms sample: far from the follower's 50 mm jump limit
        if task != "peg-in-hole":
            h = _heights(scene, ref)
            assert h[-1] >= 0.02 and h[0] >= 0.02  # starts and ends well off the surface
            assert h.min() >= -0.028 - 1e-9 and (h < -0.012).sum() > 10 * REF_RATE_HZ  # pressed, not too deep
    durations = np.array(durations)
    assert (np.abs(durations / SCRIPTED_S[task] - 1) <= 0.20).all()
    assert durations.std() > 0.1  # the timing does vary
    with pytest.raises(ValueError, match="segment_time_spread"):
        Operator(segment_time_spread=0.25)


def test_the_peg_is_pushed_home_on_the_hole_centre_without_jitter(scenes):
    scene = scenes["peg-in-hole"]
    starts = []
    for seed in range(12):
        ref = peg_reference(scene, Operator(seed=seed))
        starts.append(ref.positions[0])
        final = ref.positions[-1]
        assert np.linalg.norm(final[:2] - scene.center[:2]) < 0.5e-3
        # Still pushed 15 mm past the floor to seat it; placing by feel trades up to ~0.7 mm of height.
        assert final[2] == pytest.approx(scene.center[2] - PEG_PUSH_DEPTH_M, abs=1e-3)
        # In the hole (tip below its top) the hand is steady: the intended xy is constant, and only
        # the encoders' counts move it, by less than 0.3 mm.
        intended = peg_reference(scene, replace(Operator(seed=seed), encoder_counts_per_turn=0)).positions
        inside = intended[:, 2] < scene.center[2]
        assert np.ptp(intended[inside, :2], axis=0).max() == 0.0
        assert np.linalg.norm(ref.positions[inside, :2] - intended[inside, :2], axis=1).max() < 0.3e-3
    starts = np.array(starts)
    assert 2e-3 < starts[:, :2].std(axis=0).min() < 8e-3  # the approach starts ~5 mm apart


def test_quantise_joints_rounds_to_the_nearest_count():
    rng = np.random.default_rng(0)
    q = rng.uniform(-np.pi, np.pi, (1000, 6))
    qq = quantise_joints(q, 4096)
    step = 2 * np.pi / 4096
    assert np.abs(qq - q).max() <= np.pi / 4096 + 1e-15
    np.testing.assert_allclose(qq / step, np.round(qq / step), atol=1e-9)  # on counts
    np.testing.assert_array_equal(quantise_joints(qq, 4096), qq)  # reading a count again gives it
    assert np.abs(quantise_joints(q, 1024) - q).max() > np.pi / 4096  # coarser encoder, larger error
    np.testing.assert_array_equal(quantise_joints(q, 0), q)


@pytest.mark.parametrize("task", TASKS)
def test_encoder_quantisation_moves_the_tcp_sub_millimetre(scenes, task):
    scene = scenes[task]
    ref = demo_reference(scene)
    quantised, qs = quantise_through_encoders(ref, scene.tcp_offset, 4096)
    kin = Kinematics(scene.tcp_offset)
    err = np.linalg.norm(quantised.positions - ref.positions, axis=1)
    q = HOME_Q
    for k in range(0, len(ref), 37):
        q = kin.ik(ref.pose(k), q)
        # The joints are counts of the IK solution of each pose, at most half a count off ...
        assert np.abs(qs[k] - q).max() <= np.pi / 4096 + 1e-9
        # ... so the TCP moves at most sum_i |J_i| * half a count (J's position columns).
        jac = pin.computeFrameJacobian(kin.model, kin.data, q, kin.tcp_id, pin.LOCAL_WORLD_ALIGNED)[:3]
        assert err[k] <= 1.01 * np.linalg.norm(jac, axis=0).sum() * np.pi / 4096
    # Sub-millimetre: typically ~0.3 mm, 99 % of samples below 0.9 mm (the worst case is ~1.6 mm,
    # all six joints' half counts adding up at once).
    assert 0.1e-3 < np.median(err) < 0.5e-3 and np.percentile(err, 99) < 0.9e-3 and err.max() < 1.2e-3
    # Rotations stay rotations, within a few counts' angle of the scripted ones.
    rel = np.einsum("kji,kjl->kil", ref.rotations, quantised.rotations)
    angle = np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1))
    assert angle.max() < 6 * 2 * np.pi / 4096
    # An operator's demonstration is quantised: its joints are counts.
    demo = demo_reference(scene, Operator(seed=0))
    counts = kin.ik(demo.pose(len(demo) // 2), HOME_Q) / (2 * np.pi / 4096)
    assert np.abs(counts - np.round(counts)).max() < 0.01


def test_operator_parameters_are_validated():
    with pytest.raises(ValueError, match="jitter_rms_mm"):
        Operator(jitter_rms_mm=-1.0)
    with pytest.raises(ValueError, match="press depth"):
        Operator(press_depth_mm=30.0)
    with pytest.raises(ValueError, match="jitter band"):
        Operator(jitter_band_hz=(3.0, 1.0))
    with pytest.raises(ValueError, match="encoder_counts_per_turn"):
        Operator(encoder_counts_per_turn=-1)


@pytest.mark.parametrize("task", TASKS)
def test_an_operators_demo_still_does_the_task_in_the_simulator(scenes, task):
    from core.sim.env import SimArm
    from core.sim.playback import SimFollower
    from core.sim.profile import IDEAL

    scene = build_scene(task)  # its own ink
    arm = SimArm(scene, IDEAL)
    try:
        ref = demo_reference(scene, Operator(seed=5))
        ex = SimFollower(arm).execute(ref)
    finally:
        arm.close()
    assert not ex.protective_stop and len(ex.measured) == len(ref)
    if task == "peg-in-hole":
        assert ex.outcome["inserted"] and ex.outcome["insertion_depth_mm"] > 25.0
    else:
        assert ex.outcome["erased_fraction"] >= 0.9
