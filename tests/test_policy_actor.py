"""The policy actor as a process in a lockstep rig: it loads a checkpoint, reads state and camera,
and its references reach the arm through the follower's gate."""

import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import torch
from rig import launch_to_end

from actors.runtime import free_local_port
from core.act.data import Stats, pose_features
from core.act.model import Act, ActConfig
from core.act.train import save_checkpoint
from core.messages import FollowerState, PoseCommand, decode
from core.recording import read_recording
from core.sim.demos import demo_reference
from core.sim.scenes import build_scene

OFFSET = np.array([0.0, 0.03, 0.01])  # where the constructed policy sends the arm, from the demo's start


def constant_policy(path: Path, target_p: np.ndarray, target_r: np.ndarray) -> None:
    """A checkpoint whose every chunk is the target pose: zero output weights, the target as the
    action mean. Tests the actor's plumbing, not learning (tests/test_act.py covers that)."""
    config = ActConfig(
        image_size=(32, 32), chunk_size=8, d_model=32, n_heads=4, dim_feedforward=64, n_encoder_layers=1,
        n_vae_encoder_layers=1, latent_dim=8, cnn_channels=(8, 8, 16, 16),
    )  # fmt: skip
    torch.manual_seed(0)
    model = Act(config)
    with torch.no_grad():
        model.action_head.weight.zero_()
        model.action_head.bias.zero_()
    target = pose_features(target_p[None], target_r[None], origin=target_r)[0]
    z6, o6 = np.zeros(6), np.ones(6)
    stats = Stats(z6, o6, z6, o6, target, o6, np.full(3, 0.5), np.full(3, 0.25), target_r)
    save_checkpoint(path, model, stats, {"episode_ticks": 40})


def test_policy_actor_in_lockstep_drives_the_follower(tmp_path):
    start = demo_reference(build_scene("peg-in-hole")).pose(0)
    target = start.translation + OFFSET
    ckpt = tmp_path / "policy.pt"
    constant_policy(ckpt, target, start.rotation)
    port = free_local_port()
    config = tmp_path / "rig.toml"
    config.write_text(f"""
[rig]
namespace = "test/policy"
clock = "lockstep"
task = "peg-in-hole"
out_dir = "{tmp_path / "runs"}"

[zenoh]
mode = "peer"
embedded_router = "tcp/127.0.0.1:{port}"

[supervisor]
exit_with = "policy"

[actors.recorder]
kind = "recorder"

[actors.follower]
kind = "follower"
backend = "sim"
source = "pose"
camera_rate_hz = 50.0
camera_width = 32
camera_height = 32

[actors.policy]
kind = "policy"
checkpoint = "{ckpt}"
duration_s = 1.0
out = "{tmp_path / "report.json"}"
wait_for = ["follower", "recorder"]
restart = "never"
""")
    launch_to_end(config, "p1", timeout=120)
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["ticks"] == 50 and all(counts[2] == 0 for counts in report["inputs"].values())  # none rejected
    rec = read_recording(tmp_path / "runs" / "p1" / "session.mcap", keep_messages=True)
    assert [(e["kind"], e["method"]) for e in rec.episodes] == [("rollout", "act")]
    cmds = [decode(m.data) for m in rec.topic("test/policy/follower/cmd/pose")]
    cmds = [c for c in cmds if isinstance(c, PoseCommand)]
    assert len(cmds) == 50
    np.testing.assert_allclose(cmds[0].position, start.translation, atol=1e-9)  # tick 0 holds the start
    for c in cmds[1:]:
        np.testing.assert_allclose(c.position, target, atol=1e-6)
        assert np.linalg.norm(pin.log3(pin.exp3(np.array(c.rotvec)).T @ start.rotation)) < 1e-6
    states = [decode(m.data) for m in rec.topic("test/policy/follower/state")]
    last = [s for s in states if isinstance(s, FollowerState)][-1]
    assert last.status == "ok"
    # The gate's speed limit and FDCC take the arm the 3.2 cm to the policy's target within the second.
    assert np.linalg.norm(np.array(last.position) - target) < 0.003
    frames = [m for m in rec.channels.values() if m.topic.endswith("/camera/front")]
    assert frames and frames[0].count == 50
