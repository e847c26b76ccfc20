"""`hasten study sweep`: where does incremental speed pay off? IRLC against I2RLC over a grid of plant parameters.

Each grid point is a whole rig run through the actors: a simulated demonstration recorded
(sim-teleop.toml) and refined at the top speed (sim-refine.toml: playback, IRLC from scratch at that
speed, I2RLC 2x..top), on the rig profile with the point's parameters overridden, in its own Zenoh
namespace with its own router port, so points run side by side (`--parallel`) and as Ray tasks on a
cluster (`--ray ADDRESS`: each takes RIG_CPUS of a node; tools/studies/engine.py). A point whose
`result.json` exists is done: a sweep that was stopped goes on where it was.

Writes `sweep.json` (every point's parameters and results, and I2RLC's advantage: IRLC's final DTW
minus I2RLC's, I2RLC's erased fraction minus IRLC's, at the top speed; medians over seeds) and
`sweep.png` (heat maps of the two advantages over the grid; one parameter gives a line plot).
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import sys
from pathlib import Path

from core.refine.settings import SPEEDS, RefinementConfig
from core.sim.profile import get_profile
from core.tasks import TASKS
from tools.studies.engine import RIG_CPUS, Point, StudyError, add_engine_arguments, failed, run_study

SWEPT_METHODS = ("playback", "irlc", "i2rlc")  # what a point compares (summarise)


def parse_grid(items: list[str]) -> list[tuple[str, list[float]]]:
    """`--grid ft.bias_force_std_n=0,1,2` (one or two of them) -> [(name, values)]; names checked."""
    grid = []
    for item in items:
        name, sep, values = item.partition("=")
        if not sep or not values:
            raise ValueError(f"--grid {item!r}: expected NAME=V1,V2,... e.g. ft.bias_force_std_n=0,1,2")
        try:
            vals = [float(v) for v in values.split(",")]
        except ValueError:
            raise ValueError(f"--grid {item!r}: values must be numbers") from None
        for v in vals:
            get_profile("rig", {name.strip(): v})  # an unknown or invalid parameter fails here, named
        grid.append((name.strip(), vals))
    if not 1 <= len(grid) <= 2:
        raise ValueError("--grid: give one or two parameters")
    return grid


def grid_points(grid: list[tuple[str, list[float]]]) -> list[dict[str, float]]:
    names = [n for n, _ in grid]
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*(v for _, v in grid))]


def _toml(value: float) -> str:
    return repr(float(value))


def _seed_dir(point_dir: Path, seed: int, task: str) -> tuple[Path, bool]:
    """The folder of one seed's run and whether it finished. Recordings are never overwritten: a
    run that was killed keeps its folder, and the seed runs again in a fresh one beside it."""
    runs = sorted(point_dir.glob(f"seed-{seed}"), key=str) + sorted(point_dir.glob(f"seed-{seed}-retry-*"), key=str)
    for run in runs:
        if (run / task / "results.json").exists():
            return run, True
    fresh = point_dir / f"seed-{seed}"
    k = 1
    while fresh.exists():
        fresh = point_dir / f"seed-{seed}-retry-{k}"
        k += 1
    return fresh, False


def run_point(args: dict, point_dir: Path) -> dict:
    """One grid point (a study point: in a process of its own or a Ray task): for each seed, a
    demonstration and its refinement at the top speed through the actors, in `point_dir`; returns
    the point's result (the study writes it to result.json)."""
    from tools.cli.common import stdout_to_stderr
    from tools.cli.rig_runs import record_and_refine, use_profile

    index, params = args["index"], args["params"]
    (point_dir / "point.json").write_text(json.dumps({"index": index, "params": params}, indent=1))
    per_seed = []
    for seed in range(args["seeds"]):
        seed_dir, finished = _seed_dir(point_dir, seed, args["task"])
        task_dir = seed_dir / args["task"]
        results_path = task_dir / "results.json"
        if not finished:
            plant = [f"{k}={_toml(v)}" for k, v in params.items()] + [f"seed={seed}", f"operator.seed={seed}"]
            rig = [f'rig.namespace="hasten/sweep/p{index}"']  # each rig's router on a free port (run_rig)
            use_profile(args["profile"], plant, rig)
            demo_mcap = task_dir / "session.mcap"
            with stdout_to_stderr(args["json"]):  # the actors' tables; --json leaves one object on stdout
                code = record_and_refine(
                    args["task"],
                    task_dir,
                    demo_mcap,
                    seed_dir,
                    [args["speed"]],
                    args["iters"],
                    args["gain"],
                    methods=SWEPT_METHODS,
                    label=f"point {index}",
                )
            if code != 0 or not results_path.exists():
                raise RuntimeError(f"point {index} {params} seed {seed}: the rig failed (exit {code}); logs in {seed_dir}/logs")
        per_seed.append(json.loads(results_path.read_text()))
    return {"index": index, "params": params, **summarise(per_seed, args["speed"])}


def summarise(per_seed: list[dict], speed: int) -> dict:
    """Final DTW, erased fraction, RMS force and protective stops at `speed` per method, medians over
    seeds, and I2RLC's advantage."""
    top = str(speed)

    def med(method: str, key: str) -> float | None:
        vals = [r["methods"][method].get(key, {}).get(top) for r in per_seed]
        vals = [v for v in vals if v is not None]
        return round(statistics.median(vals), 4) if vals else None

    out: dict = {"seeds": len(per_seed)}
    for method in SWEPT_METHODS:
        out[method] = {
            "dtw_mm": med(method, "dtw_mm"),
            "erased_fraction": med(method, "erased_fraction"),
            "rms_force_n": med(method, "rms_force_n"),
            "protective_stops": sum(len(r["methods"][method].get("protective_stops", [])) for r in per_seed),
        }
    irlc, i2 = out["irlc"], out["i2rlc"]
    out["advantage_dtw_mm"] = None if None in (irlc["dtw_mm"], i2["dtw_mm"]) else round(irlc["dtw_mm"] - i2["dtw_mm"], 4)
    both = None not in (irlc["erased_fraction"], i2["erased_fraction"])
    out["advantage_erased"] = round(i2["erased_fraction"] - irlc["erased_fraction"], 4) if both else None
    return out


def heat_map(sweep: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    grid = sweep["grid"]
    points = sorted(sweep["points"], key=lambda p: p["index"])
    keys = [("advantage_dtw_mm", "IRLC DTW - I2RLC DTW at top speed, mm"), ("advantage_erased", "I2RLC - IRLC erased fraction")]
    keys = [k for k in keys if any(p.get(k[0]) is not None for p in points)]
    fig, axes = plt.subplots(1, len(keys), figsize=(5.2 * len(keys), 4.0), dpi=110, squeeze=False)
    for ax, (key, title) in zip(axes[0], keys, strict=True):
        if len(grid) == 1:
            name, values = grid[0]
            by_value = {p["params"][name]: p.get(key) for p in points}  # a failed point leaves a gap
            ys = [by_value.get(v) for v in values]
            ax.plot(values, [np.nan if y is None else y for y in ys], marker="o")
            ax.axhline(0.0, color="k", lw=0.8)
            ax.set_xlabel(name)
        else:
            (n0, v0), (n1, v1) = grid
            z = np.full((len(v0), len(v1)), np.nan)
            for p in points:
                i, j = v0.index(p["params"][n0]), v1.index(p["params"][n1])
                z[i, j] = np.nan if p.get(key) is None else p[key]
            lim = np.nanmax(np.abs(z)) if np.isfinite(z).any() else 1.0
            im = ax.imshow(z, origin="lower", cmap="RdBu", vmin=-lim, vmax=lim, aspect="auto")
            ax.set_xticks(range(len(v1)), [f"{v:g}" for v in v1])
            ax.set_yticks(range(len(v0)), [f"{v:g}" for v in v0])
            ax.set_xlabel(n1)
            ax.set_ylabel(n0)
            for i in range(len(v0)):
                for j in range(len(v1)):
                    if np.isfinite(z[i, j]):
                        ax.text(j, i, f"{z[i, j]:+.2f}", ha="center", va="center", fontsize=8)
            fig.colorbar(im, ax=ax, shrink=0.85)
        ax.set_title(title + "\n(> 0: I2RLC ahead)", fontsize=9)
    fig.suptitle(
        f"{sweep['task']}, {sweep['speed']}x, profile {sweep['profile']}, {sweep['seeds']} seed(s) per point", fontsize=10
    )
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def collect(out: Path, grid, args: dict) -> dict:
    points = []
    for result in sorted(out.glob("point-*/result.json")):
        points.append(json.loads(result.read_text()))
    sweep = {
        "task": args["task"],
        "speed": args["speed"],
        "profile": args["profile"],
        "seeds": args["seeds"],
        "iterations": args["iters"],
        "gain": args["gain"],
        "grid": [[n, v] for n, v in grid],
        "points": points,
        "complete": len(points) == len(grid_points(grid)),
    }
    (out / "sweep.json").write_text(json.dumps(sweep, indent=1))
    if points:
        heat_map(sweep, out / "sweep.png")
    return sweep


def results_file(sweep: dict, command: str) -> dict:
    """The docs results file of a two-parameter sweep: the first parameter's values as rows, the
    second's as columns, each cell I2RLC's advantage (DTW mm, erased) and the two DTWs."""
    from tools.bench.provenance import provenance

    (row_name, row_values), (col_name, col_values) = sweep["grid"]
    by = {(p["params"][row_name], p["params"][col_name]): p for p in sweep["points"]}

    def cell(p: dict | None) -> str:
        if p is None or p["advantage_dtw_mm"] is None:
            return "–"
        points = round(100 * p["advantage_erased"]) if p["advantage_erased"] is not None else None
        erased = f", {points:+d} %" if points is not None else ""
        return f"{p['advantage_dtw_mm']:+.2f} mm{erased} (IRLC {p['irlc']['dtw_mm']:.2f} / I2RLC {p['i2rlc']['dtw_mm']:.2f})"

    columns = [f"{row_name} \\ {col_name}", *(f"{v:g}" for v in col_values)]
    rows = [[f"{r:g}", *(cell(by.get((r, c))) for c in col_values)] for r in row_values]
    name = "sweep-" + "-".join(n.rsplit(".", 1)[-1].split("_")[0] for n in (row_name, col_name))
    return {**provenance(command), "tables": {name: {"columns": columns, "rows": rows}}, "points": sweep["points"]}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--task", choices=TASKS, default="flat-erase")
    p.add_argument(
        "--grid", action="append", required=True, metavar="NAME=V1,V2,...", help="a profile parameter and its values (one or two)"
    )
    p.add_argument("--speed", type=int, default=max(SPEEDS), help="the top speed compared (default %(default)s)")
    p.add_argument(
        "--iters",
        type=int,
        default=RefinementConfig.iterations,
        help="I2RLC iterations per stage; IRLC gets I*(speed-1) (default %(default)s)",
    )
    p.add_argument("--gain", type=float, default=RefinementConfig.gain, help="learning gain l (default %(default)s)")
    p.add_argument("--seeds", type=int, default=1, help="plant/operator seeds per point (medians reported)")
    p.add_argument("--profile", default="rig")
    add_engine_arguments(p)
    p.add_argument("--out", required=True, help="the sweep's folder (resumable)")
    p.add_argument("--json", action="store_true", help="print sweep.json's object on stdout at the end")
    p.add_argument("--results", type=Path, help="two parameters: also write the docs results file (a table of the grid)")


def run(a: argparse.Namespace) -> int:
    try:
        grid = parse_grid(a.grid)
        get_profile(a.profile)
    except ValueError as exc:
        print(f"hasten study sweep: {exc}", file=sys.stderr)
        return 2
    if a.speed < 2 or a.seeds < 1 or a.parallel < 1 or a.iters < 1:
        print("hasten study sweep: --speed >= 2, --seeds, --parallel and --iters >= 1", file=sys.stderr)
        return 2
    out = Path(a.out)
    args = {
        "json": a.json,
        "task": a.task,
        "speed": a.speed,
        "iters": a.iters,
        "gain": a.gain,
        "seeds": a.seeds,
        "profile": a.profile,
    }
    points = [
        Point(f"point-{i:03d}", "tools.studies.sweep:run_point", {**args, "index": i, "params": pt}, cpus=RIG_CPUS)
        for i, pt in enumerate(grid_points(grid))
    ]

    def note(o) -> str:
        return f"{o.key} {o.result['params']}: I2RLC ahead by {o.result['advantage_dtw_mm']} mm"

    try:
        outcomes = run_study(points, out, ray=a.ray, parallel=a.parallel, label="sweep", note=note)
    except StudyError as exc:
        print(f"hasten study sweep: {exc}", file=sys.stderr)
        return 2
    sweep = collect(out, grid, args)
    if a.results and len(grid) == 2:
        words = ["hasten study sweep", f"--task {a.task}", *(f"--grid {g}" for g in a.grid)]
        words += [f"--speed {a.speed}"] if a.speed != max(SPEEDS) else []
        words += [f"--seeds {a.seeds}"] if a.seeds != 1 else []
        words += [f"--parallel {a.parallel}", "--out runs/<id>"]
        a.results.write_text(json.dumps(results_file(sweep, " ".join(words)), indent=1, ensure_ascii=False) + "\n")
    if a.json:
        print(json.dumps(sweep))
    else:
        print(f"{len(sweep['points'])}/{len(points)} points in {out}/sweep.json, heat map {out}/sweep.png")
    return 1 if failed(outcomes) else 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="hasten study sweep", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
