"""The dataset writer: EpisodeAssembler (pure) and the episode-atomic LeRobot appender."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("av")

from core.dataset_writer import EpisodeAssembler, EpisodeError, episode_features, replay  # noqa: E402
from core.io.lerobot import EPISODES_PATH, LeRobotAppender, read_lerobot  # noqa: E402
from core.messages import CameraFrame, Episode, FollowerState, Header, PoseCommand  # noqa: E402
from core.timing import STEPS_PER_TICK  # noqa: E402

pytestmark = pytest.mark.wallclock  # realtime rigs / emulators / namespaces: see conftest.py

W = H = 16


def _tick(t: int, status: str = "ok", frame: bool = True) -> list:
    x = [0.4 + 0.001 * t, 0.0, 0.3]
    out = [
        PoseCommand(position=x, rotvec=[3.1, 0.0, 0.0], header=Header(tick=t)),
        FollowerState(
            step=t * STEPS_PER_TICK + STEPS_PER_TICK - 1,
            q=[0.0] * 6,
            position=x,
            rotvec=[3.1, 0.0, 0.01 * t],
            wrench=[0.1 * t] * 6,
            ref_position=x,
            ref_rotvec=[3.1, 0.0, 0.0],
            status=status,
            rejected=0,
            header=Header(tick=t),
        ),
    ]
    if frame:
        out.append(CameraFrame(width=W, height=H, rgb=bytes([(7 * t) % 256]) * (W * H * 3), header=Header(tick=t)))
    return out


def _episode(n: int, first: int, ticks: int, end: str = "end", stop_at: int | None = None, no_frame: int | None = None) -> list:
    marker = dict(episode=n, kind="rollout", task="peg-in-hole", method="i2rlc", speed=10)
    msgs = [Episode(event="start", header=Header(tick=first), **marker)]
    for t in range(first, first + ticks):
        msgs += _tick(t, "protective_stop" if stop_at is not None and t >= stop_at else "ok", frame=t != no_frame)
    msgs.append(Episode(event=end, header=Header(tick=first + ticks), **marker))
    return msgs


def test_stop_is_skipped_and_abort_discarded():
    msgs = _episode(0, 0, 10) + _episode(1, 10, 10, stop_at=15) + _episode(2, 20, 10, end="abort") + _episode(3, 30, 8)
    asm = EpisodeAssembler(camera="front")
    done = replay(msgs, asm)
    assert [d.meta["rollout"] for d in done] == [0, 2]  # numbered among the finished (an abort is not)
    assert asm.counts.skipped_stop == [1] and asm.counts.aborted == 1
    a, b = done
    assert a.raw["image"].shape == (10, H, W, 3) and list(a.raw["tick"]) == list(range(10))
    assert list(b.raw["tick"]) == list(range(30, 38))
    np.testing.assert_allclose(a.raw["wrench"][3], [0.3] * 6)


def test_missing_frame_names_episode_and_tick():
    asm = EpisodeAssembler(camera="front")
    with pytest.raises(EpisodeError, match=r"rollout episode 0: no front camera frame for tick 4"):
        replay(_episode(0, 0, 10, no_frame=4), asm)


def test_an_episode_waits_for_its_last_ticks_data():
    msgs = _episode(0, 0, 6)
    end = msgs.pop()
    last = msgs[-3:]  # the last tick's command, state, frame arrive after the end marker
    msgs = msgs[:-3]
    asm = EpisodeAssembler()
    assert [asm.feed(m) for m in msgs + [end]][-1] == []
    out = [d for m in last for d in asm.feed(m)]
    assert len(out) == 1 and len(out[0].raw["tick"]) == 6


def _append_all(root, episodes):
    app = LeRobotAppender(root, fps=50, camera="front")
    for d in episodes:
        if app.origin is None:
            app.origin = d.raw["rotation"][0]
        app.append(episode_features(d.raw, app.origin, d.meta), (d.raw["tick"] - d.raw["tick"][0]) / 50.0)
    return app


def test_a_crash_before_the_meta_leaves_the_previous_episodes(tmp_path, monkeypatch):
    done = replay(_episode(0, 0, 10) + _episode(1, 10, 12) + _episode(2, 22, 9), EpisodeAssembler())
    root = tmp_path / "ds"
    _append_all(root, done[:2])
    app = LeRobotAppender(root)
    assert app.episodes == 2

    def crash():
        raise KeyboardInterrupt("killed")

    monkeypatch.setattr(app, "_write_meta", crash)
    with pytest.raises(KeyboardInterrupt):
        app.append(episode_features(done[2].raw, app.origin, done[2].meta))
    assert (root / "data/chunk-000/file-002.parquet").exists()  # the orphan
    back = read_lerobot(root)
    assert len(back.episodes) == 2 and [len(e.pose) for e in back.episodes] == [10, 12]
    assert json.loads((root / "meta/info.json").read_text())["total_episodes"] == 2
    monkeypatch.undo()
    again = LeRobotAppender(root)  # restarted: continues the numbering
    assert again.episodes == 2
    assert again.append(episode_features(done[2].raw, again.origin, done[2].meta)) == 2
    back = read_lerobot(root)
    assert [len(e.pose) for e in back.episodes] == [10, 12, 9]
    info = json.loads((root / "meta/info.json").read_text())
    assert (info["total_episodes"], info["total_frames"]) == (3, 31)
    # the same episodes written in one go give the same dataset
    _append_all(tmp_path / "one", done)
    import pyarrow.parquet as pq

    for rel in (EPISODES_PATH, "data/chunk-000/file-002.parquet", "meta/tasks.parquet"):
        assert pq.read_table(root / rel).equals(pq.read_table(tmp_path / "one" / rel)), rel
    for rel in ("meta/info.json", "meta/stats.json", "meta/hasten.json"):
        assert (root / rel).read_text() == (tmp_path / "one" / rel).read_text(), rel
    for a, b in zip(back.episodes, read_lerobot(tmp_path / "one").episodes, strict=True):
        np.testing.assert_array_equal(a.image, b.image)
        np.testing.assert_array_equal(a.pose, b.pose)


def test_a_gap_in_the_ticks_is_refused_at_write_time(tmp_path):
    msgs = [m for m in _episode(0, 0, 10) if m.header.tick != 5 or isinstance(m, Episode)]
    (d,) = replay(msgs, EpisodeAssembler())
    app = LeRobotAppender(tmp_path / "ds")
    app.origin = np.eye(3)
    with pytest.raises(ValueError, match=r"episode 0, frame 5: timestamp"):
        app.append(episode_features(d.raw, app.origin, d.meta), (d.raw["tick"] - d.raw["tick"][0]) / 50.0)
    assert not (tmp_path / "ds" / EPISODES_PATH).exists()


# --- live: a router, a recorder and a dataset writer as processes on 127.0.0.1 -------------------
def test_live_writer_matches_the_offline_dataset_of_the_recording(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    import pyarrow.parquet as pq
    import zenoh

    from actors.runtime import free_local_port, router_config, zenoh_config
    from core.config import ZenohConfig
    from core.keys import RigKeys
    from core.messages import encode
    from tools.cli.rig_configs import deploy_config, derive_config

    root_dir = Path(__file__).resolve().parents[1]
    ns = "test/dsw"
    port = free_local_port()
    live = tmp_path / "live"
    # sim-rollouts' recorder, follower (no camera) and dataset writer (named "writer"), clients of a
    # router this test runs
    writer = deploy_config("sim-rollouts")["actors"]["dataset_writer"]
    cfg = derive_config(
        "sim-rollouts",
        tmp_path / "rig.toml",
        namespace=ns,
        clock="realtime",
        out_dir=tmp_path / "runs",
        actors=["recorder", "follower"],
        remove=[
            "zenoh.embedded_router",
            "actors.follower.camera_rate_hz",
            "actors.follower.camera_width",
            "actors.follower.camera_height",
        ],
        changes={
            "rig.task": "peg-in-hole",
            "zenoh.mode": "client",
            "zenoh.connect": [f"tcp/127.0.0.1:{port}"],
            "actors.writer": {**writer, "out": str(live)},
        },
    )
    router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
    client = zenoh.open(zenoh_config(ZenohConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",))))
    keys = RigKeys(ns)
    env = dict(os.environ, MUJOCO_GL="egl")
    procs = {}
    try:
        for name in ("recorder", "writer"):
            log = open(tmp_path / f"{name}.log", "w")  # noqa: SIM115 - the child owns it
            procs[name] = subprocess.Popen(
                [sys.executable, "-m", "tools.cli", "actor", name, "--config", str(cfg), "--session", "s1"],
                cwd=root_dir,
                env=env,
                stderr=log,
            )
        for name, p in procs.items():
            deadline = time.monotonic() + 30
            while not list(client.liveliness().get(keys.alive(name), timeout=1.0)):
                assert p.poll() is None and time.monotonic() < deadline, (tmp_path / f"{name}.log").read_text()[-2000:]
                time.sleep(0.1)
        time.sleep(0.5)  # the subscriptions reach the router
        block = dict(congestion_control=zenoh.CongestionControl.BLOCK)
        for msg in _episode(0, 0, 12) + _episode(1, 12, 10, stop_at=18):
            key = {
                "episode": keys.episodes,
                "pose_command": keys.follower_cmd_pose,
                "follower_state": keys.follower_state,
                "camera_frame": keys.follower_camera("front"),
            }[msg.TYPE]
            client.put(key, encode(msg), encoding=zenoh.Encoding("application/msgpack"), **block)
            time.sleep(0.002)
        deadline = time.monotonic() + 30
        while "episode_skipped" not in (tmp_path / "writer.log").read_text():
            assert time.monotonic() < deadline, (tmp_path / "writer.log").read_text()[-2000:]
            time.sleep(0.1)
        time.sleep(0.5)  # the recorder flushes
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        codes = {n: p.wait(timeout=30) for n, p in procs.items()}
        client.close()
        router.close()
    assert codes == {"recorder": 0, "writer": 0}, (tmp_path / "writer.log").read_text()[-2000:]
    log = (tmp_path / "writer.log").read_text()
    assert log.count('"episode_written"') == 1 and log.count('"episode_skipped"') == 1
    mcap = tmp_path / "runs" / "s1" / "session.mcap"
    offline = tmp_path / "offline"
    r = subprocess.run(
        [sys.executable, "-m", "tools.cli", "dataset", str(mcap), "--out", str(offline), "--format", "lerobot"],
        cwd=root_dir,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    a, b = read_lerobot(live), read_lerobot(offline)
    assert len(a.episodes) == len(b.episodes) == 1
    for x, y in zip(a.episodes, b.episodes, strict=True):
        for name in ("image", "pose", "wrench", "action"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name))
    for rel in ("data/chunk-000/file-000.parquet", "meta/tasks.parquet"):
        assert pq.read_table(live / rel).equals(pq.read_table(offline / rel)), rel
    ea, eb = (pq.read_table(d / EPISODES_PATH).to_pylist() for d in (live, offline))
    for row in ea + eb:
        row["hasten/meta"] = {k: v for k, v in json.loads(row["hasten/meta"]).items() if k != "source"}
    assert ea == eb
    for rel in ("meta/info.json", "meta/stats.json"):
        assert (live / rel).read_text() == (offline / rel).read_text(), rel
    video = "videos/observation.images.front/chunk-000/file-000.mp4"
    assert (live / video).read_bytes() == (offline / video).read_bytes()  # libx264 here is deterministic
