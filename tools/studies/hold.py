"""`hasten study hold`: how far the tool travels after the reference stream stops (the follower's
watchdog hold), holding in place against holding the last gated target, side by side.

In-process (the follower's control tick on the simulated arm, as the actor runs it): each task's
demonstration played at 1x, 4x and 10x, the stream cut at several moments of it, then 1.5 s of
hold; the figure is the tool's travel over the hold, 50 ms averages: the largest distance of the
tool's mean position over any 50 ms of the hold from its mean over the hold's first 50 ms. Per
profile (rig, ideal) and hold mode: median, max, and the share of cuts within the bound (1 mm on
the ideal profile, 2 mm on the rig's).
"""

from __future__ import annotations

import dataclasses
import statistics

import numpy as np

from core.safety import SafetyLimits
from core.sim.demos import demo_reference
from core.sim.plant import arm_for
from core.sim.playback import SimFollower
from core.sim.profile import get_profile
from core.tasks import TASKS

MODES = ("target", "in_place")
CUT_FRACTIONS = (0.2, 0.35, 0.5, 0.65, 0.8)
SPEEDS = (1, 4, 10)
HOLD_TICKS = 75  # 1.5 s
AVERAGE_STEPS = 25  # 50 ms at 500 Hz: the travel is of 50 ms means (a sensor's noise is not travel)
BOUND_MM = {"ideal": 1.0, "rig": 2.0}  # what a hold must keep the tool within


def hold_travel_mm(task: str, profile: str, speed: int, fraction: float, mode: str) -> float | None:
    """The tool's travel (mm, 50 ms means) over the watchdog hold from where it began; None if the
    stream never went stale there (a protective stop, say)."""
    limits = dataclasses.replace(SafetyLimits(), watchdog_hold=mode)
    follower = SimFollower(arm_for(task, (0.0, 0.0), get_profile(profile)), limits=limits)
    ref = demo_reference(follower.arm.scene).downsample(speed)
    c = follower.controller
    follower.start_at(ref)
    t0 = c.step_index * c.dt
    stop_at = int(len(ref) * fraction)
    positions, held_from = [], None
    for k in range(stop_at + HOLD_TICKS):
        if k < stop_at:
            pose = ref.pose(k)
            c.offer(pose.translation, pose.rotation, t0 + k * 0.02)
        for _ in range(c.steps_per_tick):
            c.step(c.step_index * c.dt, watchdog=True)
            if held_from is None and c.gate.stale and not c.gate.stopped:
                held_from = len(positions)
            positions.append(c.kin.fk(c.q).translation.copy())
    if held_from is None:
        return None
    held = np.array(positions[held_from:])
    means = np.cumsum(np.vstack([np.zeros(3), held]), axis=0)
    means = (means[AVERAGE_STEPS:] - means[:-AVERAGE_STEPS]) / AVERAGE_STEPS  # every 50 ms window's mean
    return float(np.max(np.linalg.norm(means - means[0], axis=1)) * 1000)


def bench_hold(speeds: tuple[int, ...] = SPEEDS, fractions: tuple[float, ...] = CUT_FRACTIONS) -> dict:
    rows = []
    for task in TASKS:
        for profile in ("rig", "ideal"):
            for speed in speeds:
                for f in fractions:
                    row = {"task": task, "profile": profile, "speed": speed, "cut_at": f}
                    row.update({m: hold_travel_mm(task, profile, speed, f, m) for m in MODES})
                    rows.append(row)
    summary = {}
    for task in (*TASKS, "all"):
        for profile in ("rig", "ideal"):
            for mode in MODES:
                v = [r[mode] for r in rows if r["profile"] == profile and task in ("all", r["task"]) and r[mode] is not None]
                summary[f"{task}/{profile}/{mode}"] = {
                    "median_mm": round(statistics.median(v), 2),
                    "max_mm": round(max(v), 2),
                    "within_bound": round(sum(x <= BOUND_MM[profile] for x in v) / len(v), 2),
                    "bound_mm": BOUND_MM[profile],
                    "cuts": len(v),
                }
    return {"summary": summary, "rows": rows}


def _rows(result: dict) -> list[list[str]]:
    out = []
    for task in TASKS:
        for profile in ("ideal", "rig"):
            t, n = result["summary"][f"{task}/{profile}/target"], result["summary"][f"{task}/{profile}/in_place"]
            per_speed = []
            for speed in sorted({r["speed"] for r in result["rows"]}):
                v = [r["in_place"] for r in result["rows"] if (r["task"], r["profile"], r["speed"]) == (task, profile, speed)]
                v = [x for x in v if x is not None]
                per_speed.append(f"{speed}x {max(v):.2f}" if v else f"{speed}x -")
            out.append([
                task,
                profile,
                f"{t['median_mm']:.2f} → {n['median_mm']:.2f} mm",
                f"{t['max_mm']:.2f} → {n['max_mm']:.2f} mm",
                ", ".join(per_speed),
                f"{100 * t['within_bound']:.0f} → {100 * n['within_bound']:.0f} % of {n['cuts']} (≤ {n['bound_mm']:g} mm)",
            ])  # fmt: skip
    return out


COLUMNS = [
    "task",
    "profile",
    "median travel (50 ms means): last target → in place",
    "max",
    "in place, max per speed (mm)",
    "cuts within the bound",
]


def hold_table(result: dict) -> str:
    """Per task and profile: the last target's travel (before) beside the in-place hold's (now)."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(row) + " |" for row in _rows(result)]
    return "\n".join(lines) + "\n"


def results_file(result: dict, command: str) -> dict:
    """The docs results file (docs/results/hold.json): provenance and the table docs/robustness.md shows."""
    from tools.bench.provenance import provenance

    return {**provenance(command), "tables": {"hold": {"columns": COLUMNS, "rows": _rows(result)}}, "rows": result["rows"]}
