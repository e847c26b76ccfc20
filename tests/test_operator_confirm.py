"""The operator in the loop: with `actors.scheduler.confirm = "outcome"` the refinement waits before
each playback until an operator says the scene is ready (`hasten confirm --as alice`), and after it
for the outcome the operator saw (`--inserted yes`), which results.json keeps beside the measured
one. A confirmation out of turn is refused, naming why; only operators may call it under the lab
profile's ACL. A real rig through the actors (lockstep sim, its router on 127.0.0.1)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from rig import launch_to_end

from actors.runtime import free_local_port
from core.config import load_config
from core.keys import RigKeys
from core.network import CALL, SERVE, Identity, permissions
from tools.cli.rig_configs import derive_config

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, MUJOCO_GL="egl")


def hasten(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", *args], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60
    )


def wait_for(log: Path, event: str, count: int, proc: subprocess.Popen, timeout: float = 120) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        lines = [json.loads(x) for x in log.read_text().splitlines() if x.startswith("{")] if log.exists() else []
        seen = [e for e in lines if e.get("event") == event]
        if len(seen) >= count:
            return seen[count - 1]
        assert proc.poll() is None, log.read_text()[-3000:]
        assert time.monotonic() < deadline, f"no {event} #{count}"
        time.sleep(0.1)


def waiting_rig(tmp_path: Path, ns: str, port: int) -> tuple[Path, Path, subprocess.Popen]:
    """A peg demonstration recorded, then its refinement launched (one playback at 2x) with the
    scheduler waiting for an operator before and after it: the config, the launch's log, the launch."""
    common = {"rig.task": "peg-in-hole", "rig.out_dir": str(tmp_path), "zenoh.operators": ["alice"]}
    teleop = derive_config("sim-teleop", tmp_path / "teleop.toml", namespace=ns, port=port, changes=common)
    launch_to_end(teleop, "demo")
    changes = {
        **common,
        "actors.scheduler.speeds": [2],
        "actors.scheduler.iterations": 1,
        "actors.scheduler.methods": ["playback"],
        "actors.scheduler.heldout": 0,
        "actors.scheduler.confirm": "outcome",
    }
    cfg = derive_config("sim-refine", tmp_path / "refine.toml", namespace=ns, port=port, changes=changes)
    log = tmp_path / "refine.log"
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "launch", str(cfg), "--session", "refine", "--quiet"],
        cwd=ROOT, env=ENV, stderr=log.open("w"), stdout=subprocess.DEVNULL,
    )  # fmt: skip
    return cfg, log, proc


def test_the_scheduler_waits_for_the_operator_and_keeps_the_outcome_they_give(tmp_path):
    cfg, log, proc = waiting_rig(tmp_path, "test/confirm", free_local_port())
    try:
        ready = wait_for(log, "waiting_for_operator", 1, proc)
        assert ready["phase"] == "ready" and ready["playback"] == "playback 2x #1"
        time.sleep(1.0)  # it waits: no playback episode starts meanwhile
        assert not [x for x in log.read_text().splitlines() if '"event": "episode_start"' in x or '"event": "iteration"' in x]
        early = hasten("confirm", "--config", str(cfg), "--as", "alice", "--inserted", "yes")
        assert early.returncode == 1 and "has not been played yet" in early.stdout
        ok = hasten("confirm", "--config", str(cfg), "--as", "alice")
        assert ok.returncode == 0 and "confirmed: playback 2x #1 (ready)" in ok.stdout, ok.stdout + ok.stderr
        after = wait_for(log, "waiting_for_operator", 2, proc)
        assert after["phase"] == "outcome"
        bare = hasten("confirm", "--config", str(cfg), "--as", "alice")
        assert bare.returncode == 1 and "give its outcome" in bare.stdout
        judged = hasten("confirm", "--config", str(cfg), "--as", "alice", "--inserted", "yes")
        assert judged.returncode == 0, judged.stdout + judged.stderr
        hold = wait_for(log, "waiting_for_operator", 3, proc)  # the sitting's calibration hold: ready, no outcome
        assert hold["phase"] == "ready" and hold["playback"] == "playback:calibration 2x #1"
        assert hasten("confirm", "--config", str(cfg), "--as", "alice").returncode == 0
        assert proc.wait(timeout=120) == 0, log.read_text()[-3000:]
    finally:
        if proc.poll() is None:
            proc.kill()
    confirmed = [json.loads(x) for x in log.read_text().splitlines() if '"event": "operator_confirmed"' in x]
    assert [(e["phase"], e["operator"]) for e in confirmed] == [("ready", "alice"), ("outcome", "alice"), ("ready", "alice")]
    results = json.loads((tmp_path / "demo" / "peg-in-hole" / "results.json").read_text())
    playback = results["methods"]["playback"]
    assert playback["operator_inserted"] == {"2": True}  # beside the measured insertion depth
    assert "2" in playback["insertion_depth_mm"]
    late = hasten("confirm", "--config", str(cfg), "--as", "alice")
    assert late.returncode == 1  # nothing waits now


def test_only_operators_may_confirm_under_the_acl():
    config = load_config(ROOT / "deploy" / "lab-refine.toml", paths=False)
    key = RigKeys(config.rig.namespace).rpc("scheduler", "confirm")
    may_call = {
        (i.role, i.name)
        for i in [Identity("operator", o) for o in config.zenoh.operators]
        if (CALL, key) in permissions(config, i)
    }
    assert may_call == {("operator", o) for o in config.zenoh.operators}
    others = [Identity("actor", a) for a in config.actors] + [Identity("viewer", v) for v in config.zenoh.viewers]
    assert not [i for i in others if (CALL, key) in permissions(config, i)]
    assert (SERVE, key) in permissions(config, Identity("actor", "scheduler"))


def test_the_operator_confirms_from_the_page_with_a_key_press(tmp_path):
    """`hasten view --page --operator alice`: in a headless Chromium, `r` tells the waiting
    scheduler the scene is ready and, after the playback, `n` that the peg was not inserted; the
    page's `POST /confirm` refuses a request without the page's token, or not sent as JSON."""
    import asyncio
    import urllib.error
    import urllib.request

    import pytest
    import websockets
    from test_view_page import CHROMIUM, DevTools, page_socket, start_chromium

    from actors.runtime import wait_listening

    if not CHROMIUM.exists():
        if os.environ.get("HASTEN_REQUIRE_CHROMIUM"):
            raise AssertionError(f"{CHROMIUM} is missing (CI installs it)")
        pytest.skip(f"needs Debian's Chromium at {CHROMIUM}")
    port, ws_port, page_port = free_local_port(), free_local_port(), free_local_port()
    cfg, log, rig = waiting_rig(tmp_path, "test/page", port)
    view_log = tmp_path / "view.log"
    cmd = ["view", "--config", str(cfg), "--port", str(ws_port), "--page", "--page-port", str(page_port), "--operator", "alice"]
    view = subprocess.Popen([sys.executable, "-m", "tools.cli", *cmd], cwd=ROOT, env=ENV, stderr=view_log.open("w"))
    url = f"http://127.0.0.1:{page_port}/"
    chrome = None
    try:
        wait_for(log, "waiting_for_operator", 1, rig)
        wait_listening(page_port, view, "hasten view --page", timeout_s=20)
        for body, ctype, code, why in (
            (b'{"inserted": true}', "application/json", 403, "token"),
            (b"token=x", "application/x-www-form-urlencoded", 415, "application/json"),
        ):
            request = urllib.request.Request(url + "confirm", data=body, method="POST", headers={"Content-Type": ctype})
            with pytest.raises(urllib.error.HTTPError) as err:
                urllib.request.urlopen(request, timeout=10)
            assert err.value.code == code and why in err.value.read().decode()
        assert not [x for x in log.read_text().splitlines() if '"event": "operator_confirmed"' in x]

        profile = tmp_path / "chrome"
        chrome = start_chromium(profile, url)

        async def operate() -> list:
            deadline = time.monotonic() + 30
            async with websockets.connect(await page_socket(chrome, profile, url, deadline), max_size=None) as ws:
                dt = DevTools(ws)
                while not await dt.evaluate("!!(window.hastenView && !document.getElementById('operator').hidden)"):
                    assert time.monotonic() < deadline, "the page shows no operator keys"
                    await asyncio.sleep(0.1)

                async def press(key: str, answers: int) -> None:
                    for kind in ("keyDown", "keyUp"):
                        await dt.call("Input.dispatchKeyEvent", type=kind, key=key, text=key if kind == "keyDown" else "")
                    until = time.monotonic() + 30
                    while (await dt.evaluate("hastenView.confirms.length")) < answers:
                        assert time.monotonic() < until, f"no answer to the key {key!r}"
                        await asyncio.sleep(0.1)

                await press("r", 1)  # the scene is ready
                wait_for(log, "waiting_for_operator", 2, rig)
                await press("n", 2)  # after the playback: the peg was not inserted
                wait_for(log, "waiting_for_operator", 3, rig)
                await press("r", 3)  # the sitting's calibration hold may move the arm
                return await dt.evaluate("hastenView.confirms")

        answers = asyncio.run(operate())
        assert [a["ok"] for a in answers] == [True, True, True], answers
        assert [a["reply"]["confirmed"] for a in answers] == ["ready", "outcome", "ready"]
        assert rig.wait(timeout=120) == 0, log.read_text()[-3000:]
    finally:
        for p in (chrome, rig):
            if p is not None and p.poll() is None:
                p.kill()
        view.terminate()
        view.wait(timeout=30)
    confirmed = [json.loads(x) for x in log.read_text().splitlines() if '"event": "operator_confirmed"' in x]
    assert [(e["phase"], e["operator"]) for e in confirmed] == [("ready", "alice"), ("outcome", "alice"), ("ready", "alice")]
    results = json.loads((tmp_path / "demo" / "peg-in-hole" / "results.json").read_text())
    assert results["methods"]["playback"]["operator_inserted"] == {"2": False}
    stopped = [json.loads(x) for x in view_log.read_text().splitlines() if '"event": "stopped"' in x]
    assert stopped and stopped[-1]["page_confirmed"] == 3
