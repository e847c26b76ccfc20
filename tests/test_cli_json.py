"""`--json` of the commands, run as a user would: exactly one JSON object on stdout with the keys
docs/cli.md documents, progress on stderr.

One chain through the cheap commands: `hasten launch --json` records two noisy rollouts through the
actors (lockstep, 32x32 camera), `hasten dataset --json` turns them into training data, `hasten train
--json` takes two steps, `hasten eval --json` rolls the policy out once."""

import json
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from actors.runtime import free_local_port

ROOT = Path(__file__).resolve().parents[1]
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
# An actor's or the supervisor's failure, as its log line names it.
FAILURE_EVENTS = ("crashed", "close_failed", "status_failed", "rpc_failed", "write_failed", "not_recorded", "killing", "gave_up")


def error_lines(text: str) -> list[str]:
    """The lines of a run's output that say something went wrong: Zenoh's ERROR lines (coloured,
    on an actor's stdout, which --json sends to stderr), a Python traceback, an actor's failure
    event. A successful run has none."""
    out = []
    for line in text.splitlines():
        plain = _ANSI.sub("", line)
        failed = any(f'"event": "{e}"' in plain for e in FAILURE_EVENTS)
        if failed or re.search(r"\sERROR\s", plain) or plain.startswith("Traceback"):
            out.append(line)
    return out


def hasten_json(*args: str, timeout: float = 300) -> dict:
    env = dict(os.environ, MUJOCO_GL="egl")
    run = subprocess.run(
        [sys.executable, "-m", "tools.cli", *args, "--json"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert not error_lines(run.stderr), error_lines(run.stderr)[:20]  # the actors' output included
    lines = run.stdout.strip().splitlines()
    assert len(lines) == 1, run.stdout[-2000:]  # exactly one JSON object, nothing else on stdout
    return json.loads(lines[0])


@pytest.fixture(scope="module")
def rollouts(tmp_path_factory) -> tuple[Path, dict]:
    from actors.refine_files import save_references
    from core.sim.demos import demo_reference
    from core.sim.scenes import build_scene

    tmp = tmp_path_factory.mktemp("json")
    ref = demo_reference(build_scene("peg-in-hole")).downsample(10)
    references = save_references(tmp / "references.npz", {("i2rlc", 10): ref})
    mcap = tmp / "rollouts.mcap"
    sets = {
        "rig.out_dir": f'"{tmp}"',
        "rig.profile": '"ideal"',  # the commands' JSON, on rollouts that all run to the end
        "zenoh.embedded_router": f'"tcp/127.0.0.1:{free_local_port()}"',
        "actors.recorder.path": f'"{mcap}"',
        "actors.rollouts.references": f'"{references}"',
        "actors.rollouts.count": "2",
        "actors.follower.camera_rate_hz": "50.0",
        "actors.follower.camera_width": "32",
        "actors.follower.camera_height": "32",
    }
    args = [x for k, v in sets.items() for x in ("--set", f"{k}={v}")]
    summary = hasten_json("launch", str(ROOT / "deploy" / "sim-rollouts.toml"), "--session", "j1", *args)
    return mcap, summary


def test_launch_json_is_a_summary_of_the_run(rollouts):
    mcap, summary = rollouts
    assert set(summary) == {"session", "exit_code", "recording", "written", "inspect"}
    assert summary["session"] == "j1" and summary["exit_code"] == 0
    assert summary["recording"] == str(mcap) and summary["written"] is True
    assert set(summary["inspect"]) == {"channels", "episodes", "aborted", "truncated", "parts"}
    rollout_episodes = [e for e in summary["inspect"]["episodes"] if e["kind"] == "rollout"]
    assert len(rollout_episodes) == 2
    assert {"topic", "count", "rate_hz"} <= set(summary["inspect"]["channels"][0])


def test_inspect_json(rollouts):
    mcap, summary = rollouts
    report = hasten_json("inspect", str(mcap))
    assert report == summary["inspect"]


def test_dataset_train_eval_json(rollouts, tmp_path):
    mcap, _ = rollouts
    ds = hasten_json("dataset", str(mcap), "--out", str(tmp_path / "ds"))
    assert set(ds) == {
        "out",
        "episodes",
        "frames",
        "samples",
        "skipped_protective_stop",
        "image_width",
        "image_height",
        "camera",
        "tasks",
        "sources",
    }
    assert ds["episodes"] == 2 and ds["samples"] > 0 and (ds["image_width"], ds["image_height"]) == (32, 32)
    # the counts printed are the files': every frame written, a training sample each but an episode's last
    info = json.loads((Path(ds["out"]) / "info.json").read_text())
    assert ds["frames"] == info["frames"] == sum(e["ticks"] for e in info["episodes"]) == ds["samples"] + ds["episodes"]
    assert ds["tasks"] == ["peg-in-hole"] and ds["camera"] == "front" and ds["sources"] == [str(mcap)]

    tr = hasten_json("train", ds["out"], "--out", str(tmp_path / "policy"), "--recipe", "tiny", "--steps", "2")
    assert {"steps", "finished", "parameters", "device", "first_loss", "final_loss_mean_last_50", "recipe", "policy"} <= set(tr)
    assert tr["steps"] == 2 and tr["finished"] and Path(tr["policy"]).exists()

    ev = hasten_json("eval", tr["policy"], "--task", "peg-in-hole", "--rollouts", "1", "--offset", "0,0.01")
    assert {"task", "demo_duration_s", "positions", "episode_ticks", "rollout_ticks"} <= set(ev)
    assert list(ev["positions"]) == ["+0.010"] and ev["positions"]["+0.010"]["rollouts"] == 1
    assert {"success_rate", "rms_force_n", "protective_stops"} <= set(ev["positions"]["+0.010"])


def _occupy(port: int) -> socket.socket | None:
    """A listener on 127.0.0.1:`port`, as another rig of the same config would hold it (None: already taken)."""
    s = socket.socket()
    try:
        s.bind(("127.0.0.1", port))
    except OSError:
        s.close()
        return None
    s.listen()
    return s


def test_demo_json_is_a_summary_of_the_main_job(tmp_path):
    """The demo also runs beside another rig of its configs: their routers' ports are taken for the
    whole run, so each of its rigs must listen on a free port of its own (--router-port 0, the default)."""
    from core.config import load_config
    from core.network import endpoint_port

    ports = [
        endpoint_port(load_config(ROOT / "deploy" / f, paths=False).zenoh.embedded_router)
        for f in ("sim-teleop.toml", "sim-refine.toml")
    ]
    held = [_occupy(port) for port in ports]
    out = tmp_path / "demo"
    try:
        d = hasten_json("demo", "--task", "peg-in-hole", "--speeds", "2", "--iters", "1", "--out", str(out))
    finally:
        for s in held:
            if s is not None:
                s.close()
    assert set(d) == {"out", "profile", "tasks", "policy", "il_tables", "exit_code"}
    assert d["profile"] == "rig"
    assert d["out"] == str(out) and d["exit_code"] == 0 and d["policy"] is None and d["il_tables"] is None
    task = d["tasks"]["peg-in-hole"]
    assert set(task) == {"session", "refine_recording", "references", "results"}
    assert all(Path(task[k]).exists() for k in ("session", "refine_recording", "references"))
    assert task["results"]["speeds"] == [2] and set(task["results"]["methods"]) == {"playback", "irlc", "i2rlc", "lirlc"}
    assert task["results"] == json.loads((out / "peg-in-hole" / "results.json").read_text())
    logs = sorted((out / "logs").glob("*.jsonl"))
    assert logs and not [line for log in logs for line in error_lines(log.read_text())]  # its actors' logs
