"""`hasten bench lockstep`: the same refinement in-process and through the actors, side by side.

One demonstration is recorded through the teleop rig; then, interleaved `repeats` times, the same
refinement of it (deploy/sim-refine.toml's scheduler settings, `methods` only) runs

- in-process: `compare_methods` on a `SimFollower` of the rig's plant (what `hasten refine` does);
- through the actors (`hasten launch` of sim-refine: scheduler, follower, recorder as processes over
  Zenoh, lockstep) with the follower's default credit window, with a window of 1 (tick by tick),
  and with the default window but no recorder.

Each figure is simulated seconds per wall second over the playbacks alone (in-process: the
comparison; actors: from the scheduler's `planned` to its `done`, so process start-up is not in
it); ratios are actor path over in-process, each repeat's own, then the median. The results of
every actor run are compared with the first window-1 run, byte for byte (results.json and
finals.npz), and with the in-process results. The profile says where an actor playback's wall time
goes: the follower's wait for commands, its stepping (control, physics, states) and its publishing;
the scheduler's sending and waiting for states; each process's CPU time.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from actors.runtime import free_local_port
from core.config import FollowerParams, load_config
from core.timing import ticks_to_s

ROOT = Path(__file__).resolve().parents[2]
NAMESPACE = "bench/lockstep"
NO_CAMERA = ["actors.follower.camera_rate_hz", "actors.follower.camera_width", "actors.follower.camera_height"]


def _launch(config: Path, log: Path) -> list[dict]:
    env = dict(os.environ, MUJOCO_GL="egl")
    with log.open("w") as err:
        code = subprocess.call(
            [sys.executable, "-m", "tools.cli", "launch", str(config), "--quiet"], cwd=ROOT, env=env, stderr=err
        )
    events = [json.loads(line) for line in log.read_text().splitlines() if line.startswith("{")]
    if code != 0:
        raise RuntimeError(f"{config.name}: exit {code}; log {log}:\n{log.read_text()[-3000:]}")
    return events


def _derive(base: str, path: Path, port: int, out_dir: Path, task: str, **overrides) -> Path:
    from tools.cli.rig_configs import derive_config

    changes = {"rig.task": task, **overrides.pop("changes", {})}
    return derive_config(
        base, path, namespace=NAMESPACE, port=port, clock="lockstep", out_dir=out_dir, changes=changes, **overrides
    )


def record_demo(root: Path, port: int, task: str) -> Path:
    """A teleoperated demonstration through the rig (sim-teleop without its camera)."""
    mcap = root / "demo.mcap"
    cfg = _derive(
        "sim-teleop", root / "teleop.toml", port, root / "runs", task, remove=NO_CAMERA,
        changes={"actors.recorder.path": str(mcap)},
    )  # fmt: skip
    _launch(cfg, root / "teleop.log")
    return mcap


def refine_config(
    root: Path, name: str, port: int, task: str, demo: Path, methods: list[str], window: int, recorder: bool
) -> Path:
    s = "actors.scheduler."
    changes = {
        f"{s}session": str(demo),
        f"{s}out": str(root / name),
        f"{s}methods": methods,
        "actors.follower.lockstep_window": window,
    }
    if recorder:
        changes["actors.recorder.path"] = str(root / name / "refine.mcap")
    else:
        changes[f"{s}wait_for"] = ["follower"]
    actors = ["follower", "scheduler"] + (["recorder"] if recorder else [])
    return _derive("sim-refine", root / f"{name}.toml", port, root / "runs", task, actors=actors, changes=changes)


def run_actors(config: Path, log: Path) -> dict:
    """One refinement through the actors: its playback rate and profile."""
    events = _launch(config, log)
    sched = [e for e in events if e.get("actor") == "scheduler"]
    planned = next(e["t"] for e in sched if e.get("event") == "planned")
    done = next(e for e in sched if e.get("event") == "done")
    wall = done["t"] - planned
    stream = done["stream"]
    loop = next((e for e in events if e.get("actor") == "follower" and e.get("event") == "loop_done"), {})
    cpu = {e["actor"]: e["cpu_s"] for e in events if e.get("event") == "stopped" and "cpu_s" in e}
    sim_s = ticks_to_s(stream["ticks"])
    return {
        "wall_s": wall,
        "sim_s": sim_s,
        "rate": sim_s / wall,
        "out": Path(done["out"]),
        "profile": {
            "follower_wait_s": loop.get("wait_s"),
            "follower_step_s": loop.get("step_s"),
            "follower_publish_s": loop.get("publish_s"),
            "scheduler_send_s": round(stream["send_s"], 3),
            "scheduler_state_wait_s": round(stream["state_wait_s"], 3),
            "cpu_s": cpu,
        },
    }


def run_in_process(config: Path) -> dict:
    """The same refinement in-process: the scheduler's settings and demonstration, the follower's plant."""
    from actors.runtime import follower_tcp
    from actors.scheduler import load_demonstration, refinement_config
    from core.refine import SessionClock, compare_methods
    from core.robot import Kinematics
    from core.sim.plant import arm_for
    from core.sim.playback import SimFollower

    cfg = load_config(config)
    rig, params = cfg.rig, cfg.actors["scheduler"].params
    profile = rig.rig_profile()
    demo, _ = load_demonstration(Path(params.session), params.episode, Kinematics(follower_tcp(cfg)))
    follower = SimFollower(arm_for(rig.task, rig.offset, profile))
    executed = []  # the ticks of each playback (a protective stop ends one early)
    t0 = time.perf_counter()
    result = compare_methods(
        follower,
        demo,
        refinement_config(params, rig.task),
        rig.task,
        progress=lambda it: executed.append(len(it.measured)),
        clock=SessionClock(profile.ft.reset_duration_s),
    )
    wall = time.perf_counter() - t0
    sim_s = ticks_to_s(sum(executed))
    return {"wall_s": wall, "sim_s": sim_s, "rate": sim_s / wall, "results": result.results}


def _same_files(a: Path, b: Path) -> bool:
    return all((a / f).read_bytes() == (b / f).read_bytes() for f in ("results.json", "finals.npz"))


def bench_lockstep(task: str = "flat-erase", repeats: int = 3, methods: tuple[str, ...] = ("i2rlc",)) -> dict:
    default_window = FollowerParams.lockstep_window
    variants = {
        "window_1": (1, True),
        f"window_{default_window}": (default_window, True),
        f"window_{default_window}_unrecorded": (default_window, False),
    }
    rates: dict[str, list[float]] = {"in_process": [], **{k: [] for k in variants}}
    ratios: dict[str, list[float]] = {k: [] for k in variants}
    profiles: dict[str, dict] = {}
    identical: dict[str, bool] = {}
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        port = free_local_port()
        demo = record_demo(root, port, task)
        reference_out = None
        in_process_results = None
        for r in range(repeats):
            configs = {
                k: refine_config(root, f"{k}-{r}", port, task, demo, list(methods), w, rec) for k, (w, rec) in variants.items()
            }
            ip = run_in_process(configs["window_1"])
            rates["in_process"].append(ip["rate"])
            in_process_results = ip["results"]
            for name, cfg in configs.items():
                run = run_actors(cfg, root / f"{name}-{r}.log")
                rates[name].append(run["rate"])
                ratios[name].append(run["rate"] / ip["rate"])
                profiles.setdefault(name, run["profile"] | {"wall_s": round(run["wall_s"], 2), "sim_s": run["sim_s"]})
                if reference_out is None:
                    reference_out = run["out"]
                identical[f"{name}-{r}"] = _same_files(reference_out, run["out"])
        actor_results = json.loads((reference_out / "results.json").read_text())
    med = {k: round(statistics.median(v), 2) for k, v in rates.items()}
    return {
        "task": task,
        "methods": list(methods),
        "repeats": repeats,
        "default_window": default_window,
        "realtime_factor": med,
        "realtime_factor_runs": {k: [round(x, 2) for x in v] for k, v in rates.items()},
        "ratio_to_in_process": {k: round(statistics.median(v), 3) for k, v in ratios.items()},
        "identical_to_window_1": all(identical.values()),
        "identical_runs": identical,
        "same_as_in_process": _results_equal(actor_results, in_process_results),
        "profile": profiles,
    }


def _results_equal(a: dict, b: dict) -> bool:
    """The actor path's results.json against the in-process results (as JSON would write them)."""
    return json.loads(json.dumps(b, default=_plain)) == a


def _plain(x):
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(type(x))


def lockstep_table(res: dict) -> str:
    """Markdown: each path's rate, its ratio to in-process (both medians over the repeats)."""
    rows = ["| path | simulated s per wall s | ratio to in-process |", "|---|---|---|"]
    rows.append(f"| in-process (`hasten refine`) | {res['realtime_factor']['in_process']} | 1 |")
    for k, ratio in res["ratio_to_in_process"].items():
        label = "actors, " + k.replace("_", " ").replace("unrecorded", "no recorder")
        rows.append(f"| {label} | {res['realtime_factor'][k]} | {ratio} |")
    return "\n".join(rows) + "\n"


def results_file(res: dict, command: str) -> dict:
    """The docs/results file of a run (tables `rates` and `profile`), with its provenance."""
    from tools.bench.provenance import provenance

    n = res["repeats"]
    rows = [["in-process (`hasten refine`)", res["realtime_factor"]["in_process"], 1.0]]
    for k, ratio in res["ratio_to_in_process"].items():
        rows.append(["actors, " + k.replace("_", " ").replace("unrecorded", "no recorder"), res["realtime_factor"][k], ratio])
    prof = res["profile"][f"window_{res['default_window']}"]
    cpu = prof["cpu_s"]
    profile_rows = [
        ["playbacks' wall time / simulated time", f"{prof['wall_s']} s / {prof['sim_s']:.0f} s"],
        ["follower: stepping (control, physics, the steps' states)", f"{prof['follower_step_s']} s"],
        ["follower: the tick's block (columns, encode, put)", f"{prof['follower_publish_s']} s"],
        ["follower: waiting for a command", f"{prof['follower_wait_s']} s"],
        ["scheduler: sending / waiting for states", f"{prof['scheduler_send_s']} s / {prof['scheduler_state_wait_s']} s"],
        ["CPU time: " + ", ".join(cpu), " / ".join(f"{v:.1f} s" for v in cpu.values())],
    ]
    return {
        **provenance(command),
        "tables": {
            "rates": {
                "columns": [
                    f"path ({res['task']}, {' + '.join(['playback', *res['methods']])}; median of {n})",
                    "simulated s per wall s",
                    "ratio to in-process",
                ],
                "rows": rows,
            },
            "profile": {
                "columns": [f"where a refinement's time goes (actors, window {res['default_window']}, first run)", "time"],
                "rows": profile_rows,
            },
        },
        "identical_to_window_1": res["identical_to_window_1"],
        "same_as_in_process": res["same_as_in_process"],
    }
