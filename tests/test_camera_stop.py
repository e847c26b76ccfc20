"""The realtime follower's camera renders on a thread of its own, which owns the GL context from the
first frame to its freeing: a follower stopped while frames are being rendered exits 0. (Once its
context was freed from the main thread on stop: `EGL_BAD_ACCESS` in `eglMakeCurrent`, exit 1, in 2
of 2 runs, and the supervisor said nothing.)"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from actors.runtime import free_local_port, router_config
from tools.cli.rig_configs import derive_config

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.wallclock
def test_a_realtime_follower_rendering_frames_stops_cleanly(tmp_path):
    port = free_local_port()
    cfg = derive_config(
        "sim-refine",
        tmp_path / "rig.toml",
        namespace="test/camera-stop",
        port=port,
        clock="realtime",
        out_dir=tmp_path,
        actors=["follower"],
        changes={"actors.follower.camera_rate_hz": 25.0},
    )
    router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
    try:
        for run in range(2):
            log = tmp_path / f"follower-{run}.log"
            proc = subprocess.Popen(
                [sys.executable, "-m", "tools.cli", "actor", "follower", "--config", str(cfg)],
                cwd=ROOT,
                env={**os.environ, "MUJOCO_GL": "egl"},
                stderr=log.open("w"),
            )
            deadline = time.monotonic() + 60
            while '"event": "started"' not in log.read_text():
                assert proc.poll() is None and time.monotonic() < deadline, log.read_text()[-2000:]
                time.sleep(0.1)
            time.sleep(1.5)  # frames are being rendered
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(timeout=30) == 0, log.read_text()[-3000:]
            events = [json.loads(line) for line in log.read_text().splitlines() if line.startswith("{")]
            assert not [e for e in events if e.get("event") in ("thread_died", "crashed")]
            done = [e for e in events if e.get("event") == "loop_done"]
            assert done and done[-1]["steps"] > 0
    finally:
        router.close()
