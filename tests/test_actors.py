"""Actors as real processes on 127.0.0.1: a recorded teleoperation, a killed follower, bad commands."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from actors.runtime import free_local_port, router_config, zenoh_config
from core.config import ZenohConfig
from core.io.mcap import read_recording
from core.keys import RigKeys
from core.messages import FollowerState, Header, LeaderJoints, PoseCommand, decode, encode
from core.recording import decoded
from core.robot import Kinematics
from core.sim.scenes import build_scene
from tools.adversarial.chaos import log_events, wait_for_event
from tools.cli.rig_configs import derive_config

ROOT = Path(__file__).resolve().parents[1]


def write_config(
    tmp_path: Path, clock: str, port: int, namespace: str, profile: str = "rig", changes: dict | None = None
) -> Path:
    """sim-teleop on the peg, without its camera, with a quieter sensor than the profile's and a
    follower restarted 0.2 s after a failure; then `changes`."""
    return derive_config(
        "sim-teleop",
        tmp_path / "rig.toml",
        namespace=namespace,
        port=port,
        clock=clock,
        out_dir=tmp_path / "runs",
        remove=["actors.follower.camera_rate_hz", "actors.follower.camera_width", "actors.follower.camera_height"],
        changes={
            "rig.profile": profile,
            "rig.task": "peg-in-hole",
            "rig.plant.ft": {"noise_force_std_n": 0.5, "noise_torque_std_nm": 0.025},
            "actors.follower.backoff_s": 0.2,
            **(changes or {}),
        },
    )


def launch(config: Path, log: Path) -> subprocess.Popen:
    env = dict(os.environ, MUJOCO_GL="egl")
    return subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "launch", str(config), "--session", "s1"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=open(log, "w"),  # noqa: SIM115 - the child owns it
        text=True,
    )


def test_teleop_demo_is_recorded_with_full_rate_streams(tmp_path):
    # The ideal plant: the follower trails the leader by its compliance lag alone (on the rig the
    # person also leads the sensor's bias away, tests/test_rig.py).
    config = write_config(tmp_path, "lockstep", free_local_port(), "test/teleop", profile="ideal")
    proc = launch(config, tmp_path / "log.jsonl")
    out, _ = proc.communicate(timeout=240)
    assert proc.returncode == 0, (tmp_path / "log.jsonl").read_text()[-3000:]
    mcap = tmp_path / "runs" / "s1" / "session.mcap"
    assert str(mcap) in out
    rec = read_recording(mcap, keep_messages=True)
    assert not rec.truncated
    rates = {c.topic: c for c in rec.channels.values()}
    joints, state = rates["test/teleop/leader/joints"], rates["test/teleop/follower/state"]
    assert joints.rate_hz == pytest.approx(50.0, rel=0.01)
    assert state.rate_hz == pytest.approx(500.0, rel=0.01)
    assert state.count == 10 * joints.count
    for stats in (joints, state):
        assert np.all(np.diff(stats.sequences) == 1), f"gap in {stats.topic}"
    assert [e["kind"] for e in rec.episodes] == ["demo"]
    assert rec.metadata["episode-0"]["task"] == "peg-in-hole"
    # The follower tracked the leader: TCP of the leader's joints vs the follower's measured TCP.
    kin = Kinematics(build_scene("peg-in-hole").tcp_offset)
    leader = np.array([kin.fk(np.array(decode(m.data).q)).translation for m in rec.topic("test/teleop/leader/joints")])
    # Lockstep states travel as one follower_steps block per tick; read back as per-step states.
    assert {decode(m.data).TYPE for m in rec.topic("test/teleop/follower/state")} == {"follower_steps"}
    ends = {}
    for s in decoded(rec.topic("test/teleop/follower/state"), FollowerState):
        if s.step % 10 == 9:
            ends[s.header.tick] = np.array(s.position)
    follower = np.array([ends[k] for k in range(len(leader))])
    # After the initial approach and before the peg touches the hole's floor (tick ~600), the
    # follower trails the moving leader by its compliance lag only: about 1 mm per 5 mm/s.
    err = np.linalg.norm(leader - follower, axis=1)[100:600]
    assert np.median(err) < 0.003
    assert np.percentile(err, 95) < 0.008


@pytest.mark.wallclock
def test_killed_follower_is_restarted_and_the_gap_is_recorded(tmp_path):
    config = write_config(tmp_path, "realtime", free_local_port(), "test/kill")
    log = tmp_path / "log.jsonl"
    proc = launch(config, log)
    try:
        first = wait_for_event(log, lambda e: e.get("event") == "spawned" and e.get("name") == "follower", 30)
        wait_for_event(log, lambda e: e.get("actor") == "follower" and e.get("event") == "ready", 60)
        time.sleep(1.5)
        os.kill(first["pid"], signal.SIGKILL)
        wait_for_event(log, lambda e: e.get("event") == "spawned" and e.get("name") == "follower" and e.get("restarts") == 1, 30)
        deadline = time.monotonic() + 60
        while sum(e.get("actor") == "follower" and e.get("event") == "ready" for e in log_events(log)) < 2:
            assert time.monotonic() < deadline, "restarted follower never became ready"
            time.sleep(0.1)
        time.sleep(2.0)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)
    ev = log_events(log)
    assert not [e for e in ev if e.get("event") == "crashed"]
    assert not [e for e in ev if e.get("event") == "exited" and e.get("name") == "recorder"]
    rec = read_recording(tmp_path / "runs" / "s1" / "session.mcap", keep_messages=True)
    assert not rec.truncated
    states = [decode(m.data) for m in rec.topic("test/kill/follower/state")]
    seqs = np.array([s.header.seq for s in states])
    restarts = np.flatnonzero(np.diff(seqs) < 0)
    assert len(restarts) == 1  # the restarted follower counts from 0 again
    t = np.array([s.header.t_ns for s in states]) / 1e9
    assert t[restarts[0] + 1] - t[restarts[0]] > 0.3  # and the gap in time is visible
    assert len(states) - restarts[0] > 500  # it ran on after the restart


@pytest.mark.wallclock
def test_bad_commands_are_rejected_counted_and_the_arm_holds(tmp_path):
    port = free_local_port()
    # The ideal plant: on the rig the arm also settles onto its sensor's bias (b / Kc) by itself.
    config = write_config(tmp_path, "realtime", port, "test/bad", profile="ideal", changes={"actors.follower.source": "pose"})
    env = dict(os.environ, MUJOCO_GL="egl")
    cmd = [sys.executable, "-m", "tools.cli", "actor", "follower", "--config", str(config)]
    router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
    follower = subprocess.Popen(cmd, cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
    keys = RigKeys("test/bad")
    session = zenoh.open(zenoh_config(ZenohConfig(embedded_router=f"tcp/127.0.0.1:{port}")))
    try:
        states = session.declare_subscriber(keys.follower_state, zenoh.handlers.RingChannel(64))
        deadline = time.monotonic() + 60
        first = None
        while first is None and time.monotonic() < deadline:
            s = states.try_recv()
            first = decode(s.payload.to_bytes()) if s is not None else None
            time.sleep(0.01)
        assert isinstance(first, FollowerState), "no follower state"
        start = np.array(first.position)
        pub = session.declare_publisher(keys.follower_cmd_pose)
        good = dict(v=1, type="pose_command", seq=0, t_ns=0, tick=0, position=list(start), rotvec=first.rotvec)
        bad = [
            b"not msgpack \xc1",
            msgpack.packb({**good, "position": [0.1, 0.2]}),  # malformed: wrong length
            msgpack.packb({**good, "position": ["a", "b", "c"]}),  # wrongly typed
            msgpack.packb({**good, "position": [start[0], math.nan, start[2]]}),  # non-finite
            encode(PoseCommand(position=[0.3, 0.5, 0.9], rotvec=first.rotvec, header=Header())),  # out of workspace
            encode(LeaderJoints(q=[0.0] * 6)),  # a stream it is not configured to obey
        ]
        for payload in bad:
            pub.put(payload)
            time.sleep(0.05)
        time.sleep(0.5)
        last = None
        while (s := states.try_recv()) is not None:
            last = decode(s.payload.to_bytes())
        assert last.rejected == len(bad)
        assert np.linalg.norm(np.array(last.position) - start) < 0.0005  # the arm did not move
        assert last.status == "holding"
    finally:
        session.close()
        follower.send_signal(signal.SIGTERM)
        _, err = follower.communicate(timeout=30)
        router.close()
    assert follower.returncode == 0
    logged = [json.loads(line) for line in err.splitlines() if line.startswith("{")]
    assert any(e["event"] == "rejected" and "position" in e["error"] for e in logged)


@pytest.mark.wallclock
def test_protective_stop_is_reported_and_cleared_only_by_reset(tmp_path):
    port = free_local_port()
    stop_at_3_n = {"rig.task": "flat-erase", "actors.follower.source": "pose", "actors.follower.safety": {"force_limit_n": 3.0}}
    config = write_config(tmp_path, "realtime", port, "test/stop", changes=stop_at_3_n)
    env = dict(os.environ, MUJOCO_GL="egl")
    router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
    follower = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "actor", "follower", "--config", str(config)],
        cwd=ROOT,
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    keys = RigKeys("test/stop")
    session = zenoh.open(zenoh_config(ZenohConfig(embedded_router=f"tcp/127.0.0.1:{port}")))

    def latest(states, timeout=60.0):
        deadline, last = time.monotonic() + timeout, None
        while last is None and time.monotonic() < deadline:
            while (s := states.try_recv()) is not None:
                last = decode(s.payload.to_bytes())
            time.sleep(0.02)
        assert last is not None, "no follower state"
        return last

    try:
        states = session.declare_subscriber(keys.follower_state, zenoh.handlers.RingChannel(8))
        first = latest(states)
        surface = build_scene("flat-erase").center
        pub = session.declare_publisher(keys.follower_cmd_pose)
        # Press 25 mm into the board at 50 Hz: ~6 N through the holder, above the 3 N limit.
        p0 = np.array(first.position)
        for k in range(150):
            z = max(p0[2] - 0.002 * k, surface[2] - 0.025)
            pub.put(encode(PoseCommand(position=[p0[0], p0[1], z], rotvec=first.rotvec, header=Header(seq=k, tick=k))))
            time.sleep(0.02)
        stopped = latest(states)
        assert stopped.status == "protective_stop"
        assert np.linalg.norm(stopped.wrench[:3]) > 2.0
        # Commands are refused while stopped, and the stop persists without a reset.
        before = stopped.rejected
        pub.put(encode(PoseCommand(position=list(p0), rotvec=first.rotvec)))
        time.sleep(0.5)
        held = latest(states)
        assert held.status == "protective_stop" and held.rejected > before
        assert np.linalg.norm(np.array(held.position) - np.array(stopped.position)) < 0.001  # it holds still
        replies = list(session.get(keys.rpc("follower", "reset"), timeout=5.0))
        assert replies and replies[0].ok is not None
        time.sleep(0.3)
    finally:
        session.close()
        follower.send_signal(signal.SIGTERM)
        _, err = follower.communicate(timeout=30)
        router.close()
    events_ = [json.loads(line)["event"] for line in err.splitlines() if line.startswith("{")]
    first_stop = events_.index("protective_stop")
    assert "protective_stop" not in events_[first_stop + 1 : events_.index("reset")]  # one stop until the reset
    # The held pose still presses the board above the 3 N limit, so the reset is followed by a new stop:
    # clearing it takes the reset *and* a safe state.
    assert "protective_stop" in events_[events_.index("reset") :]


def test_scheduler_refines_a_recorded_demo_over_zenoh_and_resumes_from_its_checkpoint(tmp_path):
    port = free_local_port()
    # The scheduler's mechanics on the ideal plant (the rig's comparison: hasten demo, docs/refinement.md).
    teleop = write_config(tmp_path, "lockstep", port, "test/ref", profile="ideal")
    proc = launch(teleop, tmp_path / "teleop.jsonl")
    proc.communicate(timeout=240)
    assert proc.returncode == 0
    refine = derive_config(
        "sim-refine",
        tmp_path / "refine.toml",
        namespace="test/ref",
        port=port,
        clock="lockstep",
        out_dir=tmp_path / "runs",
        changes={
            "rig.profile": "ideal",
            "rig.task": "peg-in-hole",
            "actors.scheduler.speeds": [2, 3],
            "actors.scheduler.iterations": 2,
            "actors.scheduler.heldout": 1,
        },
    )
    env = dict(os.environ, MUJOCO_GL="egl")
    cmd = [sys.executable, "-m", "tools.cli", "launch", str(refine), "--quiet"]
    first = subprocess.run(cmd + ["--session", "r1"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr[-3000:]
    out = tmp_path / "runs" / "s1" / "peg-in-hole"
    results = json.loads((out / "results.json").read_text())
    m = results["methods"]
    assert set(m["playback"]["dtw_mm"]) == {"2", "3"} and set(m["i2rlc"]["dtw_mm"]) == {"2", "3"}
    # Refinement acts over Zenoh too. On the ideal plant the peg's playback is already at the sensor
    # noise's floor (~0.3 mm since the peg mount's lateral give), so the last iteration is within noise
    # of it; the learning curve must still reach below the playback.
    assert min(m["irlc"]["curve_dtw_mm"]["3"][1:]) < 0.9 * m["playback"]["dtw_mm"]["3"]
    assert m["i2rlc"]["inserted"]["3"] is True and m["i2rlc"]["insertion_depth_mm"]["3"] > 30.0  # the follower's outcome
    rec = read_recording(tmp_path / "runs" / "r1" / "session.mcap")
    methods = {(e["method"], e["speed"]) for e in rec.episodes if e["kind"] == "playback"}
    assert {("playback", 2), ("playback", 3), ("i2rlc", 3), ("irlc", 3)} <= methods
    # held-out replays: one fresh-noise replay of each final in its sitting, one in a new sitting at 3x
    assert {("i2rlc:heldout", 2), ("i2rlc:heldout", 3), ("irlc:heldout", 3), ("playback:new-sitting", 3)} <= methods
    assert set(m["i2rlc"]["heldout_dtw_mm"]) == {"2", "3"} and m["i2rlc"]["heldout_dtw_mm"]["3"]["mean"] > 0
    assert set(m["irlc"]["heldout_new_sitting_dtw_mm"]) == {"3"}
    # the sittings' calibration holds go through the actors too: one after each method's final, one in
    # each new sitting; on the ideal plant (no sensor error) the tool rests where it is held
    assert {("irlc:calibration", 3), ("i2rlc:new-sitting:calibration", 3), ("i2rlc:new-sitting:unadapted", 3)} <= methods
    refined_in = results["sittings"]["refined_in"]
    assert set(refined_in) == set(results["methods_run"]) >= {"playback", "irlc", "i2rlc"}
    assert all(np.linalg.norm(o["offset"][:3]) < 1e-3 for o in refined_in.values()), refined_in
    # A second run resumes from the checkpoint: every execution replayed, the same results.
    second = subprocess.run(cmd + ["--session", "r2"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert second.returncode == 0, second.stderr[-3000:]
    done = [json.loads(line) for line in second.stderr.splitlines() if '"event": "done"' in line and '"scheduler"' in line]
    assert done and done[0]["replayed_from_checkpoint"] > 0
    assert json.loads((out / "results.json").read_text()) == results
    assert not [e for e in read_recording(tmp_path / "runs" / "r2" / "session.mcap").episodes if e["kind"] == "playback"]
