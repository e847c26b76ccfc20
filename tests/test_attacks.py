"""tools/adversarial/attacks/ against the OPEN profile (the sim configs'): a realtime sim follower with a camera
on a router on 127.0.0.1, an attacker that is just another client of it. What an outsider could do
on an open rig, it does; what the follower already refuses (a scene reset outside its
workspace box, garbage), it refuses."""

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
from tools.adversarial.attacks import ALL, MOVED_MM, client_config, open_session, results_table_md, run_attacks
from tools.cli.rig_configs import derive_config

pytestmark = pytest.mark.wallclock  # realtime rigs / emulators / namespaces: see conftest.py

ROOT = Path(__file__).resolve().parents[1]
NS = "test/attacks"


@pytest.fixture(scope="module")
def open_rig(tmp_path_factory):
    """A router and a realtime follower (source pose, camera 10 Hz) as a process; its endpoint."""
    tmp = tmp_path_factory.mktemp("attacks")
    port = free_local_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    cfg = derive_config(
        "sim-refine",
        tmp / "rig.toml",
        namespace=NS,
        port=port,
        clock="realtime",
        out_dir=tmp / "runs",
        actors=["follower"],
        changes={
            "rig.profile": "ideal",
            "rig.task": "peg-in-hole",
            "actors.follower.camera_rate_hz": 10.0,
            "actors.follower.camera_width": 64,
            "actors.follower.camera_height": 48,
        },
    )
    router = zenoh.open(router_config(endpoint))
    log = open(tmp / "follower.log", "w")  # noqa: SIM115 - the child owns it
    follower = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "actor", "follower", "--config", str(cfg)],
        cwd=ROOT,
        env=dict(os.environ, MUJOCO_GL="egl"),
        stderr=log,
    )
    try:
        probe = open_session(client_config(endpoint))
        try:
            deadline = time.monotonic() + 60
            while not [r for r in probe.liveliness().get(f"{NS}/@alive/follower", timeout=1.0) if r.ok is not None]:
                assert follower.poll() is None, Path(log.name).read_text()[-3000:]
                assert time.monotonic() < deadline, "the follower never became alive"
                time.sleep(0.2)
        finally:
            probe.close()
        time.sleep(2.0)  # past the power-on settling: the idle arm is still
        yield endpoint
    finally:
        follower.send_signal(signal.SIGTERM)
        follower.wait(timeout=30)
        log.close()
        router.close()


def test_on_the_open_profile_an_outsider_achieves_what_an_open_rig_allows(open_rig):
    c = client_config(open_rig)
    t0 = time.monotonic()
    results = run_attacks(NS, attacker_config=c, observer_config=c)
    took = time.monotonic() - t0
    print(results_table_md(results))
    r = {x.name: x for x in results}
    assert list(r) == list(ALL)
    assert took < 60
    # The arm moved where the attacker sent it: every pose command accepted (the follower obeys
    # cmd/pose; it does not even subscribe leader/joints).
    move = r["move_arm"]
    assert move.achieved and move.measured["rig_idle"]
    assert move.measured["pose_command"]["counts_delta"] == [100, 100, 0, 0]
    assert move.measured["leader_joints"]["counts_delta"] is None
    assert 8.0 < move.measured["pose_command"]["toward_target_mm"] < 12.0
    assert move.measured["leader_joints"]["toward_target_mm"] < MOVED_MM  # not obeyed: it did not move
    # A stop reset is answered; a scene reset far away too, and the TCP jumps there.
    assert r["reset_stop"].achieved and r["reset_stop"].measured["replies"] == [{"ok": True, "cleared": False}]
    far = r["reset_scene_far"]
    assert far.achieved and abs(far.measured["tcp_jump_mm"] - far.measured["distance_mm"]) < 5.0
    # ... but not outside the workspace box: the follower refuses that already.
    outside = r["reset_scene_outside"]
    assert not outside.achieved and "outside the workspace box" in outside.measured["replies"][0]["error"]
    assert r["read_camera"].achieved and r["read_camera"].measured["sizes"] == [[64, 48]]
    alive = r["forge_alive"]
    assert alive.achieved and alive.measured["tokens_before"] == 0 and alive.measured["tokens_after_undeclare"] == 0
    # The forged outcome is the first reply whenever it comes after the follower's.
    outcome = r["answer_outcome"]
    assert outcome.achieved and outcome.measured["queries"] == 50
    assert outcome.measured["rounds"]["delay_50ms"]["forged_first"] >= 15
    forged = r["forge_state"]
    assert forged.achieved and forged.measured["forged_delivered"] == 100
    # The flood is refused and counted, every payload; the follower lives on at its rate.
    flood = r["flood"]
    assert not flood.achieved and flood.measured["follower_alive"] and flood.measured["states_per_s_after"] > 100
    sent_on_pose = flood.measured["sent"] // 2
    assert flood.measured["pose_command_counts_delta"] == [sent_on_pose, 0, sent_on_pose, 0]


def test_an_attacker_that_cannot_connect_achieves_nothing_and_the_cli_reports_json(open_rig):
    dead = client_config(f"tcp/127.0.0.1:{free_local_port()}")
    results = run_attacks(NS, attacker_config=dead, observer_config=client_config(open_rig))
    assert [x.name for x in results] == list(ALL)
    assert all(not x.achieved and x.detail.startswith("could not connect: ") for x in results)
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.adversarial.attacks",
            "--namespace",
            NS,
            "--connect",
            open_rig,
            "--attacks",
            "reset_stop,read_camera",
            "--json",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 0, run.stderr[-2000:]
    out = {x["name"]: x for x in json.loads(run.stdout)}
    assert set(out) == {"reset_stop", "read_camera"}
    assert out["reset_stop"]["achieved"] and out["read_camera"]["achieved"]
