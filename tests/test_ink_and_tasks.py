"""The ink model, the paper's image-based erased-area rate, and the tasks at human speed."""

import numpy as np
import pytest

from core.sim.demos import demo_reference
from core.sim.env import SimArm
from core.sim.ink import InkGrid, blue_mask, erased_fraction_from_images
from core.sim.profile import IDEAL
from core.sim.runs import run_speed
from core.sim.scenes import build_scene


@pytest.mark.parametrize("task", ["flat-erase", "curved-erase"])
def test_image_erased_rate_agrees_with_the_ink_model(task):
    scene = build_scene(task)
    arm = SimArm(scene, IDEAL)
    arm.reset(np.zeros(6))  # the arm is hidden in the board camera anyway
    before = arm.render("board_top", show_robot=False)
    assert blue_mask(before).sum() > 500  # the camera sees the line
    # Wipe the first ~40 % of the arc with the pad footprint.
    for i, phase in enumerate(np.linspace(0.0, 0.4, 40)):
        u, v = scene.arc.points(phase)
        scene.ink.erase(u, v, 0.3, scene.pad_half)
        if i % 10 == 0:
            # A second camera at another size (a policy's observation) renders in between: each
            # renderer's GL context must get the wiped texture, not just the current one.
            arm.render("front", size=(128, 96))
    after = arm.render("board_top", show_robot=False)
    from_images = erased_fraction_from_images(before, after)
    assert 0.2 < scene.ink.erased_fraction < 0.8
    assert from_images == pytest.approx(scene.ink.erased_fraction, abs=0.05)
    arm.close()


def test_erase_clears_only_under_the_pad():
    grid = InkGrid((0.1, 0.1))
    grid.ink[:] = True
    grid.initial_count = grid.ink.size
    cleared = grid.erase(0.0, 0.0, 0.0, (0.01, 0.005))
    assert cleared == pytest.approx(20 * 10, rel=0.15)  # 20 mm x 10 mm at 1 mm cells
    assert grid.ink[50, 20] and not grid.ink[50, 50]


def test_no_ink_in_view_is_an_error():
    blank = np.full((10, 10, 3), 240, np.uint8)
    with pytest.raises(ValueError, match="no blue ink"):
        erased_fraction_from_images(blank, blank)


@pytest.mark.parametrize("task", ["flat-erase", "curved-erase", "peg-in-hole"])
def test_demonstration_is_human_paced_and_smooth(task):
    ref = demo_reference(build_scene(task))
    assert 15.0 <= ref.duration_s <= 40.0
    speed = np.linalg.norm(np.diff(ref.positions, axis=0), axis=1) * ref.rate_hz
    assert speed.max() < 0.08  # m/s: a person's careful pace
    accel = np.linalg.norm(np.diff(ref.positions, 2, axis=0), axis=1) * ref.rate_hz**2
    assert accel.max() < 0.3  # no jumps between samples


@pytest.mark.parametrize("task", ["flat-erase", "curved-erase"])
def test_erasing_demo_at_1x_erases_the_line(task):
    # The rig profile (default): the simulated person's demonstration, in its own sensor session.
    report = run_speed(task, 1).report
    assert report["demo_erased_fraction"] >= 0.9
    assert not report["protective_stop"]
    assert 2.0 < report["rms_force_n"] < 10.0  # contact held at a few newtons
    # The ideal profile: the scripted demonstration played again erases it too.
    assert run_speed(task, 1, profile="ideal").report["erased_fraction"] >= 0.9


def test_peg_demo_at_1x_inserts_the_peg():
    assert run_speed("peg-in-hole", 1).report["demo_inserted"]
    report = run_speed("peg-in-hole", 1, profile="ideal").report
    assert report["inserted"] and report["insertion_depth_mm"] > 25.0


def test_offset_moves_the_task():
    nominal, shifted = build_scene("peg-in-hole"), build_scene("peg-in-hole", (0.03, 0.0))
    assert shifted.center - nominal.center == pytest.approx(np.array([0.03, 0.0, 0.0]))
    assert run_speed("peg-in-hole", 1, offset=(0.03, 0.0)).report["demo_inserted"]
    with pytest.raises(ValueError, match="offset"):
        build_scene("peg-in-hole", (0.5, 0.0))


def test_sensor_noise_is_drawn_per_run_and_reproducible():
    """Noise repeated exactly across runs would be a disturbance iterative learning can learn away."""
    from core.robot import HOME_Q

    arm = SimArm(build_scene("peg-in-hole"), IDEAL)

    def readings(run: int) -> np.ndarray:
        arm.reset(HOME_Q, noise_run=run)
        return np.array([arm.wrench() for _ in range(200)])

    a, b, a_again = readings(1), readings(2), readings(1)
    np.testing.assert_array_equal(a, a_again)
    assert np.abs(a - b)[:, :3].std() > 0.5  # independent 1 N noise: the difference has std ~1.4 N
    assert abs(np.corrcoef(a[:, 0], b[:, 0])[0, 1]) < 0.3
    arm.close()


def test_a_seated_peg_pressed_against_the_wall_holds_on_the_rig(monkeypatch):
    """Method-free: the demonstration replayed 3 mm to one side (what another sitting's sensor bias
    does to it) seats the peg against the hole's wall. On the rig profile (FZI's 10 solver iterations,
    servoj's lag) FDCC chattered on that rigid lateral contact into the 50 N stop; with the mount's
    lateral give it holds there, and without that give it still stops (the test can fail both ways)."""
    import core.sim.scenes as scenes
    from core.se3 import PoseTrajectory
    from core.sim.plant import arm_for
    from core.sim.playback import SimFollower
    from core.sim.profile import RIG
    from core.sim.teleop import demonstrate

    def replay_beside_the_hole():
        follower = SimFollower(arm_for("peg-in-hole", (0.0, 0.0), RIG))
        ref, demo = demonstrate(follower, RIG)
        assert not demo.protective_stop and demo.outcome["inserted"]
        side = PoseTrajectory(ref.positions + np.array([0.003, 0.0, 0.0]), ref.rotations, ref.rate_hz)
        return follower.execute(side.at_speed(3), session=0)

    run = replay_beside_the_hole()
    assert not run.protective_stop and run.outcome["inserted"]
    assert run.peak_force_n < 15.0
    monkeypatch.setattr(scenes, "PEG_MOUNT_LATERAL_N_PER_M", 0.0)  # rigid laterally
    assert replay_beside_the_hole().protective_stop
