"""A follower that cannot keep its 500 Hz says so: over each second, the rate its loop achieved and
the share of periods it missed (core.timing.LoopHealth); more than 1 % missed is `degraded`, in its
status (`<ns>/follower/status`: health, rate_hz, missed_share), its log and the view. Once, on a
loaded machine the realtime follower ran at 167 Hz with its status `ok` and the live page green."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import pytest
import zenoh

from actors.runtime import free_local_port, router_config, zenoh_config
from core.config import ZenohConfig
from core.keys import RigKeys
from core.messages import ActorStatus, Header, MessageError, decode, encode
from core.timing import CONTROL_RATE_HZ, DEGRADED_MISSED_SHARE, LoopHealth
from tools.cli.rig_configs import derive_config
from tools.view.page import PageFeed

ROOT = Path(__file__).resolve().parents[1]


def run_loop(health: LoopHealth, seconds: float, rate: float, missed_every: int | None, t0: float = 0.0) -> list[str]:
    """Feed `health` a loop at `rate` for `seconds` (every `missed_every`-th cycle missed); the state changes seen."""
    changes = []
    n = int(seconds * rate)
    for k in range(n):
        if health.observe(t0 + k / rate, missed_every is not None and k % missed_every == 0):
            changes.append(health.state)
    return changes


def test_a_loop_that_misses_more_than_one_percent_of_a_second_is_degraded_until_it_recovers():
    h = LoopHealth(500.0)
    assert run_loop(h, 3.0, 500.0, None) == [] and h.state == "ok" and h.achieved_hz == pytest.approx(500.0, rel=1e-3)
    assert h.windows == 2  # a window is a whole second of the loop's own clock
    # 2 % of the periods missed (and the loop slowed to 167 Hz): one change, to degraded
    assert run_loop(h, 3.0, 167.0, 50, t0=3.0) == ["degraded"]
    assert h.achieved_hz == pytest.approx(167.0, rel=0.01) and h.missed_share > DEGRADED_MISSED_SHARE
    # back at 500 Hz with 0.5 % missed: ok again, one change
    assert run_loop(h, 3.0, 500.0, 200, t0=6.0) == ["ok"]
    assert h.degraded_windows >= 2


def test_the_status_carries_the_health_and_bad_values_are_refused():
    st = ActorStatus(actor="follower", inputs={}, health="degraded", rate_hz=167.2, missed_share=0.41, header=Header(seq=3))
    back = decode(encode(st))
    assert (back.health, back.rate_hz, back.missed_share) == ("degraded", 167.2, 0.41)
    old = decode(encode(ActorStatus(actor="recorder", inputs={})))  # an actor without a loop
    assert (old.health, old.rate_hz) == ("ok", 0.0)
    for field, value in (("health", "fine"), ("rate_hz", float("nan")), ("missed_share", 1.5), ("rate_hz", True)):
        raw = msgpack.unpackb(encode(st))
        raw[field] = value
        with pytest.raises(MessageError, match=field):
            decode(msgpack.packb(raw))


def test_the_page_shows_the_loop_rate():
    feed = PageFeed("ns")
    q = feed.subscribe()
    q.get_nowait()  # hello
    feed.on_message("ns/follower/status", ActorStatus(actor="follower", inputs={}, health="degraded", rate_hz=167.0))
    event = q.get_nowait().decode()
    assert "event: actors" in event and '"health":"degraded"' in event and '"rate_hz":167.0' in event


@pytest.mark.wallclock
def test_a_starved_realtime_follower_reports_degraded_with_the_rate_it_achieved(tmp_path):
    port, ns = free_local_port(), "test/health"
    cfg = derive_config(
        "sim-refine", tmp_path / "rig.toml", namespace=ns, port=port, clock="realtime", out_dir=tmp_path, actors=["follower"]
    )
    router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
    log = tmp_path / "follower.log"
    follower = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "actor", "follower", "--config", str(cfg)],
        cwd=ROOT,
        env={**os.environ, "MUJOCO_GL": "egl"},
        stderr=log.open("w"),
    )
    statuses: list[ActorStatus] = []
    lock = threading.Lock()

    def on_status(sample: zenoh.Sample) -> None:
        st = decode(sample.payload.to_bytes())
        with lock:
            statuses.append(st)

    client = zenoh.open(zenoh_config(ZenohConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",))))
    client.declare_subscriber(RigKeys(ns).status("follower"), on_status)
    hogs: list[subprocess.Popen] = []
    try:
        deadline = time.monotonic() + 60
        while not any(s.rate_hz > 0 for s in list(statuses)):  # its loop has run a whole second
            assert follower.poll() is None and time.monotonic() < deadline, log.read_text()[-2000:]
            time.sleep(0.1)
        # a loaded machine: the follower at the lowest priority beside busy processes on every core
        os.setpriority(os.PRIO_PROCESS, follower.pid, 19)
        for _ in range(2 * (os.cpu_count() or 2)):
            hogs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"]))
        deadline = time.monotonic() + 30
        while not any(s.health == "degraded" for s in list(statuses)):
            assert time.monotonic() < deadline, [(s.health, s.rate_hz, s.missed_share) for s in statuses[-5:]]
            time.sleep(0.1)
        degraded = next(s for s in statuses if s.health == "degraded")
        # Late periods are caught up (CycleTimer resyncs only past a whole period), so the achieved
        # rate can stay at 500 Hz while the share missed is what says degraded. The status rounds the
        # share to 4 places: a window judged on 1.004 % reads 0.01.
        assert degraded.missed_share >= DEGRADED_MISSED_SHARE and 0 < degraded.rate_hz <= 1.01 * CONTROL_RATE_HZ
    finally:
        for h in hogs:
            h.kill()
            h.wait()
        client.close()
        follower.send_signal(signal.SIGTERM)
        follower.wait(timeout=30)
        router.close()
    events = [line for line in log.read_text().splitlines() if '"event": "degraded"' in line]
    assert events and '"achieved_hz"' in events[0]
