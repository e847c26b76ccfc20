"""`hasten study methods` (also `hasten bench methods`): the refinement methods on demonstrations 0..N-1
of a task, in-process on the simulator (the rig profile), in arms side by side (ARMS: the task-shaped
bound, the 30 mm sphere, the paper's own protocol unbounded, LIRLC's adaptive schedule).

Each (task, arm, demonstration d) is one `hasten refine` run (core.refine.compare_methods) on operator
and plant seed d (the sittings' sensor bias and drift differ from run to run, not only the operator's
demonstration). Per method at the top speed (or `--at`), over the demonstrations: the held-out DTW in
the refinement's sitting and in new sittings (adapted by a calibration hold, and as it is), the erased
fraction or insertion depth, the playbacks, the protective stops; means with bootstrap 95 % intervals
over the demonstrations, and every demonstration's own figures (the per-seed table).
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import tempfile
from pathlib import Path

import numpy as np

from core.refine import (
    LABELS,
    METHODS,
    SPEEDS,
    SPHERE_BOUND,
    Bound,
    Demonstration,
    LeadConfig,
    RefinementConfig,
    SessionClock,
    as_speed,
    compare_methods,
    task_bound,
)
from core.sim.plant import arm_for
from core.sim.playback import SimFollower
from core.sim.profile import get_profile
from core.sim.teleop import demonstrate
from tools.studies.engine import Point, failed, mixed_code, run_study
from tools.studies.method_arms import ARMS, DEFAULT_ARMS, PEG_ARMS

BOUNDS = {
    "sphere": lambda task: SPHERE_BOUND,
    "task": task_bound,
    # the task bound without its guided part (the peg's hole held within 5 mm sideways): the ablation
    "task-unguided": lambda task: task_bound(task, guided_depth_m=None),
    "none": lambda task: None,
}


# Each part of lirlc switched off alone (LeadConfig's fields), for `--ablations`.
ABLATIONS = {
    "lirlc": {},
    "no lead (same-sample update)": {"lead": False},
    "no extrapolation (last stage's correction)": {"extrapolate": False},
    "no carried update (the reference played last)": {"carry_update": False},
    f"the paper's gain {RefinementConfig.gain}": {"gain": RefinementConfig.gain},
    f"I2RLC's schedule ({SPEEDS[0]}..{SPEEDS[-1]}x, {len(SPEEDS) * RefinementConfig.iterations} playbacks)": {"speeds": SPEEDS},
    "no force back-off": {"force_backoff": None},
    "no learning filter (every frequency)": {"learn_below_hz": None},
}


def demonstration_on_plant(task: str, demo_index: int, profile_name: str = "rig") -> tuple:
    """(follower, Demonstration, its execution, profile) of demonstration d on plant seed d: each run's
    sittings draw their own sensor bias and drift, so that a method is not judged on one lucky or
    unlucky sitting."""
    profile = get_profile(profile_name).with_overrides({"seed": demo_index})
    follower = SimFollower(arm_for(task, (0.0, 0.0), profile))
    ref, ex = demonstrate(follower, profile, demo_index=demo_index)
    return follower, Demonstration(reference=ref, measured=ex.measured, forces=ex.forces), ex, profile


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
    bound_shape: Bound = None,
) -> dict:
    follower, demo, ex, profile = demonstration_on_plant(task, demo_index, profile_name)
    config = RefinementConfig(
        speeds=list(speeds or SPEEDS),
        bound=bound_shape
        if bound_shape is not None
        else task_bound(task, **bound_limits)
        if bound_limits
        else BOUNDS[bound](task),
        methods=methods,
        heldout=heldout,
        lead=lead or LeadConfig(),
    )
    results = compare_methods(follower, demo, config, task, clock=SessionClock(profile.ft.reset_duration_s)).results
    # the demonstration's own outcome, in its sitting: what a reference that tracks it should reach
    results["demonstration"] = {k: float(v) for k, v in (getattr(ex, "outcome", None) or {}).items()}
    return results


def bench_ablations(
    tasks: tuple[str, ...] = ("flat-erase", "curved-erase"),
    demos: int = 3,
    heldout: int = RefinementConfig.heldout,
    out: Path | None = None,
    ray: str | None = None,
    parallel: int = 1,
) -> dict:
    """lirlc with each part switched off alone, task bound, held-out DTW at 10x. Each (task, variant,
    demonstration) is a study point, as the bench's are: kept in `out` (resumable), `parallel` at once
    here or as Ray tasks at `ray`."""
    points = []
    for task in tasks:
        for v, (name, change) in enumerate(ABLATIONS.items()):
            for d in range(demos):
                args = {"task": task, "bound": "task", "demo": d, "heldout": heldout, "methods": ["lirlc"], "speeds": None}
                args["lead"] = dict(change)
                points.append(((task, name), Point(f"{task}-ablation{v}-demo{d}", "tools.studies.methods:method_point", args)))
    with tempfile.TemporaryDirectory(prefix="hasten-ablations-") as scratch:
        folder = Path(out) if out else Path(scratch)
        outcomes = run_study([p for _, p in points], folder, ray=ray, parallel=parallel, label="ablations")
    rows = []
    for task in tasks:
        for name, change in ABLATIONS.items():
            lead = dataclasses.replace(LeadConfig(), **change)
            held, final, erased = [], [], []
            for which, p in points:
                result = outcomes[p.key].result
                if which != (task, name) or result is None:
                    continue
                m = result["methods"]["lirlc"]
                top = max(m["heldout_dtw_mm"], key=float)
                held.append(m["heldout_dtw_mm"][top]["mean"])
                final.append(m["dtw_mm"][top])
                erased.append(m.get("heldout_erased_fraction", {}).get(top, {}).get("mean"))
            if not held:
                continue  # every demonstration failed: `failed` below names them
            rows.append(
                {
                    "task": task,
                    "variant": name,
                    "demos": len(held),
                    "playbacks_to_top_speed": lead.playbacks,
                    "heldout_dtw_mm": statistics.fmean(held),
                    "heldout_dtw_mm_range": [min(held), max(held)],
                    "dtw_mm": statistics.fmean(final),
                    "heldout_erased_fraction": statistics.fmean([e for e in erased if e is not None] or [float("nan")]),
                }
            )
    return {"ablations": rows, "failed": failed(outcomes), "mixed_code": mixed_code(outcomes)}


def ablations_table(result: dict) -> str:
    lines = ["| task | variant | playbacks | held-out DTW at 10x, mm (min–max) | erased, held out |", "|---|---|---|---|---|"]
    for r in result["ablations"]:
        lo, hi = r["heldout_dtw_mm_range"]
        lines.append(
            f"| {r['task']} | {r['variant']} | {r['playbacks_to_top_speed']} | {r['heldout_dtw_mm']:.3f} ({lo:.2f}–{hi:.2f}) "
            f"| {r['heldout_erased_fraction']:.3f} |"
        )
    return "\n".join(lines)


def ablations_results_file(result: dict, command: str) -> dict:
    """The docs results file (docs/results/ablations.json): a variant per row, a task per column."""
    from tools.bench.provenance import provenance

    tasks = list(dict.fromkeys(r["task"] for r in result["ablations"]))
    rows = []
    for variant in dict.fromkeys(r["variant"] for r in result["ablations"]):
        cells = {r["task"]: r for r in result["ablations"] if r["variant"] == variant}
        first = next(iter(cells.values()))
        label = f"LIRLC ({first['playbacks_to_top_speed']} playbacks)" if variant == "lirlc" else variant
        rows.append(
            [
                label,
                *(
                    "{:.3f} ({:.2f}–{:.2f})".format(cells[t]["heldout_dtw_mm"], *cells[t]["heldout_dtw_mm_range"])
                    if t in cells
                    else "–"
                    for t in tasks
                ),
            ]
        )
    table = {"columns": ["variant", *tasks], "rows": rows}
    return {**provenance(command), "tables": {"ablations": table}, "rows": result["ablations"]}


def method_point(args: dict, workdir: Path) -> dict:
    """One (task, arm, demonstration) of the bench as a study point (tools/studies/engine.py)."""
    # (a point's args went through JSON: a schedule's speeds come back as a list)
    change = {k: tuple(v) if isinstance(v, list) else v for k, v in dict(args.get("lead", {})).items()}
    lead = dataclasses.replace(LeadConfig(), **change)
    return run_one(
        args["task"],
        args["demo"],
        args["bound"],
        heldout=args["heldout"],
        methods=tuple(args["methods"]),
        speeds=args["speeds"],
        lead=lead,
    )


def bench_methods(
    tasks: tuple[str, ...] = ("flat-erase", "curved-erase", "peg-in-hole"),
    demos: int = 10,
    heldout: int = RefinementConfig.heldout,
    speeds: list[float] | None = None,
    arms: tuple[str, ...] | None = None,
    methods: tuple[str, ...] | None = None,
    at: float | None = None,
    out: Path | None = None,
    ray: str | None = None,
    parallel: int = 1,
    resamples: int = 10_000,
    first_demo: int = 0,
) -> dict:
    """Every (task, arm, demonstration first_demo..first_demo+demos-1) refined over `speeds` (default 2..10); the summary
    at speed `at` (default: each method's top). `arms`: names in ARMS (default DEFAULT_ARMS, the peg's
    PEG_ARMS); `methods` keeps only those methods of each arm. Each is a study point: in `out`
    (resumable; None: a scratch folder), `parallel` at once here or as Ray tasks on the cluster at `ray`."""
    unknown = [a for a in arms or () if a not in ARMS]
    if unknown:
        raise ValueError(f"unknown arms {unknown}: choose from {', '.join(ARMS)}")
    points = []
    for task in tasks:
        for name in arms or (PEG_ARMS if task == "peg-in-hole" else DEFAULT_ARMS):
            arm = ARMS[name]
            ms = [m for m in arm.methods if methods is None or m in methods]
            if not ms:
                continue
            for d in range(first_demo, first_demo + demos):
                args = {"task": task, "bound": arm.bound, "demo": d, "heldout": heldout, "methods": ms, "speeds": speeds}
                if arm.lead:
                    args["lead"] = dict(arm.lead)
                points.append((name, Point(f"{task}-{name}-demo{d}", "tools.studies.methods:method_point", args)))
    with tempfile.TemporaryDirectory(prefix="hasten-methods-") as scratch:
        folder = Path(out) if out else Path(scratch)
        outcomes = run_study([p for _, p in points], folder, ray=ray, parallel=parallel, label="methods")
        runs = []
        for name, p in points:
            o = outcomes[p.key]
            if o.result is None:
                continue
            wall_s = o.wall_s if o.wall_s is not None else json.loads((folder / p.key / "run.json").read_text())["wall_s"]
            runs.append({"task": p.args["task"], "arm": name, "demo": p.args["demo"], "wall_s": wall_s, "results": o.result})
    return {
        "runs": runs,
        "demonstrations": demonstration_outcomes(runs),
        "summary": summarise(runs, at, resamples),
        "per_seed": per_seed(runs, at),
        "at": at,
        "demos": demos,
        "heldout": heldout,
        "failed": failed(outcomes),
        "mixed_code": mixed_code(outcomes),  # resumed points made by other code: a table of mixed commits
    }


def demonstration_outcomes(runs: list[dict]) -> dict[str, dict[str, dict]]:
    """{task: {demo: the demonstration's own outcome}} from the runs that recorded it (every arm of a
    task and demonstration refines the same demonstration)."""
    out: dict[str, dict[str, dict]] = {}
    for r in runs:
        if r["results"].get("demonstration"):
            out.setdefault(r["task"], {})[str(r["demo"])] = r["results"]["demonstration"]
    return out


def _top(values: dict, at: float | None = None) -> tuple[str, object] | None:
    """The entry at speed `at` (None: the highest speed), or None where there is none."""
    if not values:
        return None
    if at is not None:
        n = next((k for k in values if float(k) == float(at)), None)
        return None if n is None else (n, values[n])
    n = max(values, key=float)
    return n, values[n]


def _mean_of(values: dict, at: float | None) -> float | None:
    top = _top(values, at)
    return None if top is None else top[1]["mean"] if isinstance(top[1], dict) else top[1]


OUTCOMES = ("erased_fraction", "insertion_depth_mm")


def seed_figures(m: dict, at: float | None) -> dict:
    """One demonstration's figures of one method at speed `at` (None: its top)."""
    outcome = next((k for k in OUTCOMES if f"heldout_{k}" in m), None)
    top = _top(m.get("heldout_dtw_mm", {}), at) or _top(m.get("dtw_mm", {}), at)
    speed = None if top is None else top[0] if at is None else str(as_speed(at))
    first = first_within(m, speed, 1.5) if speed else None
    return {
        "speed": speed,
        "heldout_dtw_mm": _mean_of(m.get("heldout_dtw_mm", {}), at),
        "new_sitting_dtw_mm": _mean_of(m.get("heldout_new_sitting_dtw_mm", {}), at),
        "new_sitting_unadapted_dtw_mm": _mean_of(m.get("heldout_new_sitting_unadapted_dtw_mm", {}), at),
        "outcome": None if outcome is None else _mean_of(m.get(f"heldout_{outcome}", {}), at),
        "new_sitting_outcome": None if outcome is None else _mean_of(m.get(f"heldout_new_sitting_{outcome}", {}), at),
        "rms_force_n": _mean_of(m.get("rms_force_n", {}), at),
        "playbacks_to_top_speed": playbacks_to(m, speed),
        "playbacks_to_1_5_mm": first,
        "stops": len(m.get("protective_stops", [])),
        "heldout_stops": sum(m.get("heldout_protective_stops", {}).values())
        + sum(m.get("heldout_new_sitting_protective_stops", {}).values())
        + sum(m.get("heldout_new_sitting_unadapted_protective_stops", {}).values()),
        # of those, the new sittings' (adapted; as they are), which the sitting goal is about
        "new_sitting_stops": sum(m.get("heldout_new_sitting_protective_stops", {}).values()),
        "new_sitting_unadapted_stops": sum(m.get("heldout_new_sitting_unadapted_protective_stops", {}).values()),
        "max_peak_force_n": m.get("max_peak_force_n"),
    }


def playbacks_to(m: dict, speed: str | None) -> int | None:
    """The method's playbacks up to its final at `speed` (None: at its top): an incremental method's up
    to its last at that speed (`curve_speeds`), IRLC's run there from scratch, the playback's one."""
    if speed is None:
        return m.get("playbacks_to_top_speed")
    at = m.get("curve_speeds")
    if at is not None:
        last = [k for k, s in enumerate(at) if float(s) == float(speed)]
        return last[-1] + 1 if last else None
    curve = m.get("curve_dtw_mm", {}).get(speed)
    if curve is not None:
        return len(curve)
    return m.get("playbacks_to_top_speed")


def first_within(m: dict, speed: str, mm: float) -> int | None:
    """The playbacks of the method up to its first at `speed` within `mm` DTW (its own playback, not a
    held-out replay; None: none was): an incremental method's curve runs over all its speeds
    (`curve_speeds` says which), IRLC's at a speed is its run there from scratch."""
    curve = m.get("curve_dtw_mm", {}).get(speed)
    if curve is None:  # the playback: one per speed
        v = m.get("dtw_mm", {}).get(speed)
        return 1 if v is not None and v <= mm else None
    at = m.get("curve_speeds")
    for k, v in enumerate(curve):
        if (at is None or float(at[k]) == float(speed)) and v is not None and v <= mm:
            return k + 1
    return None


def bootstrap_ci(values: list[float], resamples: int = 10_000, seed: int = 0) -> tuple[float, float]:
    """The 95 % percentile bootstrap interval of the mean of `values` (over demonstrations)."""
    a = np.asarray(values, float)
    if len(a) < 2:
        return (float(a.mean()), float(a.mean())) if len(a) else (float("nan"), float("nan"))
    rng = np.random.default_rng(seed)
    means = a[rng.integers(0, len(a), size=(resamples, len(a)))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(lo), float(hi)


def _stat(values: list, resamples: int) -> dict:
    vals = [float(v) for v in values if v is not None]
    if not vals:
        return {"mean": None, "ci95": None, "min": None, "max": None, "n": 0}
    lo, hi = bootstrap_ci(vals, resamples)
    return {"mean": statistics.fmean(vals), "ci95": [lo, hi], "min": min(vals), "max": max(vals), "n": len(vals)}


FIGURES = (
    "heldout_dtw_mm",
    "new_sitting_dtw_mm",
    "new_sitting_unadapted_dtw_mm",
    "outcome",
    "new_sitting_outcome",
    "rms_force_n",
)


def per_seed(runs: list[dict], at: float | None = None) -> dict:
    """{task/arm/method: {demo: seed_figures}}."""
    out: dict = {}
    for r in runs:
        res = r["results"]
        top = at if at is not None else max(float(n) for n in res["speeds"])  # the run's top: a stopped method has none there
        for method in res["methods_run"]:
            out.setdefault(f"{r['task']}/{r['arm']}/{method}", {})[str(r["demo"])] = seed_figures(res["methods"][method], top)
    return out


def summarise(runs: list[dict], at: float | None = None, resamples: int = 10_000) -> dict:
    """Per task/arm/method at speed `at` (None: the top): each figure's mean, bootstrap 95 % interval and
    range over demonstrations, the stops; per task, LIRLC over I2RLC per demonstration (task bound)."""
    seeds = per_seed(runs, at)
    out: dict = {}
    for key, by_demo in seeds.items():
        rows = list(by_demo.values())
        row = {f: _stat([x[f] for x in rows], resamples) for f in FIGURES}
        for f in ("playbacks_to_top_speed", "playbacks_to_1_5_mm"):
            row[f] = _stat([x[f] for x in rows], resamples)
        row["reached_1_5_mm"] = sum(x["playbacks_to_1_5_mm"] is not None for x in rows)
        row["speed"] = next((x["speed"] for x in rows if x["speed"]), None)
        row["reached_speed"] = sum(x["heldout_dtw_mm"] is not None for x in rows)
        row["stops"] = sum(x["stops"] for x in rows)
        row["heldout_stops"] = sum(x["heldout_stops"] for x in rows)
        for f in ("new_sitting_stops", "new_sitting_unadapted_stops"):
            row[f] = sum(x.get(f, 0) for x in rows)
        row["stopped_demos"] = sorted(int(d) for d, x in by_demo.items() if x["stops"])
        row["max_peak_force_n"] = max((x["max_peak_force_n"] or 0.0) for x in rows)
        row["demos"] = len(rows)
        out[key] = row
    return out


def ratios(result: dict, task: str, num: str, den: str, figure: str = "heldout_dtw_mm") -> dict | None:
    """`num` over `den` (task/arm/method keys) per demonstration both have: each ratio, the mean and its
    bootstrap interval, and on how many demonstrations it is <= 0.8."""
    a, b = result["per_seed"].get(f"{task}/{num}"), result["per_seed"].get(f"{task}/{den}")
    if not a or not b:
        return None
    both = sorted(int(d) for d in a if d in b and a[d][figure] and b[d][figure])
    r = [a[str(d)][figure] / b[str(d)][figure] for d in both]
    if not r:
        return None
    return {"per_demo": dict(zip(map(str, both), r, strict=True)), **_stat(r, 10_000), "at_most_0_8": sum(x <= 0.8 for x in r)}


def below_playback(result: dict, task: str) -> dict[str, list[int]]:
    """Per task/arm/method: the demonstrations whose held-out outcome (erased fraction) is below the naive
    playback's at the same speed (the task arm's playback), by more than a point."""
    base = result["per_seed"].get(f"{task}/task/playback", {})
    out = {}
    for key, by in result["per_seed"].items():
        if not key.startswith(f"{task}/") or key.endswith("/playback"):
            continue
        worse = [
            int(d)
            for d, x in by.items()
            if d in base
            and x["outcome"] is not None
            and base[d]["outcome"] is not None
            and base[d]["speed"] == x["speed"]
            and task != "peg-in-hole"
            and x["outcome"] < base[d]["outcome"] - 0.01
        ]
        out[key] = sorted(worse)
    return out


def _fmt(x: dict, fmt: str = "{:.2f}", of: int | None = None) -> str:
    """mean [95 % interval], and over how many demonstrations where not all of `of` reached it."""
    if x["mean"] is None:
        return "–"
    lo, hi = x["ci95"]
    fewer = f" ({x['n']} of {of})" if of is not None and x["n"] < of else ""
    return f"{fmt.format(x['mean'])} [{fmt.format(lo)}, {fmt.format(hi)}]{fewer}"


SUMMARY_COLUMNS = [
    "task",
    "arm",
    "method",
    "speed",
    "playbacks",
    "held-out DTW mm, same sitting",
    "new sitting, adapted",
    "new sitting, as it is",
    "erased / inserted mm, held out",
    "new sitting",
    "stops (refinement / replays)",
]


def summary_rows(result: dict) -> list[list[str]]:
    rows = []
    for key, row in result["summary"].items():
        task, arm, method = key.split("/")
        fmt = "{:.1f}" if task == "peg-in-hole" else "{:.3f}"
        pb = row["playbacks_to_top_speed"]
        playbacks = (
            "–"
            if pb["mean"] is None
            else f"{pb['mean']:.0f}"
            if pb["min"] == pb["max"]
            else f"{pb['mean']:.1f} ({pb['min']:.0f}–{pb['max']:.0f})"
        )
        stops = f"{row['stops']} / {row['heldout_stops']}"
        if row["stopped_demos"]:
            stops += f" (demos {', '.join(map(str, row['stopped_demos']))})"
        rows.append(
            [
                task,
                ARMS[arm].label if arm in ARMS else arm,
                LABELS.get(method, method),
                f"{row['speed']}x" if row["speed"] else "–",
                playbacks,
                _fmt(row["heldout_dtw_mm"], of=row["demos"]),
                _fmt(row["new_sitting_dtw_mm"], of=row["demos"]),
                _fmt(row["new_sitting_unadapted_dtw_mm"], of=row["demos"]),
                _fmt(row["outcome"], fmt, row["demos"]),
                _fmt(row["new_sitting_outcome"], fmt, row["demos"]),
                stops,
            ]
        )
    return rows


def per_seed_rows(result: dict) -> tuple[list[str], list[list[str]]]:
    """Held-out DTW (same sitting / new sitting adapted) per demonstration and method."""
    demos = sorted({int(d) for by in result["per_seed"].values() for d in by})
    columns = ["task / arm / method", *[f"demo {d}" for d in demos]]
    rows = []
    for key, by in result["per_seed"].items():
        task, arm, method = key.split("/")
        cells = []
        for d in demos:
            x = by.get(str(d))
            if x is None or x["heldout_dtw_mm"] is None:
                cells.append("stop" if x and x["stops"] else "–")
                continue
            new = "" if x["new_sitting_dtw_mm"] is None else f" / {x['new_sitting_dtw_mm']:.2f}"
            cells.append(f"{x['heldout_dtw_mm']:.2f}{new}" + (" (stop)" if x["stops"] else ""))
        rows.append([f"{task} / {arm} / {LABELS.get(method, method)}", *cells])
    return columns, rows


def methods_table(result: dict) -> str:
    lines = ["| " + " | ".join(SUMMARY_COLUMNS) + " |", "|---" * len(SUMMARY_COLUMNS) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in summary_rows(result)]
    columns, rows = per_seed_rows(result)
    lines += ["", "Held-out DTW per demonstration, mm (same sitting / new sitting adapted):", ""]
    lines += ["| " + " | ".join(columns) + " |", "|---" * len(columns) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    tasks = sorted({k.split("/")[0] for k in result["summary"]})
    for task in tasks:
        for num in ("task/lirlc", "adaptive/lirlc", "unfiltered/lirlc"):
            r = ratios(result, task, num, "task/i2rlc")
            if r:
                lines.append(
                    f"\n{task}: {num} over task/i2rlc, held-out DTW: mean {r['mean']:.2f}"
                    f" [{r['ci95'][0]:.2f}, {r['ci95'][1]:.2f}], <= 0.8 on {r['at_most_0_8']} of {r['n']} demonstrations"
                )
        if task != "peg-in-hole":
            worse = {k: v for k, v in below_playback(result, task).items() if v}
            shown = result.get("demonstrations", {}).get(task, {})
            lines.append(
                f"\n{task}: erased less than the naive playback (held out, > 1 point): "
                + ("; ".join(f"{k} on demos {', '.join(map(str, v))}" for k, v in worse.items()) or "none")
            )
            flagged = sorted({d for v in worse.values() for d in v})
            if flagged and shown:
                erased = {d: shown[str(d)].get("erased_fraction") for d in flagged if str(d) in shown}
                said = ", ".join(f"demo {d} {e:.3f}" for d, e in erased.items() if e is not None)
                lines.append(f"  the demonstrations themselves erased: {said}")
    return "\n".join(lines)


def results_file(result: dict, command: str) -> dict:
    """The docs results file: provenance, the summary and per-seed tables, and the figures behind them."""
    from tools.bench.provenance import provenance

    columns, rows = per_seed_rows(result)
    ratio = {
        f"{task}/{num}": ratios(result, task, num, "task/i2rlc")
        for task in sorted({k.split("/")[0] for k in result["summary"]})
        for num in ("task/lirlc", "adaptive/lirlc", "unfiltered/lirlc")
    }
    return {
        **provenance(command),
        "demos": result["demos"],
        "heldout_replays": result["heldout"],
        "tables": {
            "summary": {"columns": SUMMARY_COLUMNS, "rows": summary_rows(result)},
            "per-seed": {"columns": columns, "rows": rows},
        },
        "summary": result["summary"],
        "per_seed": result["per_seed"],
        "ratios_over_i2rlc": {k: v for k, v in ratio.items() if v},
        "demonstrations": result.get("demonstrations", {}),
        "erased_below_playback": {
            task: below_playback(result, task)
            for task in sorted({k.split("/")[0] for k in result["summary"]})
            if task != "peg-in-hole"
        },
        "wall_s": round(sum(r["wall_s"] for r in result["runs"]), 1),
        "points_by_other_code": result.get("mixed_code", []),
    }
