"""`hasten tune`: a search over LIRLC's own knobs (gain, schedule, lead, the task bound's limits) for
the settings that reach the top speed with the lowest held-out DTW for the fewest playbacks.

The objective of a trial is, averaged over the search demonstrations (operator and plant seed d, the
rig profile, in-process), its held-out DTW at the top speed (the final reference replayed under fresh
noise) plus `playback_cost` mm per playback of the refinement. A trial is infeasible, and scored
`INFEASIBLE_MM` worse, where any playback or held-out replay tripped the protective stop, where its
held-out erased fraction at the top speed falls below the naive playback's of the same demonstration
(the floor: refining must never erase less than not refining), or where a peg was not inserted. The
best trial and the defaults are then refined on held-out demonstrations, never searched on, and
the best is written as a scheduler config (`tune-best.toml`, derived from deploy/sim-refine.toml).

The search is Optuna's TPE sampler, asked and told in rounds of `batch` trials; every (trial,
demonstration) is a point of the study engine (tools/studies/engine.py), so a search runs locally or
on a Ray cluster (`--ray`) like any study, resumes where it was stopped (the rounds are kept in
`trials.json`; a trial asked before the stop is asked again with the same settings), and reports and
retries a failed point. Why not Ray Tune: its trial runner keeps its own results layout, checkpoints
and retries, which would duplicate the engine's; a trial here is one refinement (seconds to minutes,
no intermediate results to stop early on), and ask-and-tell keeps the search and the runs apart. The
first trial is the defaults, so the search starts from them.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path
from typing import Any

from core.refine.settings import LeadConfig, task_bound
from core.tasks import TASKS
from tools.studies.engine import RAY_INSTALL, Point, StudyError, add_engine_arguments, run_study

TOP_SPEED = 10
SEARCH_DEMOS = (0, 1, 2)
HELDOUT_DEMOS = (10, 11, 12, 13, 14)  # never searched on
PLAYBACK_COST_MM = 0.02  # mm of held-out DTW one playback is worth
INFEASIBLE_MM = 100.0
HELDOUT_REPLAYS = 3
SEED = 0  # the sampler's


def stage_names(top: int) -> list[str]:
    return [f"stage_{s}" for s in range(2, top)]


def default_params(task: str, top: int = TOP_SPEED) -> dict[str, Any]:
    """Today's LIRLC settings (LeadConfig, the task bound) as a trial's parameters."""
    lead, bound = LeadConfig(), task_bound(task)
    stages = {int(s) for s in lead.speeds if s < top}
    return {
        "gain": lead.gain,
        "iterations": lead.iterations,
        "lead": lead.lead,
        **{name: int(name.split("_")[1]) in stages for name in stage_names(top)},
        "normal_m": bound.normal_m,
        "tangent_m": bound.tangent_m,
    }


def space(top: int) -> dict[str, Any]:
    """The search space (Optuna distributions): the gain, playbacks per stage, the lead on or off,
    which integer speeds below the top are stages (any subset; none: straight to the top), the
    bound's normal and tangential limits."""
    from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

    return {
        "gain": FloatDistribution(0.2, 1.0),
        "iterations": IntDistribution(1, 4),
        "lead": CategoricalDistribution([True, False]),
        **{name: CategoricalDistribution([True, False]) for name in stage_names(top)},
        "normal_m": FloatDistribution(0.005, 0.03),
        "tangent_m": FloatDistribution(0.01, 0.1),
    }


def suggest(trial: Any, top: int) -> dict[str, Any]:
    """A trial's parameters, drawn from `space`."""
    from optuna.distributions import CategoricalDistribution, FloatDistribution

    params: dict[str, Any] = {}
    for name, d in space(top).items():
        if isinstance(d, FloatDistribution):
            params[name] = trial.suggest_float(name, d.low, d.high)
        elif isinstance(d, CategoricalDistribution):
            params[name] = trial.suggest_categorical(name, list(d.choices))
        else:
            params[name] = trial.suggest_int(name, d.low, d.high)
    return params


def settings(params: dict[str, Any], top: int) -> tuple[LeadConfig, dict[str, float]]:
    """A trial's parameters as LIRLC's settings and the task bound's limits."""
    stages = tuple(s for s in range(2, top) if params[f"stage_{s}"]) + (top,)
    lead = LeadConfig(speeds=stages, iterations=int(params["iterations"]), gain=float(params["gain"]), lead=bool(params["lead"]))
    return lead, {"normal_m": float(params["normal_m"]), "tangent_m": float(params["tangent_m"])}


def trial_point(args: dict, workdir: Path) -> dict:
    """One trial on one demonstration (a study point): playback and LIRLC at the top speed."""
    from tools.studies.methods import run_one

    top = args["top"]
    lead, limits = settings(args["params"], top)
    r = run_one(
        args["task"],
        args["demo"],
        "task",
        heldout=args["heldout"],
        methods=("playback", "lirlc"),
        lead=lead,
        speeds=[top],
        bound_limits=limits,
    )
    m, naive, t = r["methods"]["lirlc"], r["methods"]["playback"], str(top)
    stops = len(m.get("protective_stops", []))
    stops += sum(m.get("heldout_protective_stops", {}).values()) + sum(m.get("heldout_new_sitting_protective_stops", {}).values())
    return {
        "demo": args["demo"],
        "playbacks": lead.playbacks,
        "heldout_dtw_mm": m.get("heldout_dtw_mm", {}).get(t, {}).get("mean"),
        "new_sitting_dtw_mm": m.get("heldout_new_sitting_dtw_mm", {}).get(t, {}).get("mean"),
        "protective_stops": stops,
        "erased_fraction": m.get("heldout_erased_fraction", {}).get(t, {}).get("mean"),
        "playback_erased_fraction": naive.get("heldout_erased_fraction", {}).get(t, {}).get("mean"),
        "not_inserted": len(m.get("not_inserted", [])),
        "max_peak_force_n": m.get("max_peak_force_n"),
    }


def score(rows: list[dict], playback_cost: float) -> dict[str, Any]:
    """A trial's objective over its demonstrations, and why it is infeasible (empty: feasible)."""
    why = []
    for r in rows:
        if r["protective_stops"]:
            why.append(f"demo {r['demo']}: {r['protective_stops']} protective stop(s)")
        if r["heldout_dtw_mm"] is None:
            why.append(f"demo {r['demo']}: no final at the top speed")
        e, floor = r["erased_fraction"], r["playback_erased_fraction"]
        if e is not None and floor is not None and e < floor:
            why.append(f"demo {r['demo']}: erased {e:.3f} < the naive playback's {floor:.3f}")
        if r["not_inserted"]:
            why.append(f"demo {r['demo']}: the peg not inserted {r['not_inserted']} time(s)")
    dtws = [r["heldout_dtw_mm"] for r in rows if r["heldout_dtw_mm"] is not None]
    dtw = statistics.fmean(dtws) if dtws else INFEASIBLE_MM
    playbacks = rows[0]["playbacks"] if rows else 0
    value = dtw + playback_cost * playbacks + (INFEASIBLE_MM if why else 0.0)
    return {"value": round(value, 6), "heldout_dtw_mm": round(dtw, 4), "playbacks": playbacks, "infeasible": why}


def _points(prefix: str, params: dict, demos: list[int], a: dict) -> list[Point]:
    return [
        Point(
            f"{prefix}-demo{d}",
            "tools.studies.tune:trial_point",
            {"task": a["task"], "demo": d, "top": a["top"], "heldout": a["heldout"], "params": params},
        )
        for d in demos
    ]


def search(a: dict, out: Path, ray: str | None, parallel: int) -> dict:
    """The search itself: `budget` trials in rounds of `batch`; returns the trials and the best."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=SEED, n_startup_trials=min(8, a["budget"]))
    study = optuna.create_study(direction="minimize", sampler=sampler)
    log = out / "trials.json"
    trials: list[dict] = json.loads(log.read_text())["trials"] if log.exists() else []
    # a search that was stopped: its finished trials told again, the ones asked and not finished asked again
    for t in trials:
        if t.get("value") is None:
            study.enqueue_trial(t["params"])
        else:
            study.add_trial(optuna.trial.create_trial(params=t["params"], distributions=space(a["top"]), value=t["value"]))
    pending = [t for t in trials if t.get("value") is None]
    trials = [t for t in trials if t.get("value") is not None]
    if not trials and not pending:
        study.enqueue_trial(default_params(a["task"], a["top"]))
    while len(trials) < a["budget"]:
        asked = []
        for _ in range(min(a["batch"], a["budget"] - len(trials))):
            trial = study.ask()
            asked.append((trial, suggest(trial, a["top"])))
        number = len(trials)
        round_ = [{"number": number + i, "params": p, "value": None} for i, (_, p) in enumerate(asked)]
        log.write_text(json.dumps({"trials": trials + round_}, indent=1))  # asked: a restart asks them again
        points = [pt for t in round_ for pt in _points(f"trial-{t['number']:03d}", t["params"], a["search_demos"], a)]
        outcomes = run_study(points, out / "points", ray=ray, parallel=parallel, label=f"tune {len(trials)}/{a['budget']}")
        for (trial, params), t in zip(asked, round_, strict=True):
            rows = [outcomes[p.key].result for p in _points(f"trial-{t['number']:03d}", params, a["search_demos"], a)]
            if any(r is None for r in rows):
                study.tell(trial, state=optuna.trial.TrialState.FAIL)
                t["value"], t["failed"] = INFEASIBLE_MM * 2, True
            else:
                t.update(score(rows, a["playback_cost"]), rows=rows)
                study.tell(trial, t["value"])
            trials.append(t)
        log.write_text(json.dumps({"trials": trials}, indent=1))
    best = min(trials, key=lambda t: (t["value"], t["number"]))
    return {"trials": trials, "best": best}


def heldout(a: dict, out: Path, best: dict, ray: str | None, parallel: int) -> dict:
    """The best settings and the defaults, refined on the held-out demonstrations."""
    defaults = default_params(a["task"], a["top"])
    points = _points("heldout-best", best["params"], a["heldout_demos"], a) + _points(
        "heldout-defaults", defaults, a["heldout_demos"], a
    )
    outcomes = run_study(points, out / "points", ray=ray, parallel=parallel, label="tune held out")
    table = {}
    for name, params in (("best", best["params"]), ("defaults", defaults)):
        rows = [outcomes[p.key].result for p in _points(f"heldout-{name}", params, a["heldout_demos"], a)]
        rows = [r for r in rows if r is not None]
        s = score(rows, a["playback_cost"])
        dtws = [r["heldout_dtw_mm"] for r in rows if r["heldout_dtw_mm"] is not None]
        new = [r["new_sitting_dtw_mm"] for r in rows if r["new_sitting_dtw_mm"] is not None]
        erased = [r["erased_fraction"] for r in rows if r["erased_fraction"] is not None]
        table[name] = {
            "params": params,
            "schedule": list(settings(params, a["top"])[0].speeds),
            "demos": len(rows),
            "objective": s["value"],
            "playbacks": s["playbacks"],
            "heldout_dtw_mm": s["heldout_dtw_mm"],
            "heldout_dtw_mm_range": [min(dtws), max(dtws)] if dtws else None,
            "new_sitting_dtw_mm": round(statistics.fmean(new), 4) if new else None,
            "erased_fraction": round(statistics.fmean(erased), 4) if erased else None,
            "protective_stops": sum(r["protective_stops"] for r in rows),
            "infeasible": s["infeasible"],
            "rows": rows,
        }
    return table


def scheduler_config(task: str, params: dict, top: int, path: Path) -> Path:
    """deploy/sim-refine.toml with LIRLC's tuned settings for `task` (only LIRLC run, the task bound)."""
    from tools.cli.rig_configs import derive_config

    lead, limits = settings(params, top)
    changes = {
        "rig.task": task,
        "actors.scheduler.methods": ["lirlc"],
        "actors.scheduler.bound_shape": "task",
        "actors.scheduler.speeds": [top],
        "actors.scheduler.lirlc_speeds": list(lead.speeds),
        "actors.scheduler.lirlc_iterations": lead.iterations,
        "actors.scheduler.lirlc_gain": round(lead.gain, 4),
        "actors.scheduler.lirlc_lead": lead.lead,
        "actors.scheduler.max_normal_deviation_m": round(limits["normal_m"], 5),
        "actors.scheduler.max_tangent_deviation_m": round(limits["tangent_m"], 5),
    }
    return derive_config("sim-refine", path, changes=changes)


def table_text(result: dict) -> str:
    a = result["settings"]
    lines = [
        f"{a['task']}, {a['top']}x: held out on demonstrations {a['heldout_demos']} (searched on {a['search_demos']}), "
        f"{result['trials']} trials",
        "",
        "| settings | schedule | iterations | gain | lead | normal mm | tangent mm | playbacks | held-out DTW mm (min–max) "
        "| new sitting mm | erased | stops | objective |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, row in result["heldout"].items():
        p = row["params"]
        lo, hi = row["heldout_dtw_mm_range"] or (float("nan"), float("nan"))
        ns = "-" if row["new_sitting_dtw_mm"] is None else f"{row['new_sitting_dtw_mm']:.3f}"
        er = "-" if row["erased_fraction"] is None else f"{row['erased_fraction']:.3f}"
        lines.append(
            f"| {name} | {', '.join(f'{s:g}' for s in row['schedule'])} | {p['iterations']} | {p['gain']:.2f} | {p['lead']} "
            f"| {1000 * p['normal_m']:.1f} | {1000 * p['tangent_m']:.1f} | {row['playbacks']} "
            f"| {row['heldout_dtw_mm']:.3f} ({lo:.2f}–{hi:.2f}) | {ns} | {er} | {row['protective_stops']} "
            f"| {row['objective']:.3f} |"
        )
    return "\n".join(lines)


def table_rows(result: dict) -> list[list]:
    rows = []
    for name, row in result["heldout"].items():
        p = row["params"]
        lo, hi = row["heldout_dtw_mm_range"] or (None, None)
        rows.append(
            [
                "best found" if name == "best" else "the defaults (LeadConfig, task bound)",
                ", ".join(f"{s:g}" for s in row["schedule"]),
                p["iterations"],
                round(p["gain"], 2),
                "on" if p["lead"] else "off",
                round(1000 * p["normal_m"], 1),
                round(1000 * p["tangent_m"], 1),
                row["playbacks"],
                f"{row['heldout_dtw_mm']:.3f} ({lo:.2f}–{hi:.2f})",
                None if row["new_sitting_dtw_mm"] is None else round(row["new_sitting_dtw_mm"], 3),
                None if row["erased_fraction"] is None else round(row["erased_fraction"], 3),
                row["protective_stops"],
                round(row["objective"], 3),
            ]
        )
    return rows


def results_file(result: dict, argv: list[str]) -> dict:
    """The docs results file of a search: the best settings beside the defaults on the held-out seeds."""
    from tools.bench.provenance import provenance

    a = result["settings"]
    args = [x for x in argv[1:] if x != "--json"]
    drop = {"--results", "--out"}
    command = ["hasten"]
    skip = False
    for x in args:
        if skip:
            skip = False
            command.append("runs/<name>" if command[-1] == "--out" else "FILE")
            continue
        command.append(x)
        skip = x in drop
    return {
        **provenance(" ".join(command)),
        "tables": {
            "heldout": {
                "columns": [
                    f"{a['task']}, {a['top']}x, held out on seeds {', '.join(map(str, a['heldout_demos']))} "
                    f"({result['trials']} trials on seeds {', '.join(map(str, a['search_demos']))})",
                    "stages",
                    "playbacks per stage",
                    "gain",
                    "lead",
                    "normal limit mm",
                    "tangent limit mm",
                    "playbacks",
                    "held-out DTW at the top, mm (min–max over seeds)",
                    "new sitting DTW mm",
                    "erased, held out",
                    "protective stops",
                    f"objective (DTW + {a['playback_cost']} mm per playback)",
                ],
                "rows": table_rows(result),
            }
        },
        "best_trial": result["best_trial"],
        "settings": a,
    }


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", choices=TASKS, default="flat-erase")
    p.add_argument("--budget", type=int, required=True, help="trials (each a refinement on every search demonstration)")
    p.add_argument("--batch", type=int, default=4, help="trials asked at once, run side by side (default %(default)s)")
    p.add_argument("--top", type=int, default=TOP_SPEED, help="the speed refined to (default %(default)s)")
    p.add_argument("--search-demos", default=",".join(map(str, SEARCH_DEMOS)), help="seeds searched on (default %(default)s)")
    p.add_argument("--heldout-demos", default=",".join(map(str, HELDOUT_DEMOS)), help="seeds the result is judged on")
    p.add_argument("--heldout", type=int, default=HELDOUT_REPLAYS, help="fresh-noise replays of each final (default %(default)s)")
    p.add_argument(
        "--playback-cost", type=float, default=PLAYBACK_COST_MM, help="mm of DTW a playback costs (default %(default)s)"
    )
    p.add_argument("--out", required=True, help="the search's folder (resumable): trials.json, tune.json, tune-best.toml")
    add_engine_arguments(p, parallel_default=2)
    p.add_argument("--json", action="store_true", help="print tune.json's object on stdout at the end")
    p.add_argument("--results", type=Path, help="also write the docs results file (best beside the defaults, held out)")


def _seeds(text: str, flag: str) -> list[int]:
    try:
        seeds = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{flag} {text!r}: expected seeds such as 0,1,2") from None
    if not seeds or min(seeds) < 0:
        raise ValueError(f"{flag} {text!r}: give one or more seeds >= 0")
    return seeds


def run(a: argparse.Namespace) -> int:
    try:
        search_demos, heldout_demos = _seeds(a.search_demos, "--search-demos"), _seeds(a.heldout_demos, "--heldout-demos")
        if set(search_demos) & set(heldout_demos):
            raise ValueError(f"--heldout-demos {heldout_demos} must not be searched on ({search_demos})")
        if a.budget < 1 or a.batch < 1 or a.parallel < 1 or a.top < 3 or a.heldout < 1:
            raise ValueError("--budget, --batch, --parallel, --heldout >= 1 and --top >= 3")
        import optuna  # noqa: F401
    except ImportError:
        print(f"hasten tune: needs Optuna: {RAY_INSTALL}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"hasten tune: {exc}", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    settings_ = {
        "task": a.task,
        "top": a.top,
        "budget": a.budget,
        "batch": a.batch,
        "search_demos": search_demos,
        "heldout_demos": heldout_demos,
        "heldout": a.heldout,
        "playback_cost": a.playback_cost,
    }
    saved = out / "settings.json"
    if saved.exists():
        before = json.loads(saved.read_text())
        changed = [k for k in settings_ if k != "budget" and before.get(k) != settings_[k]]
        if changed:
            print(f"hasten tune: {out} is a search with other {', '.join(changed)} ({saved}); use another --out", file=sys.stderr)
            return 2
    saved.write_text(json.dumps(settings_, indent=1))
    try:
        found = search(settings_, out, a.ray, a.parallel)
        table = heldout(settings_, out, found["best"], a.ray, a.parallel)
    except StudyError as exc:
        print(f"hasten tune: {exc}", file=sys.stderr)
        return 2
    config = scheduler_config(a.task, found["best"]["params"], a.top, out / "tune-best.toml")
    result = {
        "settings": settings_,
        "trials": len(found["trials"]),
        "best_trial": found["best"]["number"],
        "best": found["best"],
        "heldout": table,
        "config": str(config),
        "all_trials": found["trials"],
    }
    (out / "tune.json").write_text(json.dumps(result, indent=1))
    if a.results:
        a.results.write_text(json.dumps(results_file(result, sys.argv), indent=1) + "\n")
    if a.json:
        print(json.dumps(result))
    else:
        print(table_text(result))
        print(f"\nbest: trial {found['best']['number']}; a scheduler config with it: {config}; all trials: {out}/tune.json")
    return 0
