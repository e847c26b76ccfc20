"""`hasten study paper RUN_DIR`: a refinement run's results beside the paper's, and its claims tested.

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


def claims(task: str, results: dict) -> dict:
    m = results["methods"]
    speeds = [n for n in PAPER_SPEEDS if str(n) in m["playback"]["dtw_mm"]]
    out: dict = {}
    i2, ir = m["i2rlc"]["dtw_mm"], m["irlc"]["dtw_mm"]
    both = [n for n in speeds if str(n) in i2 and str(n) in ir]
    wins = sum(i2[str(n)] < ir[str(n)] for n in both)
    out["i2rlc_dtw_below_irlc"] = {"speeds": len(both), "wins": wins, "holds": wins >= 6 and len(both) == 8}
    f2, fr = m["i2rlc"]["rms_force_n"], m["irlc"]["rms_force_n"]
    fb = [n for n in speeds if str(n) in f2 and str(n) in fr]
    lower = sum(f2[str(n)] <= fr[str(n)] for n in fb)
    out["i2rlc_force_not_above_irlc"] = {"speeds": len(fb), "lower_or_equal": lower, "holds": bool(fb) and lower * 2 > len(fb)}
    stops = m["i2rlc"].get("protective_stops", [])
    out["no_protective_stop_for_i2rlc"] = {"stops": len(stops), "holds": not stops}
    if "erased_fraction" in m["playback"]:
        e2 = m["i2rlc"].get("erased_fraction", {}).get("10")
        er = m["irlc"].get("erased_fraction", {}).get("10")
        holds = e2 is not None and er is not None and e2 >= 0.95 and er < 0.95
        out["at_10x_i2rlc_erases_95_irlc_leaves_segments"] = {"i2rlc": e2, "irlc": er, "holds": bool(holds)}
    return out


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


def report(run_dir: Path) -> dict:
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
    p.add_argument("run", help="a hasten demo output folder (runs/<id>)")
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
    for t in r["tasks"].values():
        print(t["table_md"])
        print()
        for name, c in t["claims"].items():
            detail = ", ".join(f"{k} {v}" for k, v in c.items() if k != "holds")
            print(f"- {name}: {'holds' if c['holds'] else 'does not hold'} ({detail})")
        print()
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hasten study paper", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
