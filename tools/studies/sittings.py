"""`hasten study sittings`: where a final replayed in another sitting misses, and why.

In-process on the rig profile, LIRLC (task bound) refined on demonstrations 0..N-1 of each erasing
task (operator and plant seed d), its 10x final replayed under fresh noise in its own sitting, in new
sittings adapted by a calibration hold (core/refine/sittings.py), and there as it is. For each replay:
the tool's error to the demonstration's path sample by sample (not DTW), in the first `START_S` of
the playback and after it, and the error at the first sample.

The split is what the adaptation does not reach: a simulated scene reset puts the arm at the
reference's first pose (the teleport of core/sim/env.py), out of equilibrium by the sitting's rest
offset, and FDCC relaxes it over the first few hundred milliseconds. The refinement's playbacks all
start so in its own sitting (it learns that transient away); an adapted reference starts at its
adapted first pose, so the transient is the new sitting's own. On a real arm the scene reset is a move
under FDCC that ends at rest (core/follower.MoveTo), where there is no such transient to differ.
"""

from __future__ import annotations

import statistics

import numpy as np

from core.refine import Demonstration, LeadConfig, RefinementConfig, SessionClock, compare_methods, task_bound
from core.sim.plant import arm_for
from core.sim.playback import SimFollower
from core.sim.profile import get_profile
from core.sim.teleop import demonstrate

START_S = 0.4
KINDS = {
    "lirlc:heldout": "same sitting",
    "lirlc:new-sitting": "new sitting, adapted",
    "lirlc:new-sitting:unadapted": "new sitting, as it is",
}


def sitting_errors(task: str, demo_index: int, speed: int = 10) -> list[dict]:
    """Each replay of LIRLC's final at `speed`: its kind, DTW, pointwise error early / late / at start."""
    profile = get_profile("rig").with_overrides({"seed": demo_index})
    follower = SimFollower(arm_for(task, (0.0, 0.0), profile))
    ref, ex = demonstrate(follower, profile, demo_index=demo_index)
    demo = Demonstration(reference=ref, measured=ex.measured, forces=ex.forces)
    played = []
    config = RefinementConfig(bound=task_bound(task), methods=("lirlc",), lead=LeadConfig())
    compare_methods(follower, demo, config, task, progress=played.append, clock=SessionClock(profile.ft.reset_duration_s))
    rows = []
    k = int(round(START_S * demo.reference.rate_hz))
    for it in played:
        if it.speed != speed or it.method not in KINDS:
            continue
        n = min(len(it.measured), len(it.desired))
        err = np.linalg.norm(it.measured.positions[:n] - it.desired.positions[:n], axis=1) * 1000
        rows.append(
            {
                "task": task,
                "demo": demo_index,
                "kind": KINDS[it.method],
                "dtw_mm": it.dtw_mm,
                "start_mm": float(err[:k].mean()),
                "after_mm": float(err[k:].mean()),
                "first_sample_mm": float(err[0]),
            }
        )
    return rows


def bench_sittings(tasks: tuple[str, ...] = ("flat-erase", "curved-erase"), demos: int = 3) -> dict:
    rows = [r for task in tasks for d in range(demos) for r in sitting_errors(task, d)]
    summary = []
    for task in tasks:
        for kind in KINDS.values():
            sel = [r for r in rows if r["task"] == task and r["kind"] == kind]
            if sel:
                summary.append(
                    {
                        "task": task,
                        "kind": kind,
                        "replays": len(sel),
                        **{f: statistics.fmean(r[f] for r in sel) for f in ("dtw_mm", "first_sample_mm", "start_mm", "after_mm")},
                    }
                )
    return {"demos": demos, "start_s": START_S, "rows": rows, "summary": summary}


COLUMNS = [
    "task",
    "LIRLC's 10x final replayed",
    "replays",
    "DTW mm",
    "error at the first sample mm",
    f"error, first {START_S} s mm",
    "error after mm",
]


def _rows(result: dict) -> list[list]:
    return [
        [
            s["task"],
            s["kind"],
            s["replays"],
            round(s["dtw_mm"], 2),
            round(s["first_sample_mm"], 2),
            round(s["start_mm"], 2),
            round(s["after_mm"], 2),
        ]
        for s in result["summary"]
    ]


def sittings_table(result: dict) -> str:
    lines = ["| " + " | ".join(COLUMNS) + " |", "|---" * len(COLUMNS) + "|"]
    lines += ["| " + " | ".join(map(str, r)) + " |" for r in _rows(result)]
    return "\n".join(lines)


def results_file(result: dict, command: str) -> dict:
    from tools.bench.provenance import provenance

    return {**provenance(command), "tables": {"sittings": {"columns": COLUMNS, "rows": _rows(result)}}, "rows": result["rows"]}
