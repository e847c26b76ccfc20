"""`hasten study methods`: the four refinement methods on several demonstrations of each task, in-process
on the simulator (the rig profile), with the 30 mm sphere and with the task-shaped bound, side by side.

Each (task, demonstration d, bound) is one `hasten refine` run (core.refine.compare_methods) on plant seed d
(the sittings' sensor bias and drift differ from run to run, not only the operator's demonstration); the table
shows, per method at the top speed, the held-out DTW (mean over the demonstrations of each one's mean
over K fresh noise realisations, and the spread over demonstrations), the erased fraction or insertion
depth the same way, the RMS force, the playbacks to the top speed and the protective stops.
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import tempfile
from pathlib import Path

from core.refine import (
    METHODS,
    SPEEDS,
    SPHERE_BOUND,
    Demonstration,
    LeadConfig,
    RefinementConfig,
    SessionClock,
    compare_methods,
    task_bound,
)
from core.sim.plant import arm_for
from core.sim.playback import SimFollower
from core.sim.profile import get_profile
from core.sim.teleop import demonstrate
from tools.studies.engine import Point, failed, run_study

BOUNDS = {"sphere": lambda task: SPHERE_BOUND, "task": task_bound}


# Each part of lirlc switched off alone (LeadConfig's fields), for `--ablations`.
ABLATIONS = {
    "lirlc": {},
    "no lead (same-sample update)": {"lead": False},
    "no extrapolation (last stage's correction)": {"extrapolate": False},
    "no carried update (the reference played last)": {"carry_update": False},
    f"the paper's gain {RefinementConfig.gain}": {"gain": RefinementConfig.gain},
    f"I2RLC's schedule ({SPEEDS[0]}..{SPEEDS[-1]}x, {len(SPEEDS) * RefinementConfig.iterations} playbacks)": {"speeds": SPEEDS},
    "no force back-off": {"force_backoff": None},
}


def run_one(
    task: str,
    demo_index: int,
    bound: str,
    profile_name: str = "rig",
    heldout: int = RefinementConfig.heldout,
    methods: tuple[str, ...] = METHODS,
    lead: LeadConfig | None = None,
    speeds: list[float] | None = None,
    bound_limits: dict[str, float] | None = None,
) -> dict:
    # demonstration d on plant seed d: each run's sittings draw their own sensor bias and drift, so that a
    # method is not judged on one lucky or unlucky sitting (each method has a sitting of its own)
    profile = get_profile(profile_name).with_overrides({"seed": demo_index})
    follower = SimFollower(arm_for(task, (0.0, 0.0), profile))
    ref, ex = demonstrate(follower, profile, demo_index=demo_index)
    demo = Demonstration(reference=ref, measured=ex.measured, forces=ex.forces)
    config = RefinementConfig(
        speeds=list(speeds or SPEEDS),
        bound=task_bound(task, **bound_limits) if bound_limits else BOUNDS[bound](task),
        methods=methods,
        heldout=heldout,
        lead=lead or LeadConfig(),
    )
    return compare_methods(follower, demo, config, task, clock=SessionClock(profile.ft.reset_duration_s)).results


def bench_ablations(
    tasks: tuple[str, ...] = ("flat-erase", "curved-erase"), demos: int = 3, heldout: int = RefinementConfig.heldout
) -> dict:
    """lirlc with each part switched off alone, task bound, held-out DTW at 10x."""
    rows = []
    for task in tasks:
        for name, change in ABLATIONS.items():
            lead = dataclasses.replace(LeadConfig(), **change)
            held, final, erased = [], [], []
            for d in range(demos):
                m = run_one(task, d, "task", heldout=heldout, methods=("lirlc",), lead=lead)["methods"]["lirlc"]
                top = max(m["heldout_dtw_mm"], key=float)
                held.append(m["heldout_dtw_mm"][top]["mean"])
                final.append(m["dtw_mm"][top])
                erased.append(m.get("heldout_erased_fraction", {}).get(top, {}).get("mean"))
            rows.append(
                {
                    "task": task,
                    "variant": name,
                    "playbacks_to_top_speed": lead.playbacks,
                    "heldout_dtw_mm": statistics.fmean(held),
                    "heldout_dtw_mm_range": [min(held), max(held)],
                    "dtw_mm": statistics.fmean(final),
                    "heldout_erased_fraction": statistics.fmean([e for e in erased if e is not None] or [float("nan")]),
                }
            )
    return {"ablations": rows}


def ablations_table(result: dict) -> str:
    lines = ["| task | variant | playbacks | held-out DTW at 10x, mm (min–max) | erased, held out |", "|---|---|---|---|---|"]
    for r in result["ablations"]:
        lo, hi = r["heldout_dtw_mm_range"]
        lines.append(
            f"| {r['task']} | {r['variant']} | {r['playbacks_to_top_speed']} | {r['heldout_dtw_mm']:.3f} ({lo:.2f}–{hi:.2f}) "
            f"| {r['heldout_erased_fraction']:.3f} |"
        )
    return "\n".join(lines)


def method_point(args: dict, workdir: Path) -> dict:
    """One (task, bound, demonstration) of the bench as a study point (tools/studies/engine.py)."""
    return run_one(
        args["task"], args["demo"], args["bound"], heldout=args["heldout"], methods=tuple(args["methods"]), speeds=args["speeds"]
    )


def bench_methods(
    tasks: tuple[str, ...] = ("flat-erase", "curved-erase", "peg-in-hole"),
    demos: int = 3,
    heldout: int = RefinementConfig.heldout,
    speeds: list[float] | None = None,
    methods: tuple[str, ...] = METHODS,
    bounds: tuple[str, ...] = tuple(BOUNDS),
    at: float | None = None,
    out: Path | None = None,
    ray: str | None = None,
    parallel: int = 1,
) -> dict:
    """Every (task, bound, demonstration) refined with `methods` over `speeds` (default 2..10); the
    summary at speed `at` (default: each method's top speed). Each is a study point: in `out` (resumable;
    None: a scratch folder), `parallel` at once here or as Ray tasks on the cluster at `ray`."""
    points = [
        Point(
            f"{task}-{bound}-demo{d}",
            "tools.studies.methods:method_point",
            {"task": task, "bound": bound, "demo": d, "heldout": heldout, "methods": list(methods), "speeds": speeds},
        )
        for task in tasks
        for bound in bounds
        for d in range(demos)
    ]
    with tempfile.TemporaryDirectory(prefix="hasten-methods-") as scratch:
        folder = Path(out) if out else Path(scratch)
        outcomes = run_study(points, folder, ray=ray, parallel=parallel, label="methods")
        runs = []
        for p in points:
            o = outcomes[p.key]
            if o.result is None:
                continue
            wall_s = o.wall_s if o.wall_s is not None else json.loads((folder / p.key / "run.json").read_text())["wall_s"]
            runs.append(
                {"task": p.args["task"], "bound": p.args["bound"], "demo": p.args["demo"], "wall_s": wall_s, "results": o.result}
            )
    return {"runs": runs, "summary": summarise(runs, at), "failed": failed(outcomes)}


def _top(values: dict, at: float | None = None) -> tuple[str, object] | None:
    """The entry at speed `at` (None: the highest speed), or None where there is none."""
    if not values:
        return None
    if at is not None:
        n = next((k for k in values if float(k) == float(at)), None)
        return None if n is None else (n, values[n])
    n = max(values, key=float)
    return n, values[n]


def summarise(runs: list[dict], at: float | None = None) -> dict:
    """Per task/bound/method at speed `at` (None: the top), and the speeds any playback stopped at."""
    out: dict = {}
    for r in runs:
        for method, m in r["results"]["methods"].items():
            if method not in r["results"]["methods_run"]:
                continue
            key = f"{r['task']}/{r['bound']}/{method}"
            row = out.setdefault(
                key, {"heldout_dtw_mm": [], "dtw_mm": [], "rms_force_n": [], "outcome": [], "stops": 0, "stop_speeds": []}
            )
            top = _top(m.get("heldout_dtw_mm", {}), at)
            row["heldout_dtw_mm"].append(top[1]["mean"] if top else None)
            final = _top(m.get("dtw_mm", {}), at)
            row["dtw_mm"].append(final[1] if final else None)
            force = _top(m.get("rms_force_n", {}), at)
            row["rms_force_n"].append(force[1] if force else None)
            for okey in ("heldout_erased_fraction", "heldout_insertion_depth_mm"):
                o = _top(m.get(okey, {}), at)
                if o:
                    row["outcome"].append(o[1]["mean"])
            row["stops"] += len(m.get("protective_stops", []))
            row["stop_speeds"] += [s["speed"] for s in m.get("protective_stops", [])]
            row["not_inserted"] = row.get("not_inserted", 0) + len(m.get("not_inserted", []))
            row["max_peak_force_n"] = max(row.get("max_peak_force_n", 0.0), m.get("max_peak_force_n", 0.0))
            row["top_speed"] = top[0] if top else None
            row["playbacks_to_top_speed"] = m.get("playbacks_to_top_speed")
    for row in out.values():
        for k in ("heldout_dtw_mm", "dtw_mm", "rms_force_n", "outcome"):
            vals = [v for v in row[k] if v is not None]
            row[k] = {
                "mean": statistics.fmean(vals) if vals else None,
                "min": min(vals) if vals else None,
                "max": max(vals) if vals else None,
                "n": len(vals),
            }
    return out


def methods_table(result: dict) -> str:
    lines = [
        "| task | bound | method | playbacks to top | held-out DTW at top, mm (min–max over demos) | final DTW mm "
        "| RMS force N | erased / inserted mm, held out | protective stops |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key, row in result["summary"].items():
        task, bound, method = key.split("/")

        def f(x: dict, fmt: str = "{:.3f}") -> str:
            return "stop" if x["mean"] is None else fmt.format(x["mean"])

        h = row["heldout_dtw_mm"]
        spread = "" if h["mean"] is None else f" ({h['min']:.2f}–{h['max']:.2f}, {h['n']} demos)"
        lines.append(
            f"| {task} | {bound} | {method} | {row['playbacks_to_top_speed']} | {f(h)}{spread} | {f(row['dtw_mm'])} "
            f"| {f(row['rms_force_n'], '{:.2f}')} | {f(row['outcome'])} | {row['stops']} |"
        )
    return "\n".join(lines)
