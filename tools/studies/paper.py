"""`hasten study paper RUN_DIR`: a refinement run's results beside the paper's, and its claims tested.

RUN_DIR may also be a method bench's folder (`hasten bench methods --out DIR`): then each claim is
tested on every demonstration of its task arm (the task bound, demonstrations 0..N-1), for I2RLC as
the paper states it and for LIRLC in I2RLC's place, and reported as held on k of N, beside the
claim on the means over demonstrations (`bench_claims`).

Reads `RUN_DIR/<task>/results.json` (what `hasten demo` writes) for each task present and prints,
per task, the DTW per method and speed with the paper's row under ours, the RMS contact force,
the erased fraction per method (the paper's snapshot claim, measured) or insertions, protective
stops, and the paper's claims with the measured verdict:

- I2RLC's final DTW below IRLC's at >= 6 of 8 speeds (3x..10x), on both erasing tasks;
- at 10x I2RLC erases >= 95 % while IRLC leaves residual segments (< 95 %);
- I2RLC's RMS force not above IRLC's (at most speeds);
- no protective stop for I2RLC.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from core.paper import PAPER_DTW_MM, PAPER_PEG_RMS_FORCE_N, PAPER_SPEEDS
from core.refine.settings import LABELS as NAMES
from core.tasks import TASKS

METHODS = ("playback", "irlc", "i2rlc")  # what the paper compares


def _cell(values: dict, speed: int, fmt: str = "{:.2f}") -> str:
    v = values.get(str(speed))
    if v is None:
        return "stop"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return fmt.format(v)


def claims(task: str, results: dict, method: str = "i2rlc") -> dict:
    """The paper's four claims on one run, for I2RLC (or `method` in its place, against IRLC): its
    final DTW below IRLC's at >= 3/4 of the speeds 3x..10x it was refined at (the paper: 6 of 8), its
    RMS force not above IRLC's at most of them, no protective stop, and at 10x >= 95 % erased where
    IRLC leaves segments (< 95 %)."""
    m = results["methods"]
    speeds = [n for n in PAPER_SPEEDS if str(n) in m["playback"]["dtw_mm"]]
    out: dict = {}
    i2, ir = m[method]["dtw_mm"], m["irlc"]["dtw_mm"]
    both = [n for n in speeds if str(n) in i2 and str(n) in ir]
    wins = sum(i2[str(n)] < ir[str(n)] for n in both)
    all_speeds = len(both) == 8 if method == "i2rlc" else bool(both)  # lirlc refines its own stages only
    out[f"{method}_dtw_below_irlc"] = {"speeds": len(both), "wins": wins, "holds": all_speeds and wins * 4 >= 3 * len(both)}
    f2, fr = m[method]["rms_force_n"], m["irlc"]["rms_force_n"]
    fb = [n for n in speeds if str(n) in f2 and str(n) in fr]
    lower = sum(f2[str(n)] <= fr[str(n)] for n in fb)
    out[f"{method}_force_not_above_irlc"] = {
        "speeds": len(fb),
        "lower_or_equal": lower,
        "holds": bool(fb) and lower * 2 > len(fb),
    }
    stops = m[method].get("protective_stops", [])
    out[f"no_protective_stop_for_{method}"] = {"stops": len(stops), "holds": not stops}
    if "erased_fraction" in m["playback"]:
        e2 = m[method].get("erased_fraction", {}).get("10")
        er = m["irlc"].get("erased_fraction", {}).get("10")
        holds = e2 is not None and er is not None and e2 >= 0.95 and er < 0.95
        out[f"at_10x_{method}_erases_95_irlc_leaves_segments"] = {method: e2, "irlc": er, "holds": bool(holds)}
    return out


def bench_claims(bench_dir: Path, arm: str = "task") -> dict:
    """The claims on every demonstration of each task's `arm` in a method bench's folder (its points'
    result.json): per claim and method, on how many it holds, and the claim on the mean results."""

    by_task: dict[str, list[dict]] = {}
    for path in sorted(bench_dir.glob(f"*-{arm}-demo*/result.json")):
        results = json.loads(path.read_text())
        if {"playback", "irlc", "i2rlc"} <= set(results.get("methods_run", [])):
            by_task.setdefault(results["task"], []).append(results)
    if not by_task:
        raise ValueError(
            f"{bench_dir}: no bench points of the {arm!r} arm with playback, IRLC and I2RLC (hasten bench methods --out)"
        )
    out: dict = {"bench": str(bench_dir), "arm": arm, "tasks": {}}
    for task, runs in by_task.items():
        rows = []
        methods = ["i2rlc"] + (["lirlc"] if all("lirlc" in r["methods_run"] for r in runs) else [])
        mean = _mean_results(runs)
        for method in methods:
            per = [claims(task, r, method) for r in runs]
            pooled = claims(task, mean, method)
            for name in per[0]:
                held = sum(c[name]["holds"] for c in per)
                rows.append({"claim": name, "method": method, "held_on": held, "demos": len(per), "on_the_means": pooled[name]})
        out["tasks"][task] = {"demos": len(runs), "claims": rows}
    return out


def _mean_results(runs: list[dict]) -> dict:
    """One results.json-shaped dict of the means over `runs` (per method, figure and speed), stops summed."""
    import statistics

    methods: dict = {}
    for name in runs[0]["methods"]:
        m: dict = {}
        for figure in ("dtw_mm", "rms_force_n", "erased_fraction"):
            speeds = {n for r in runs for n in r["methods"][name].get(figure, {})}
            values = {n: [r["methods"][name][figure][n] for r in runs if n in r["methods"][name].get(figure, {})] for n in speeds}
            if values:
                m[figure] = {n: statistics.fmean(float(v) for v in vs) for n, vs in values.items() if len(vs) == len(runs)}
        m["protective_stops"] = [s for r in runs for s in r["methods"][name].get("protective_stops", [])]
        methods[name] = m
    return {"methods": methods}


def task_md(task: str, results: dict) -> str:
    m = results["methods"]
    speeds = [n for n in PAPER_SPEEDS if str(n) in m["playback"]["dtw_mm"]]
    head = "| " + task + " | " + " | ".join(f"{n}x" for n in speeds) + " |"
    lines = [head, "|---" * (len(speeds) + 1) + "|"]
    for method in METHODS:
        lines.append(f"| {NAMES[method]} DTW mm | " + " | ".join(_cell(m[method]["dtw_mm"], n, "{:.3f}") for n in speeds) + " |")
        paper = PAPER_DTW_MM[task][method]
        lines.append("| (paper) | " + " | ".join(f"{paper[PAPER_SPEEDS.index(n)]:.3f}" for n in speeds) + " |")
    for method in ("irlc", "i2rlc"):
        lines.append(f"| {NAMES[method]} RMS force N | " + " | ".join(_cell(m[method]["rms_force_n"], n) for n in speeds) + " |")
        if task == "peg-in-hole":
            paper = PAPER_PEG_RMS_FORCE_N[method]
            lines.append("| (paper) | " + " | ".join(f"{paper[PAPER_SPEEDS.index(n)]:.2f}" for n in speeds) + " |")
    key = "erased_fraction" if "erased_fraction" in m["playback"] else "inserted"
    for method in METHODS:
        vals = m[method].get(key, {})
        fmt = "{:.0%}" if key == "erased_fraction" else "{}"
        lines.append(f"| {NAMES[method]} {key.replace('_', ' ')} | " + " | ".join(_cell(vals, n, fmt) for n in speeds) + " |")
    stops = {
        meth: [f"{s['speed']}x it {s['iteration']}" for s in m[meth].get("protective_stops", [])] for meth in ("irlc", "i2rlc")
    }
    lines.append("")
    lines.append(f"Protective stops: IRLC {', '.join(stops['irlc']) or 'none'}; I2RLC {', '.join(stops['i2rlc']) or 'none'}.")
    return "\n".join(lines)


def bench_table(report: dict) -> list[list[str]]:
    """The claims of `bench_claims` as table rows."""
    rows = []
    for task, t in report["tasks"].items():
        for c in t["claims"]:
            detail = ", ".join(
                f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in c["on_the_means"].items() if k != "holds"
            )
            pooled = "holds" if c["on_the_means"]["holds"] else "does not hold"
            rows.append([task, c["claim"].replace("_", " "), f"{c['held_on']} of {c['demos']}", f"{pooled} ({detail})"])
    return rows


BENCH_COLUMNS = ["task", "claim (task bound)", "holds on demonstrations", "on the means over demonstrations"]


def report(run_dir: Path) -> dict:
    if any(run_dir.glob("*-demo*/result.json")):
        return {"bench": bench_claims(run_dir)}
    out: dict = {"run": str(run_dir), "tasks": {}}
    for task in TASKS:
        path = run_dir / task / "results.json"
        if path.exists():
            results = json.loads(path.read_text())
            out["tasks"][task] = {"claims": claims(task, results), "table_md": task_md(task, results)}
    if not out["tasks"]:
        raise ValueError(f"{run_dir}: no <task>/results.json here (hasten demo writes them)")
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run", help="a hasten demo output folder (runs/<id>), or a method bench's (hasten bench methods --out)")
    p.add_argument(
        "--results", type=Path, help="also write the docs results file (a bench: paper-bench.json; a run: paper-comparison.json)"
    )
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")


def run(a: argparse.Namespace) -> int:
    try:
        r = report(Path(a.run))
    except ValueError as exc:
        print(f"hasten study paper: {exc}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(r))
        return 0
    if "bench" in r:
        print("| " + " | ".join(BENCH_COLUMNS) + " |\n" + "|---" * len(BENCH_COLUMNS) + "|")
        for row in bench_table(r["bench"]):
            print("| " + " | ".join(row) + " |")
        if a.results:
            from tools.bench.provenance import provenance

            tasks = list(r["bench"]["tasks"])
            commands = [f"hasten bench methods --task {t} --out runs/<name>" for t in tasks] + ["hasten study paper runs/<name>"]
            table = {"columns": BENCH_COLUMNS, "rows": bench_table(r["bench"])}
            saved = {**provenance(commands), "tables": {"claims": table}, "claims": r["bench"]}
            a.results.write_text(json.dumps(saved, indent=1) + "\n")
        return 0
    for t in r["tasks"].values():
        print(t["table_md"])
        print()
        for name, c in t["claims"].items():
            detail = ", ".join(f"{k} {v}" for k, v in c.items() if k != "holds")
            print(f"- {name}: {'holds' if c['holds'] else 'does not hold'} ({detail})")
        print()
    if a.results:
        a.results.write_text(json.dumps(run_results_file(Path(a.run), r), indent=1, ensure_ascii=False) + "\n")
    return 0


def run_results_file(run_dir: Path, r: dict) -> dict:
    """The docs results file of a `hasten demo` run beside the paper (docs/results/paper-comparison.json):
    each task's table (the rows of `task_md`) and its claims; the command names the run's bound."""
    from core.config import SchedulerParams
    from tools.bench.provenance import provenance

    tasks = list(r["tasks"])
    shape = json.loads((run_dir / tasks[0] / "results.json").read_text()).get("bound", {}).get("shape")
    demo = "hasten demo" + (f" --bound-shape {shape}" if shape and shape != SchedulerParams.bound_shape else "")
    demo += " --task all" if len(tasks) == len(TASKS) else f" --task {tasks[0]}" if len(tasks) == 1 else ""
    tables = {}
    for task, t in r["tasks"].items():
        lines = [line for line in t["table_md"].splitlines() if line.startswith("|") and not line.startswith("|---")]
        cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines]
        tables[task] = {"columns": cells[0], "rows": cells[1:]}
    claims = {task: t["claims"] for task, t in r["tasks"].items()}
    return {**provenance([f"{demo} --out runs/<id>", "hasten study paper runs/<id>"]), "tables": tables, "claims": claims}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hasten study paper", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
