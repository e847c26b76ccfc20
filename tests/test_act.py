"""ACT: the model, training (loss falls, seeded, resumable), checkpoints, the ensembler, the data."""

import numpy as np
import pinocchio as pin
import pytest
import torch

from core.act.data import Dataset, Episode, Stats, pose_features, pose_from_features
from core.act.ensemble import ChunkQueue, TemporalEnsembler
from core.act.model import Act, ActConfig, act_loss
from core.act.policy import Observation, Policy, PolicyRunner
from core.act.train import Recipe, train
from core.io.checkpoints import save_checkpoint
from core.io.datasets import load_dataset, save_dataset
from core.rollouts import RolloutNoise, noisy_reference
from core.se3 import PoseTrajectory

SMALL = ActConfig(
    image_size=(32, 32), chunk_size=8, d_model=32, n_heads=4, dim_feedforward=64, n_encoder_layers=2, n_vae_encoder_layers=1,
    latent_dim=8, cnn_channels=(8, 8, 16, 16),
)  # fmt: skip


def synthetic_dataset(episodes: int = 4, ticks: int = 30, seed: int = 0) -> Dataset:
    """Episodes whose next reference is a smooth function of the pose: learnable."""
    rng = np.random.default_rng(seed)
    origin = np.eye(3)
    eps = []
    for i in range(episodes):
        start = rng.normal(0, 0.02, 3)
        t = np.linspace(0, 1, ticks)[:, None]
        pos = start + t * np.array([0.1, -0.05, 0.02])
        pose = np.concatenate([pos, np.zeros((ticks, 3))], axis=1)
        img = np.zeros((ticks, 32, 32, 3), np.uint8)
        img[:, :, : 8 + 4 * i] = 200  # the image varies by episode
        eps.append(Episode(img, pose, rng.normal(0, 1, (ticks, 6)), pose + 0.005, {"rollout": i}))
    return Dataset(eps, Stats.compute(eps, origin), {"source": "synthetic"})


def test_pose_features_round_trip_and_continuity_at_pi():
    down = pin.exp3(np.array([np.pi / np.sqrt(2), np.pi / np.sqrt(2), 0.0]))  # the tool-down rotation: angle pi
    wobble = [pin.exp3(np.array([0.0, 0.0, s])) @ down for s in (-0.01, 0.0, 0.01)]
    f = pose_features(np.zeros((3, 3)), np.array(wobble), origin=down)
    assert np.abs(f[:, 3:]).max() < 0.011  # relative to R0: small and continuous (log3 of R alone flips sign)
    p, r = pose_from_features(f[2], down)
    np.testing.assert_allclose(r, wobble[2], atol=1e-12)


def test_temporal_ensembler_matches_hand_computation():
    ens = TemporalEnsembler(chunk_size=3, m=0.5)
    c0 = np.array([[1.0], [2.0], [3.0]])
    c1 = np.array([[10.0], [20.0], [30.0]])
    c2 = np.array([[100.0], [200.0], [300.0]])
    c3 = np.array([[1000.0], [2000.0], [3000.0]])
    assert ens.add(c0)[0] == pytest.approx(1.0)
    w = np.exp(-0.5 * np.arange(3))
    # tick 1: predictions for it, oldest first: c0[1] = 2, c1[0] = 10
    assert ens.add(c1)[0] == pytest.approx((w[0] * 2 + w[1] * 10) / (w[0] + w[1]))
    # tick 2: c0[2] = 3, c1[1] = 20, c2[0] = 100
    assert ens.add(c2)[0] == pytest.approx((w[0] * 3 + w[1] * 20 + w[2] * 100) / w.sum())
    # tick 3: c0 no longer covers it; c1[2] = 30, c2[1] = 200, c3[0] = 1000
    assert ens.add(c3)[0] == pytest.approx((w[0] * 30 + w[1] * 200 + w[2] * 1000) / w.sum())
    with pytest.raises(ValueError, match="chunk"):
        ens.add(np.zeros((2, 1)))


def test_chunk_queue_executes_n_actions_per_query():
    q = ChunkQueue(2)
    assert q.needs_chunk
    q.add(np.arange(5.0)[:, None])
    assert [q.pop()[0], q.pop()[0]] == [0.0, 1.0]
    assert q.needs_chunk


def test_chunks_are_the_next_references_padded_past_the_end():
    ds = synthetic_dataset(episodes=1, ticks=5)
    a, pad = ds.chunk(0, 2, 4)
    np.testing.assert_array_equal(a[:2], ds.episodes[0].action[3:5])
    np.testing.assert_array_equal(a[2:], ds.episodes[0].action[[4, 4]])
    assert pad.tolist() == [False, False, True, True]
    assert len(ds) == 4  # the last tick has no future action


def test_dataset_save_load_round_trip(tmp_path):
    ds = synthetic_dataset()
    save_dataset(ds, tmp_path / "d")
    back = load_dataset(tmp_path / "d")
    assert len(back) == len(ds) and back.image_shape == (32, 32)
    np.testing.assert_array_equal(back.episodes[2].image, ds.episodes[2].image)
    np.testing.assert_allclose(back.stats.action_std, ds.stats.action_std)
    with pytest.raises(FileNotFoundError, match="not a dataset"):
        load_dataset(tmp_path)


def test_a_few_training_steps_lower_the_loss(tmp_path):
    ds = synthetic_dataset()
    summary = train(ds, tmp_path, Recipe(steps=80, batch_size=8, lr=1e-3, checkpoint_every=40), config=SMALL)
    hist = torch.load(tmp_path / "checkpoint.pt", weights_only=False)["history"]
    first = np.mean([h["l1"] for h in hist[:10]])
    last = np.mean([h["l1"] for h in hist[-10:]])
    assert summary["finished"] and last < 0.6 * first


def test_same_seed_same_weights_and_resume_equals_uninterrupted(tmp_path):
    ds = synthetic_dataset()
    recipe = Recipe(steps=12, batch_size=4, checkpoint_every=6, seed=3)
    train(ds, tmp_path / "a", recipe, config=SMALL)
    train(ds, tmp_path / "b", recipe, config=SMALL, stop_after=6)  # interrupted after the step-6 checkpoint
    assert not (tmp_path / "b" / "policy.pt").exists()
    train(ds, tmp_path / "b", recipe, config=SMALL)  # resumed
    a = torch.load(tmp_path / "a" / "policy.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "b" / "policy.pt", weights_only=False)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    train(ds, tmp_path / "c", Recipe(steps=12, batch_size=4, checkpoint_every=6, seed=4), config=SMALL)
    c = torch.load(tmp_path / "c" / "policy.pt", weights_only=False)["model"]
    assert not all(torch.equal(a[k], c[k]) for k in a)
    with pytest.raises(ValueError, match="another recipe"):
        train(ds, tmp_path / "b", Recipe(steps=24, batch_size=4, checkpoint_every=6, seed=3), config=SMALL)


def test_checkpoint_round_trip_gives_identical_outputs(tmp_path):
    ds = synthetic_dataset()
    torch.manual_seed(0)
    model = Act(SMALL).eval()
    save_checkpoint(tmp_path / "p.pt", model, ds.stats, {"episode_ticks": 30})
    policy = Policy.load(tmp_path / "p.pt")
    obs = Observation(ds.episodes[1].image[3], np.array([0.01, 0.0, 0.02]), np.eye(3), np.zeros(6))
    direct = Policy(model, ds.stats)
    np.testing.assert_array_equal(policy.chunk(obs), direct.chunk(obs))
    assert policy.episode_ticks == 30
    with pytest.raises(ValueError, match="expects 32x32"):
        policy.chunk(Observation(np.zeros((16, 16, 3), np.uint8), np.zeros(3), np.eye(3), np.zeros(6)))
    with pytest.raises(FileNotFoundError, match="no such checkpoint"):
        Policy.load(tmp_path / "missing.pt")


def test_loss_ignores_padded_entries():
    pred = torch.zeros(1, 4, 6)
    target = torch.ones(1, 4, 6)
    target[0, 2:] = 100.0  # padded: must not count
    pad = torch.tensor([[False, False, True, True]])
    loss, parts = act_loss(pred, target, pad, torch.zeros(1, 2), torch.zeros(1, 2), kl_weight=10.0)
    assert parts["l1"] == pytest.approx(1.0) and parts["kl"] == pytest.approx(0.0)


def test_runner_modes_give_poses():
    ds = synthetic_dataset()
    torch.manual_seed(0)
    policy = Policy(Act(SMALL).eval(), ds.stats)
    obs = Observation(ds.episodes[0].image[0], np.zeros(3), np.eye(3), np.zeros(6))
    for mode in ("ensemble", "queue"):
        p, r = PolicyRunner(policy, mode=mode).step(obs)
        assert p.shape == (3,) and np.allclose(r @ r.T, np.eye(3), atol=1e-9)
    with pytest.raises(ValueError, match="ensemble or queue"):
        PolicyRunner(policy, mode="bogus")


def test_noisy_reference_has_the_asked_std_and_the_start_offset_fades():
    n = 2000
    ref = PoseTrajectory(np.zeros((n, 3)), np.repeat(np.eye(3)[None], n, axis=0))
    noisy = noisy_reference(ref, RolloutNoise(sigma_m=0.002, sigma_rad=0.0, start_sigma_m=0.0), np.random.default_rng(0))
    assert noisy.positions.std(axis=0) == pytest.approx([0.002] * 3, rel=0.05)
    assert np.abs(np.diff(noisy.positions, axis=0)).max() < 0.002  # smooth: no sample-to-sample rattle
    offs = noisy_reference(ref, RolloutNoise(0.0, 0.0, start_sigma_m=0.02, fade_fraction=0.3), np.random.default_rng(1))
    assert np.linalg.norm(offs.positions[0, :2]) > 0.001 and offs.positions[0, 2] == 0.0
    np.testing.assert_array_equal(offs.positions[int(0.3 * n) + 1 :], 0.0)
    with pytest.raises(ValueError, match="fade_fraction"):
        RolloutNoise(fade_fraction=0.0)
