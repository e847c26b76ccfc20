"""`hasten bench studies`: the same study on this machine and on a two-node Ray cluster, side by side.

The study is `points` in-process refinements (`hasten study methods` points: flat-erase, task bound,
playback and LIRLC to 10x, demonstrations 0..points-1). Locally it runs two at a time (`--parallel 2`);
on the cluster a head and a worker node (`ray start`, processes of this machine, one CPU each: the same
two CPUs) run it as Ray tasks. Repeats are interleaved; every run's result.json files must be equal
byte for byte to the first local run's.

Per run: the wall time of the whole study (the engine's start and end included, not `ray start`) and
the engine's overhead per point, `(wall x slots - sum of the points' own times) / points`: the slot time
not spent refining (the engine's start and end shared out over the points, processes starting,
imports, scheduling, the files packed and unpacked, an idle slot in the last round). From the Ray
medians it projects a study on N nodes of `slots` CPUs each: `ceil(points / (N x slots)) x (point +
overhead)` (with few points per slot the start's share is larger than measured here).
"""

from __future__ import annotations

import math
import statistics
import tempfile
import time
from pathlib import Path

from tools.studies.engine import Point, failed, run_study
from tools.studies.ray_nodes import LocalCluster

SLOTS = 2  # local --parallel 2 against two one-CPU nodes


def study_points(points: int) -> list[Point]:
    args = {"task": "flat-erase", "bound": "task", "heldout": 3, "methods": ["playback", "lirlc"], "speeds": None}
    return [Point(f"demo{d}", "tools.studies.methods:method_point", {**args, "demo": d}) for d in range(points)]


def _run(points: list[Point], out: Path, ray: str | None) -> dict:
    t0 = time.perf_counter()
    outcomes = run_study(points, out, ray=ray, parallel=SLOTS, label="bench " + ("ray" if ray else "local"))
    wall = time.perf_counter() - t0
    lost = failed(outcomes)
    if lost:
        raise RuntimeError(f"bench studies: points {lost} failed; see {out}/<point>/error.txt")
    own = [o.wall_s for o in outcomes.values()]
    return {
        "wall_s": round(wall, 3),
        "point_s_mean": round(statistics.fmean(own), 3),
        "overhead_per_point_s": round((wall * SLOTS - sum(own)) / len(points), 3),
        "nodes": sorted({o.node for o in outcomes.values()}),
        "results": {k: (out / k / "result.json").read_bytes() for k in outcomes},
    }


def projected_wall_s(points: int, nodes: int, slots: int, point_s: float, overhead_s: float) -> float:
    return round(math.ceil(points / (nodes * slots)) * (point_s + overhead_s), 1)


def bench_studies(points: int = 12, repeats: int = 3) -> dict:
    study = study_points(points)
    runs: dict[str, list[dict]] = {"local": [], "ray": []}
    t0 = time.perf_counter()
    cluster = LocalCluster(cpus=1)
    cluster.add_worker()
    cluster_start_s = time.perf_counter() - t0
    try:
        with tempfile.TemporaryDirectory(prefix="hasten-bench-studies-") as tmp:
            for r in range(repeats):
                runs["local"].append(_run(study, Path(tmp) / f"local-{r}", None))
                runs["ray"].append(_run(study, Path(tmp) / f"ray-{r}", cluster.address))
    finally:
        cluster.close()
    first = runs["local"][0]["results"]
    identical = all(run["results"] == first for rs in runs.values() for run in rs)
    summary = {}
    for engine, rs in runs.items():
        summary[engine] = {
            "wall_s_median": round(statistics.median(r["wall_s"] for r in rs), 2),
            "point_s_median": round(statistics.median(r["point_s_mean"] for r in rs), 2),
            "overhead_per_point_s_median": round(statistics.median(r["overhead_per_point_s"] for r in rs), 3),
            "nodes": len(rs[0]["nodes"]),
        }
        for r in rs:
            del r["results"]
    ray = summary["ray"]
    projection = {
        f"{n} node(s) x {SLOTS} CPUs, {p} points": projected_wall_s(
            p, n, SLOTS, ray["point_s_median"], ray["overhead_per_point_s_median"]
        )
        for n in (1, 10)
        for p in (points, 10 * points)
    }
    return {
        "points": points,
        "repeats": repeats,
        "slots": SLOTS,
        "cluster_start_s": round(cluster_start_s, 1),
        "identical_results": identical,
        "summary": summary,
        "ratio_ray_over_local": round(ray["wall_s_median"] / summary["local"]["wall_s_median"], 3),
        "projection_s": projection,
        "runs": runs,
    }


def studies_table(res: dict) -> str:
    lines = [
        f"| engine ({res['points']} points, {res['slots']} CPUs; median of {res['repeats']}) | wall s "
        "| refinement per point s | engine overhead per point s | ratio to local |",
        "|---|---|---|---|---|",
    ]
    local = res["summary"]["local"]["wall_s_median"]
    for engine, s in res["summary"].items():
        name = "this machine, 2 processes" if engine == "local" else f"Ray, {s['nodes']} nodes x 1 CPU"
        lines.append(
            f"| {name} | {s['wall_s_median']:.1f} | {s['point_s_median']:.2f} | {s['overhead_per_point_s_median']:.3f} "
            f"| {s['wall_s_median'] / local:.3f} |"
        )
    lines.append("")
    lines.append("| projected from the Ray medians | wall s |")
    lines.append("|---|---|")
    lines += [f"| {k} | {v} |" for k, v in res["projection_s"].items()]
    return "\n".join(lines) + "\n"


def results_file(res: dict, command: str) -> dict:
    from tools.bench.provenance import provenance

    local = res["summary"]["local"]["wall_s_median"]
    rows = []
    for engine, s in res["summary"].items():
        name = "this machine, 2 processes" if engine == "local" else f"Ray, {s['nodes']} nodes x 1 CPU (ray start, loopback)"
        ratio = round(s["wall_s_median"] / local, 3)
        rows.append([name, s["wall_s_median"], s["point_s_median"], s["overhead_per_point_s_median"], ratio])
    return {
        **provenance(command),
        "tables": {
            "engines": {
                "columns": [
                    f"engine ({res['points']} in-process points, {res['slots']} CPUs; median of {res['repeats']})",
                    "wall s",
                    "refinement per point s",
                    "engine overhead per point s",
                    "ratio to local",
                ],
                "rows": rows,
            },
            "projection": {
                "columns": ["projected from the Ray medians", "wall s"],
                "rows": [[k, v] for k, v in res["projection_s"].items()],
            },
        },
        "identical_results": res["identical_results"],
        "cluster_start_s": res["cluster_start_s"],
        "result": res,
    }
