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
