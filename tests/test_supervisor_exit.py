"""The supervisor tells the truth about its actors: one that fails at any moment, its stop included
(exits non-zero on SIGTERM, as a follower whose camera crashed in its GL context did, or must be
killed), makes the run exit 1 and names it on stderr, even though the producer finished; a clean run
exits 0. The supervisor is the real one (actors/supervisor.py) with its real router; its children
are real processes that behave as such actors do (started in place of `hasten actor`)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from actors.runtime import free_local_port
from actors.supervisor import Supervisor
from core.config import load_config
from tools.cli.rig_configs import derive_config

# A child that runs until SIGTERM and then exits with `at_stop` (None: ignores SIGTERM), or exits
# with `now` after `after_s`.
CHILD = """
import signal, sys, time
at_stop, now, after_s = {at_stop!r}, {now!r}, {after_s!r}
if at_stop is None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
else:
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(at_stop))
t0 = time.monotonic()
while True:
    time.sleep(0.02)
    if now is not None and time.monotonic() - t0 > after_s:
        sys.exit(now)
"""


def supervisor(tmp_path, behaviour: dict[str, dict]) -> Supervisor:
    cfg = derive_config(
        "sim-refine",
        tmp_path / "rig.toml",
        namespace="test/supervisor",
        port=free_local_port(),
        out_dir=tmp_path,
        actors=["recorder", "follower", "scheduler"],
        changes={"supervisor.stop_timeout_s": 1.5, "actors.follower.restart": "never", "actors.recorder.restart": "never"},
    )
    sup = Supervisor(load_config(cfg), None, "s1", [])

    def spawn(child) -> None:
        b = {"at_stop": 0, "now": None, "after_s": 0.0, **behaviour.get(child.actor.name, {})}
        child.proc = subprocess.Popen([sys.executable, "-c", CHILD.format(**b)])
        child.restart_at = None

    sup._spawn = spawn
    return sup


def run(sup: Supervisor, capsys) -> tuple[int, str]:
    code = sup.run()
    return code, capsys.readouterr().err


def test_a_clean_run_exits_0(tmp_path, capsys):
    code, err = run(supervisor(tmp_path, {"scheduler": {"now": 0, "after_s": 0.5}}), capsys)
    assert code == 0 and "hasten: actor" not in err


@pytest.mark.parametrize(
    ("who", "behaviour", "said"),
    [
        ("follower", {"at_stop": 1}, "follower exited 1 at its stop"),  # the camera's crash at stop
        ("recorder", {"at_stop": None}, "recorder did not stop within 1.5 s of SIGTERM and was killed"),
        ("follower", {"now": 1, "after_s": 0.2}, "follower exited 1 (restart = 'never')"),  # mid-run, not restarted
    ],
)
def test_an_actor_that_fails_makes_the_run_fail_and_is_named(tmp_path, capsys, who, behaviour, said):
    producer_done = {"now": 0, "after_s": 1.0}  # the producer finishes cleanly all the same
    code, err = run(supervisor(tmp_path, {"scheduler": producer_done, who: behaviour}), capsys)
    assert code == 1, err
    assert f"hasten: actor {said}" in err
    assert '"event": "failed"' in err


def test_a_producer_that_fails_gives_its_own_exit_code(tmp_path, capsys):
    code, err = run(supervisor(tmp_path, {"scheduler": {"now": 3, "after_s": 0.3}}), capsys)
    assert code == 3


def test_ctrl_c_ends_a_command_of_several_stages_as_a_whole(tmp_path):
    """`hasten demo --with-policy` is a chain of rigs (record, refine, rollouts) and in-process stages
    (train, evaluate): SIGINT in the first rig stops its actors and ends the command (exit 130), and
    no later stage starts; the recording made so far is kept."""
    import json
    import os
    import signal
    import time
    from pathlib import Path

    out = tmp_path / "demo"
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "demo", "--task", "peg-in-hole", "--with-policy", "--out", str(out)],
        cwd=Path(__file__).resolve().parents[1],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )
    log = out / "logs" / "peg-in-hole-sim-teleop.jsonl"
    deadline = time.monotonic() + 120
    while not (log.exists() and '"event": "started"' in log.read_text()):  # an actor of the first rig is up
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()[-2000:] if proc.poll() else "timeout"
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-2000:]
    assert "hasten: interrupted" in err
    assert sorted(p.name for p in (out / "logs").iterdir()) == ["peg-in-hole-sim-teleop.jsonl"]  # nothing after it
    events = [json.loads(line) for line in log.read_text().splitlines() if line.startswith("{")]
    assert any(e.get("actor") == "supervisor" and e.get("event") == "stopping" and e.get("signal") == "SIGINT" for e in events)
