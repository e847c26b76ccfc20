"""The policy actor as a process in a lockstep rig: it loads a checkpoint, reads state and camera,
and its references reach the arm through the follower's gate."""

import json
import threading
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import torch
import zenoh
from rig import launch_to_end

from actors.runtime import free_local_port, zenoh_config
from core.act.data import Stats, pose_features
from core.act.model import Act, ActConfig
from core.config import ZenohConfig
from core.io.checkpoints import save_checkpoint
from core.io.mcap import read_recording
from core.messages import CameraFrame, FollowerState, PoseCommand
from core.recording import decoded
from core.sim.demos import demo_reference
from core.sim.scenes import build_scene
from tools.adversarial.fuzz import FAR_TICK, Fuzzer
from tools.cli.rig_configs import derive_config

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


def fuzz_inputs(port: int, stop: threading.Event, sent: list) -> None:
    """Random and mutated states and frames on the policy's two input keys until stopped."""
    while not stop.is_set():
        try:
            session = zenoh.open(zenoh_config(ZenohConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",))))
            break
        except zenoh.ZError:  # the supervisor's router is not up yet
            time.sleep(0.2)
    else:
        return
    fuzz = Fuzzer(17)
    pubs = {t: session.declare_publisher(k) for t, k in (("follower_state", STATE), ("camera_frame", CAMERA))}
    while not stop.is_set():
        mtype = fuzz.rng.choice(sorted(pubs))
        pubs[mtype].put(fuzz.payload(mtype)[1])
        sent[0] += 1
        time.sleep(0.002)
    session.close()


STATE, CAMERA = "test/policy/follower/state", "test/policy/follower/camera/front"


@pytest.mark.parametrize("fuzzed", [False, True], ids=["quiet", "fuzzed-inputs"])
def test_policy_actor_in_lockstep_drives_the_follower(tmp_path, fuzzed):
    start = demo_reference(build_scene("peg-in-hole")).pose(0)
    target = start.translation + OFFSET
    ckpt = tmp_path / "policy.pt"
    constant_policy(ckpt, target, start.rotation)
    port = free_local_port()
    config = derive_config(
        "sim-policy",
        tmp_path / "rig.toml",
        namespace="test/policy",
        port=port,
        clock="lockstep",
        out_dir=tmp_path / "runs",
        changes={
            "rig.profile": "ideal",  # the policy actor's mechanics: tracking to the millimetre
            "rig.task": "peg-in-hole",
            "actors.follower.camera_width": 32,
            "actors.follower.camera_height": 32,
            "actors.policy.checkpoint": str(ckpt),
            "actors.policy.duration_s": 1.0,
            "actors.policy.out": str(tmp_path / "report.json"),
        },
    )
    stop, sent = threading.Event(), [0]
    fuzzer = threading.Thread(target=fuzz_inputs, args=(port, stop, sent), daemon=True)
    if fuzzed:
        fuzzer.start()
    try:
        launch_to_end(config, "p1", timeout=120)
    finally:
        stop.set()
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["ticks"] == 50
    for received, accepted, rejected, dropped in report["inputs"].values():
        assert received == accepted + rejected + dropped
    rejected = sum(counts[2] for counts in report["inputs"].values())
    assert rejected > 100 if fuzzed else rejected == 0
    rec = read_recording(tmp_path / "runs" / "p1" / "session.mcap", keep_messages=True)
    assert [(e["kind"], e["method"]) for e in rec.episodes] == [("rollout", "act")]
    cmds = decoded(rec.topic("test/policy/follower/cmd/pose"), PoseCommand)
    assert len(cmds) == 50  # the same references, fuzzed or not
    np.testing.assert_allclose(cmds[0].position, start.translation, atol=1e-9)  # tick 0 holds the start
    for c in cmds[1:]:
        np.testing.assert_allclose(c.position, target, atol=1e-6)
        assert np.linalg.norm(pin.log3(pin.exp3(np.array(c.rotvec)).T @ start.rotation)) < 1e-6
    states = [s for s in decoded(rec.topic(STATE), FollowerState) if s.header.tick < FAR_TICK]  # not the fuzzer's
    last = states[-1]
    assert last.status == "ok"
    # The gate's speed limit and FDCC take the arm the 3.2 cm to the policy's target within the second.
    assert np.linalg.norm(np.array(last.position) - target) < 0.003
    frames = [f for f in decoded(rec.topic(CAMERA), CameraFrame) if f.header.tick < FAR_TICK]
    assert len(frames) == 50
