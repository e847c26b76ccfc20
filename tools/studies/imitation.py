"""`hasten study imitation RUN_DIR`: the imitation-learning tables of a `hasten demo --with-policy`
run, read from what the run wrote (docs/results/il-peg.json, il-erase.json).

Two tables per task. *Refinement*: each method's 10x final in the run's own refinement (playbacks to
10x, held-out DTW over its fresh-noise replays, new sittings adapted and as they are, the outcome or the
protective stops). *Policies*: per method, the rollouts it was trained on (`rollouts.json`: how many
ended as the task wants, how many stopped) and its policy's evaluation (`eval_<method>.json`).

Reads `RUN_DIR/<task>/results.json`, `eval_<method>.json`, the rollouts' `rollouts.json` and, for
flat-erase, each seen pattern's refinement (`pattern<k>/`, LIRLC's own in `lirlc-6x/`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from core.refine.settings import LABELS

TOP = "10"  # the refinement table's speed: the refinements run to 10x
IL_TASKS = ("peg-in-hole", "flat-erase")


def _read(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: missing (hasten demo --with-policy writes it)") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None


def playbacks_to(method: dict, speed: str) -> int | None:
    """The bench's count (tools/studies/methods.py), imported here: `hasten --help` loads no simulator."""
    from tools.studies.methods import playbacks_to as count

    return count(method, speed)


def _mean_sd(figure: dict, speed: str) -> str:
    v = figure.get(speed)
    return "–" if v is None else f"{v['mean']:.3f} ± {v['sd']:.3f}"


def _mean(figure: dict, speed: str, fmt: str = "{:.2f}") -> str:
    v = figure.get(speed)
    return "–" if v is None else fmt.format(v["mean"])


def bound_label(bound: dict | list | None) -> str:
    """results.json's bound in words (a dict: the task bound; a list: the sphere's radii)."""
    if bound is None:
        return "unbounded"
    return "task bound" if isinstance(bound, dict) else "sphere bound"


def refinement_table(task: str, results: dict) -> dict:
    """Each method's final at 10x in the run's refinement."""
    m, k = results["methods"], results["heldout_replays"]
    sittings = len(next(iter(results.get("sittings", {}).get("new_sittings", {}).values()), [])) or k
    last = "held-out erased" if task == "flat-erase" else "protective stops (refinement and replays)"
    columns = [
        f"{task}, 10x, {bound_label(results['bound'])}",
        "playbacks to 10x",
        f"held-out DTW mm (mean ± sd of {k})",
        f"new sitting mm, adapted / as it is ({sittings} sittings)",
        last,
    ]
    rows = []
    for name in results["methods_run"]:
        x = m[name]
        if TOP not in x.get("dtw_mm", {}):
            rows.append([LABELS.get(name, name), "stop", "–", "–", str(len(x.get("protective_stops", [])))])
            continue
        if task == "flat-erase":
            erased = x.get("heldout_erased_fraction", {}).get(TOP)
            tail = "–" if erased is None else f"{100 * erased['mean']:.1f} %"
        else:
            stops = len(x.get("protective_stops", [])) + sum(
                sum(x.get(f"heldout{s}_protective_stops", {}).values()) for s in ("", "_new_sitting", "_new_sitting_unadapted")
            )
            tail = str(stops)
        adapted = _mean(x.get("heldout_new_sitting_dtw_mm", {}), TOP)
        new = f"{adapted} / {_mean(x.get('heldout_new_sitting_unadapted_dtw_mm', {}), TOP)}"
        rows.append([LABELS.get(name, name), str(playbacks_to(x, TOP)), _mean_sd(x.get("heldout_dtw_mm", {}), TOP), new, tail])
    return {"columns": columns, "rows": rows}


def evaluations(task_dir: Path, method: str) -> list[tuple[int, dict]]:
    """(training seed, report) of each policy trained on `method`'s dataset: `eval_<method>.json`
    (what `hasten demo --with-policy` trains, the recipe's seed 0) and `eval_<method>_seed<k>.json` (the
    same dataset trained again: `hasten train --seed k`, then `hasten eval --out`)."""
    out = []
    if (task_dir / f"eval_{method}.json").exists():
        out.append((0, _read(task_dir / f"eval_{method}.json")))
    for path in sorted(task_dir.glob(f"eval_{method}_seed*.json")):
        seed = path.stem.rsplit("_seed", 1)[1]
        if not seed.isdigit():
            raise ValueError(f"{path}: the training seed in its name is not a number")
        out.append((int(seed), _read(path)))
    return out


def _trained_on(name: str, playbacks: int, speed: float, seed: int, evals: list, each: str = "") -> str:
    label = f"{LABELS.get(name, name)}'s ({playbacks} playbacks to {speed:g}x{each})"
    return label if len(evals) == 1 else f"{label}, training seed {seed}"


def _rollouts(path: Path) -> dict:
    rows = _read(path)["rollouts"]
    return {
        "count": len(rows),
        "inserted": sum(bool(r.get("inserted")) for r in rows),
        "stopped": sum(bool(r.get("protective_stop")) for r in rows),
    }


def _range(values: list[float], fmt: str) -> str:
    lo, hi = min(values), max(values)
    return fmt.format(lo) if f"{lo:.2f}" == f"{hi:.2f}" else f"{fmt.format(lo)}–{fmt.format(hi)}"


def peg_policies(task_dir: Path, results: dict) -> tuple[dict, dict]:
    """The peg's policies table (rollouts inserted, success and RMS force per start, time to insert)."""
    rows, counts = [], {}
    for name in results["methods_run"]:
        evals = evaluations(task_dir, name) if name != "playback" else []
        if not evals:
            continue
        rolled = _rollouts(task_dir / f"rollouts_{name}" / "rollouts.json")
        inserted = f"{rolled['inserted']} of {rolled['count']}"
        if rolled["stopped"]:
            inserted += f" ({rolled['stopped']} stopped, left out)"
        for seed, report in evals:
            pos = report["positions"]
            counts = {
                "rollouts_per_method": rolled["count"],
                "evaluation_rollouts_per_position": max(p["rollouts"] for p in pos.values()),
            }
            times = [p["duration_s"] for p in pos.values() if p.get("duration_s") is not None]
            rows.append(
                [
                    _trained_on(name, playbacks_to(results["methods"][name], TOP), float(TOP), seed, evals),
                    inserted,
                    " / ".join(f"{100 * p['success_rate']:.0f}" for p in pos.values()) + " %",
                    " / ".join(f"{p['rms_force_n'][0]:.2f}" for p in pos.values()),
                    _range(times, "{:.2f}") if times else "–",
                ]
            )
    if not rows:
        raise ValueError(f"{task_dir}: no eval_<method>.json (hasten demo --with-policy writes them)")
    n, e = counts["rollouts_per_method"], counts["evaluation_rollouts_per_position"]
    columns = [
        f"trained on ({n} rollouts each, in a sitting of their own, adapted; evaluated in another)",
        "rollouts inserted",
        f"success −3 cm / 0 / +3 cm ({e} evaluation rollouts each)",
        "RMS force N, −3 cm / 0 / +3 cm",
        "time to insert s",
    ]
    return {"columns": columns, "rows": rows}, counts


def _pattern_refinement(task_dir: Path, pattern: int, method: str) -> dict:
    """The results.json of `method`'s 6x refinement of a seen pattern (pattern 4: the run's own)."""
    from core.sim.evaluate import ERASE_PATTERNS

    pdir = task_dir if ERASE_PATTERNS[pattern] == 0.0 else task_dir / f"pattern{pattern}"
    if method == "lirlc":
        pdir = pdir / "lirlc-6x"
    return _read(pdir / "results.json")


def erase_policies(task_dir: Path, results: dict) -> tuple[dict, dict]:
    """The erasing policies table: each seen pattern's 6x reference, the rollouts, erased % per pattern."""
    from core.rollouts import ERASE_ROLLOUTS
    from core.sim.evaluate import ERASE_PATTERNS, ERASE_SEEN

    speed = ERASE_ROLLOUTS.speed
    key = str(speed)
    rows, counts = [], {}
    for name in results["methods_run"]:
        evals = evaluations(task_dir, name)
        if not evals:
            continue
        refined = {p: _pattern_refinement(task_dir, p, name)["methods"][name] for p in ERASE_SEEN}
        rolled = []
        for p in ERASE_SEEN:
            pdir = task_dir if ERASE_PATTERNS[p] == 0.0 else task_dir / f"pattern{p}"
            pdir = pdir / "lirlc-6x" if name == "lirlc" else pdir
            rolled.append(_rollouts(pdir / f"rollouts_pattern{p}_{name}" / "rollouts.json"))
        held = [refined[p].get("heldout_erased_fraction", {}).get(key, {}).get("mean") for p in ERASE_SEEN]
        stops = sum(r["stopped"] for r in rolled)
        for seed, report in evals:
            pos = report["positions"]
            per_pattern = {int(k.split()[1]): v for k, v in pos.items()}
            seen = [100 * per_pattern[p]["erased_fraction"][0] for p in per_pattern if p in ERASE_SEEN]
            unseen = [100 * per_pattern[p]["erased_fraction"][0] for p in per_pattern if p not in ERASE_SEEN]
            counts = {
                "rollouts_per_pattern": rolled[0]["count"],
                "evaluation_rollouts_per_pattern": max(v["rollouts"] for v in pos.values()),
            }
            rows.append(
                [
                    _trained_on(name, playbacks_to(refined[ERASE_SEEN[0]], key), speed, seed, evals, " each"),
                    " / ".join(_mean(refined[p].get("heldout_dtw_mm", {}), key, "{:.3f}") for p in ERASE_SEEN),
                    _range([100 * h for h in held if h is not None], "{:.1f}") + " %",
                    f"{sum(r['count'] for r in rolled) - stops} of {sum(r['count'] for r in rolled)}",
                    *(f"{100 * per_pattern[p]['erased_fraction'][0]:.0f}" for p in sorted(per_pattern)),
                    f"{sum(seen) / len(seen):.0f} / {sum(unseen) / len(unseen):.0f} %",
                    _range([v["rms_force_n"][0] for v in pos.values()], "{:.2f}"),
                ]
            )
    if not rows:
        raise ValueError(f"{task_dir}: no eval_<method>.json (hasten demo --with-policy writes them)")
    n, e = counts["rollouts_per_pattern"], counts["evaluation_rollouts_per_pattern"]
    columns = [
        f"trained on ({n} rollouts per seen pattern, in a sitting of their own, adapted; evaluated in another)",
        f"{speed}x reference, held-out DTW mm (patterns {' / '.join(map(str, ERASE_SEEN))})",
        "erased, held out",
        "rollouts kept (no stop)",
        *(f"pattern {p} ({'S' if p in ERASE_SEEN else 'U'})" for p in sorted(ERASE_PATTERNS)),
        f"mean seen / unseen ({e} evaluation rollouts each)",
        "RMS force N",
    ]
    return {"columns": columns, "rows": rows}, counts


def tables(run_dir: Path, task: str) -> dict:
    """{"tables": {"refinement", "policies"}, and the counts stated beside the figures}."""
    if task not in IL_TASKS:
        raise ValueError(f"task {task!r} has no imitation-learning part (one of {', '.join(IL_TASKS)})")
    task_dir = run_dir / task
    results = _read(task_dir / "results.json")
    policies, counts = (peg_policies if task == "peg-in-hole" else erase_policies)(task_dir, results)
    from core.sim.evaluate import ERASE_SEEN

    seeds = {m: [k for k, _ in evaluations(task_dir, m)] for m in results["methods_run"] if m != "playback"}
    return {
        "demonstrations": 1 if task == "peg-in-hole" else len(ERASE_SEEN),
        "heldout_replays": results["heldout_replays"],
        **counts,
        "training_seeds": {m: k for m, k in seeds.items() if k},  # the methods with a policy
        "tables": {"refinement": refinement_table(task, results), "policies": policies},
    }


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", type=Path, help="a hasten demo --with-policy output folder (runs/<id>)")
    p.add_argument("--task", choices=IL_TASKS, required=True)
    p.add_argument("--results", type=Path, help="also write the docs results file (il-peg.json, il-erase.json)")


def run(a: argparse.Namespace) -> int:
    from tools.bench.provenance import provenance

    try:
        out = tables(a.run, a.task)
    except (ValueError, KeyError) as exc:
        print(f"hasten study imitation: {exc}", file=sys.stderr)
        return 2
    for t in out["tables"].values():
        print("| " + " | ".join(t["columns"]) + " |\n" + "|---" * len(t["columns"]) + "|")
        for row in t["rows"]:
            print("| " + " | ".join(row) + " |")
        print()
    if a.results:
        commands = [f"hasten demo --task {a.task} --with-policy --out runs/<id>"]
        rollouts = out.get("evaluation_rollouts_per_position", out.get("evaluation_rollouts_per_pattern"))
        for m, seeds in out["training_seeds"].items():
            d = f"runs/<id>/{a.task}"
            for k in seeds[1:]:  # (seed 0: what hasten demo trained)
                commands += [
                    f"hasten train {d}/dataset_{m} --out {d}/policy_{m}_seed{k} --recipe short --seed {k}",
                    f"hasten eval {d}/policy_{m}_seed{k}/policy.pt --task {a.task} --rollouts {rollouts}"
                    f" --out {d}/eval_{m}_seed{k}.json",
                ]
        commands.append(f"hasten study imitation runs/<id> --task {a.task}")
        a.results.write_text(json.dumps({**provenance(commands), **out}, indent=1, ensure_ascii=False) + "\n")
    return 0
