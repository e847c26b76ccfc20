import numpy as np
import pinocchio as pin
import pytest

from core.se3 import PoseTrajectory


def trajectory(n: int) -> PoseTrajectory:
    rng = np.random.default_rng(0)
    rots = np.array([pin.exp3(w) for w in rng.normal(scale=0.5, size=(n, 3))])
    return PoseTrajectory(rng.normal(size=(n, 3)), rots)


def test_downsample_takes_every_nth_sample_floor_t_over_n():
    traj = trajectory(23)
    fast = traj.downsample(5)
    assert len(fast) == 23 // 5
    assert np.array_equal(fast.positions, traj.positions[[4, 9, 14, 19]])  # samples n, 2n, ... (1-based)
    assert fast.rate_hz == traj.rate_hz
    assert len(traj.downsample(1)) == 23


def test_vector_form_round_trips():
    traj = trajectory(10)
    back = PoseTrajectory.from_vectors(traj.as_vectors())
    assert np.abs(back.rotations - traj.rotations).max() < 1e-12
    assert np.array_equal(back.positions, traj.positions)


def test_bad_trajectories_are_rejected():
    with pytest.raises(ValueError, match="positions"):
        PoseTrajectory(np.zeros((4, 2)), np.zeros((4, 3, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        PoseTrajectory(np.full((1, 3), np.nan), np.eye(3)[None])
    with pytest.raises(ValueError, match="speed-up"):
        trajectory(3).downsample(0)


def test_digest_names_the_content_and_noise_runs_differ():
    a = PoseTrajectory(np.zeros((5, 3)), np.repeat(np.eye(3)[None], 5, axis=0))
    b = PoseTrajectory(a.positions + 1e-9, a.rotations)
    assert a.digest() == PoseTrajectory(a.positions.copy(), a.rotations.copy()).digest()
    assert a.digest() != b.digest() and a.noise_run() != b.noise_run()
    assert 0 <= a.noise_run() < 2**32


def test_at_speed_is_downsample_for_integers_and_resamples_on_se3_between_samples():
    traj = trajectory(23)
    assert np.array_equal(traj.at_speed(5).positions, traj.downsample(5).positions)
    assert np.array_equal(traj.at_speed(3.0).rotations, traj.downsample(3).rotations)
    fast = traj.at_speed(2.5)
    assert len(fast) == 9  # floor(23 / 2.5)
    # sample k (1-based) lies at 2.5 k samples: k = 1 halfway between samples 1 and 2 (0-based), k = 2 on sample 4
    assert np.allclose(fast.positions[0], 0.5 * (traj.positions[1] + traj.positions[2]))
    assert np.allclose(fast.positions[1], traj.positions[4])
    r1, r2 = traj.rotations[1], traj.rotations[2]
    assert np.allclose(fast.rotations[0], r1 @ pin.exp3(0.5 * pin.log3(r1.T @ r2)))  # on the geodesic, a rotation
    assert np.allclose(fast.rotations[0] @ fast.rotations[0].T, np.eye(3))
    with pytest.raises(ValueError, match=">= 1"):
        traj.at_speed(0.5)
