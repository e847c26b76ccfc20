"""Noisy rollouts through the actors, recorded, turned into ACT training data."""

import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from rig import ROOT, launch_to_end

from actors.refine_files import save_references
from actors.runtime import free_local_port
from core.act.data import pose_features
from core.io.datasets import save_dataset
from core.sim.demos import demo_reference
from core.sim.scenes import build_scene
from tools.cli.dataset import build_dataset


def run_rollouts(tmp_path: Path, camera_rate_hz: float, sittings: dict | None = None) -> Path:
    ref = demo_reference(build_scene("peg-in-hole")).downsample(10)
    references = save_references(tmp_path / "references.npz", {("i2rlc", 10): ref})
    if sittings is not None:  # what the refinement's results.json says of its sittings
        (tmp_path / "results.json").write_text(json.dumps({"sittings": sittings}))
    mcap = tmp_path / "rollouts.mcap"
    sets = {
        "rig.out_dir": f'"{tmp_path}"',
        "rig.profile": '"ideal"',  # the dataset's mechanics; the rig's rollouts: hasten demo --with-policy
        "zenoh.embedded_router": f'"tcp/127.0.0.1:{free_local_port()}"',
        "actors.recorder.path": f'"{mcap}"',
        "actors.rollouts.references": f'"{references}"',
        "actors.rollouts.count": "2",
        "actors.follower.camera_rate_hz": str(camera_rate_hz),
        "actors.follower.camera_width": "32",
        "actors.follower.camera_height": "32",
    }
    args = [x for k, v in sets.items() for x in ("--set", f"{k}={v}")]
    config = ROOT / "deploy" / "sim-rollouts.toml"
    launch_to_end(config, "r1", *args)
    return mcap


def test_rollouts_are_recorded_and_become_training_samples(tmp_path):
    mcap = run_rollouts(tmp_path, camera_rate_hz=50.0)
    ref = demo_reference(build_scene("peg-in-hole")).downsample(10)
    summary = json.loads((tmp_path / "rollouts.json").read_text())  # beside the references it played
    assert [r["rollout"] for r in summary["rollouts"]] == [1, 2] and summary["speed"] == 10
    ds = build_dataset([mcap])
    assert len(ds.episodes) == 2 and ds.image_shape == (32, 32)
    a, b = ds.episodes
    assert len(a.pose) == len(ref) and len(b.pose) == len(ref)
    # The actions are the noisy references: near the refined one (1 mm noise, 2 cm start offset
    # fading out), different between the two rollouts, and they start where the arm was reset.
    origin = ds.stats.rotation_origin
    clean = pose_features(ref.positions, ref.rotations, origin)
    late = slice(len(ref) // 2, None)
    assert np.abs(a.action[late, :3] - clean[late, :3]).max() < 0.006
    assert np.abs(a.action[:, :3] - b.action[:, :3]).max() > 0.001
    np.testing.assert_allclose(a.pose[0, :3], a.action[0, :3], atol=0.002)
    # The observation at tick t is the follower after tick t: it trails the references it was given.
    assert np.linalg.norm(a.pose[-1, :3] - a.action[-1, :3]) < 0.02
    assert ds.episodes[0].image.dtype == np.uint8 and ds.episodes[0].image.std() > 1.0
    rv = pin.log3(origin.T @ pin.exp3(np.zeros(3)))  # the origin is a real rotation, the tool's
    assert np.isfinite(rv).all() and np.allclose(origin @ origin.T, np.eye(3), atol=1e-9)
    saved = save_dataset(ds, tmp_path / "ds")
    assert json.loads((saved / "info.json").read_text())["samples"] == len(ds)


def test_rollouts_without_a_frame_per_tick_are_refused_with_the_tick(tmp_path):
    mcap = run_rollouts(tmp_path, camera_rate_hz=10.0)
    with pytest.raises(ValueError, match=r"rollout episode 0: no front camera frame for tick \d+"):
        build_dataset([mcap])
    with pytest.raises(ValueError, match="no finished rollout episodes of irlc"):
        build_dataset([mcap], method="irlc")


def test_rollouts_in_a_sitting_of_their_own_hold_first_and_play_the_reference_adapted(tmp_path):
    """The refinement's sitting rested the tool 4 mm off along its x (its sensor's error); the rollouts'
    sitting (the ideal plant: none) holds first, and plays each reference moved back by that. The
    hold is a playback episode: the dataset has the rollouts only."""
    from core.io.mcap import read_recording

    ref = demo_reference(build_scene("peg-in-hole")).downsample(10)
    p0 = ref.pose(0)
    sittings = {
        "calibration_s": 1.5,
        "pose": [*p0.translation, *pin.log3(p0.rotation)],
        "refined_in": {"i2rlc": {"offset": [0.004, 0.0, 0.0, 0.0, 0.0, 0.0], "spread_m": 0.0001}},
    }
    mcap = run_rollouts(tmp_path, camera_rate_hz=50.0, sittings=sittings)
    kinds = [(e["kind"], e["method"]) for e in read_recording(mcap).episodes]
    assert kinds[0] == ("playback", "rollout:calibration") and kinds.count(("rollout", "i2rlc")) == 2
    ds = build_dataset([mcap])
    assert len(ds.episodes) == 2
    late = slice(len(ref) // 2, None)
    clean = pose_features(ref.positions, ref.rotations, ds.stats.rotation_origin)
    moved = np.mean([ds.episodes[0].action[late, :3] - clean[late, :3]], axis=(0, 1))
    expected = np.mean([ref.rotations[t] @ np.array([-0.004, 0.0, 0.0]) for t in range(len(ref))][late], axis=0)
    assert np.linalg.norm(moved - expected) < 0.0015, (moved, expected)


def test_a_refinements_sitting_is_read_or_refused_by_its_field(tmp_path):
    from actors.refine_files import load_sitting

    results = tmp_path / "results.json"
    assert load_sitting(results, "i2rlc") is None  # no refinement here
    results.write_text(json.dumps({"methods": {}}))
    assert load_sitting(results, "i2rlc") is None  # a refinement that calibrated no sitting
    good = {"pose": [0.1, 0.2, 0.3, 0.0, 0.0, 0.0], "refined_in": {"i2rlc": {"offset": [0.001, 0, 0, 0, 0, 0], "spread_m": 0.0}}}
    results.write_text(json.dumps({"sittings": good}))
    pose, offset = load_sitting(results, "i2rlc")
    assert np.allclose(pose.positions[0], [0.1, 0.2, 0.3]) and offset.offset[0] == 0.001
    assert load_sitting(results, "lirlc") is None
    for bad, field in (
        ({**good, "pose": [0.1, 0.2]}, r"sittings\.pose: 6 finite numbers"),
        ({**good, "refined_in": {"i2rlc": {"offset": "x"}}}, r"sittings\.refined_in\.i2rlc\.offset: .*6 finite numbers"),
    ):
        results.write_text(json.dumps({"sittings": bad}))
        with pytest.raises(ValueError, match=f"results.json: {field}"):
            load_sitting(results, "i2rlc")
