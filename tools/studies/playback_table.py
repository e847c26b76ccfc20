"""`hasten sim` over tasks, speeds and plant seeds: the playback table beside the paper's.

Playback is the method-free measurement the plant is calibrated on (docs/simulated-rig.md): per task, the
median over seeds of DTW per speed, its ratio to the paper's playback row, and whether the ratio is
inside the target band; the 1x demonstration's outcome and the 10x playback's erased fraction.
"""

from __future__ import annotations

import statistics
import sys

from core.paper import PLAYBACK_RATIO_BOUNDS, paper_dtw
from core.sim.profile import RigProfile, flatten
from core.sim.runs import run_speeds


def seeded(profile: RigProfile, seed: int) -> RigProfile:
    """The profile with plant and operator seeds set to `seed` (one lab day, one person's demo)."""
    return profile.with_overrides({"seed": seed, "operator.seed": seed}, name=profile.name)


def playback_table(
    tasks: list[str], speeds: list[int], profile: RigProfile, seeds: int = 1, measure_images: bool = True, quiet: bool = False
) -> dict:
    out: dict = {"profile": profile.name, "profile_parameters": flatten(profile), "seeds": seeds, "tasks": {}}
    for task in tasks:
        per_seed = []
        for s in range(seeds):
            runs = run_speeds(task, speeds, profile=seeded(profile, s), measure_images=measure_images)
            per_seed.append([r.report for r in runs])
            if not quiet:
                row = " ".join(f"{r.report['speed']}x {r.report['tracking_dtw_mm']:.2f}" for r in runs)
                print(f"[{task}] seed {s}: DTW mm {row}", file=sys.stderr, flush=True)
        rows = []
        for k, speed in enumerate(speeds):
            reports = [seed_reports[k] for seed_reports in per_seed]
            dtws = [r["tracking_dtw_mm"] for r in reports]
            row = {
                "speed": speed,
                "dtw_mm_median": round(statistics.median(dtws), 3),
                "dtw_mm_per_seed": dtws,
                "rms_force_n_median": round(statistics.median(r["rms_force_n"] for r in reports), 3),
                "protective_stops": sum(r["protective_stop"] for r in reports),
            }
            paper = paper_dtw(task, "playback", speed)
            if paper is not None:
                lo, hi = PLAYBACK_RATIO_BOUNDS[task]
                ratio = row["dtw_mm_median"] / paper
                row.update(paper_dtw_mm=paper, ratio=round(ratio, 2), within_target=bool(lo <= ratio <= hi))
            if "erased_fraction" in reports[0]:
                row["erased_fraction_median"] = round(statistics.median(r["erased_fraction"] for r in reports), 3)
            else:
                row["inserted"] = sum(r["inserted"] for r in reports)
            rows.append(row)
        first = [seed_reports[0] for seed_reports in per_seed]
        demo = (
            {"erased_fraction_median": round(statistics.median(r["demo_erased_fraction"] for r in first), 3)}
            if "demo_erased_fraction" in first[0]
            else {"inserted": sum(r["demo_inserted"] for r in first), "of": seeds}
        )
        out["tasks"][task] = {"demo": demo, "rows": rows}
    return out


def table_md(result: dict) -> str:
    lines = [f"Playback on profile `{result['profile']}`, median of {result['seeds']} seed(s):", ""]
    for task, t in result["tasks"].items():
        rows = t["rows"]
        head = "| " + task + " | " + " | ".join(f"{r['speed']}x" for r in rows) + " |"
        lines += [head, "|---" * (len(rows) + 1) + "|"]
        lines.append("| DTW mm (ours) | " + " | ".join(f"{r['dtw_mm_median']:.2f}" for r in rows) + " |")
        lines.append(
            "| DTW mm (paper) | " + " | ".join(f"{r['paper_dtw_mm']:.2f}" if "paper_dtw_mm" in r else "-" for r in rows) + " |"
        )
        lines.append(
            "| ratio (target) | "
            + " | ".join(f"{r['ratio']:.2f}{'' if r['within_target'] else ' ✗'}" if "ratio" in r else "-" for r in rows)
            + " |"
        )
        if "erased_fraction_median" in rows[0]:
            lines.append("| erased | " + " | ".join(f"{100 * r['erased_fraction_median']:.0f} %" for r in rows) + " |")
            demo = f"1x demonstration erased {100 * t['demo']['erased_fraction_median']:.0f} %"
        else:
            lines.append("| inserted | " + " | ".join(f"{r['inserted']}/{result['seeds']}" for r in rows) + " |")
            demo = f"1x demonstration inserted {t['demo']['inserted']}/{t['demo']['of']}"
        lines.append("| RMS force N | " + " | ".join(f"{r['rms_force_n_median']:.1f}" for r in rows) + " |")
        lines += ["", demo, ""]
    return "\n".join(lines)


def results_file(result: dict, command: str) -> dict:
    """The docs results file (docs/results/calibration.json): one table per task, the per-seed rows."""
    from tools.bench.provenance import provenance

    tables = {}
    for task, t in result["tasks"].items():
        rows = t["rows"]
        body = [
            ["DTW mm (ours)", *(f"{r['dtw_mm_median']:.2f}" for r in rows)],
            ["DTW mm (paper)", *(f"{r['paper_dtw_mm']:.2f}" if "paper_dtw_mm" in r else "–" for r in rows)],
            [
                "ratio (target)",
                *(f"{r['ratio']:.2f}{'' if r['within_target'] else ' ✗'}" if "ratio" in r else "–" for r in rows),
            ],
        ]
        if "erased_fraction_median" in rows[0]:
            body.append(["erased", *(f"{100 * r['erased_fraction_median']:.0f} %" for r in rows)])
        else:
            body.append(["inserted", *(f"{r['inserted']}/{result['seeds']}" for r in rows)])
        body.append(["RMS force N", *(f"{r['rms_force_n_median']:.1f}" for r in rows)])
        body.append(["protective stops", *(str(r["protective_stops"]) for r in rows)])
        tables[task] = {"columns": [task, *(f"{r['speed']}x" for r in rows)], "rows": body}
    per_seed = {task: {"demo": t["demo"], "rows": t["rows"]} for task, t in result["tasks"].items()}
    return {**provenance(command), "profile": result["profile"], "seeds": result["seeds"], "tables": tables, "per_seed": per_seed}
