"""`hasten study hold`: how far the tool travels after the reference stream stops (the follower's
watchdog hold), holding in place against holding the last gated target, side by side.

In-process (the follower's control tick on the simulated arm, as the actor runs it): each task's
demonstration played at 1x and 4x, the stream cut at several moments of it, then 1.5 s of hold;
the figure is the tool's largest distance from where it was when the hold began. Per profile
(rig, ideal) and hold mode: median, max, and the share of cuts under 1 mm.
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
HOLD_TICKS = 75  # 1.5 s


def hold_travel_mm(task: str, profile: str, speed: int, fraction: float, mode: str) -> float | None:
    """The tool's largest distance (mm) from its position when the watchdog hold began, over the
    hold; None if the stream never went stale there (a protective stop, say)."""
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
    return float(np.max(np.linalg.norm(held - held[0], axis=1)) * 1000)


def bench_hold(speeds: tuple[int, ...] = (1, 4), fractions: tuple[float, ...] = CUT_FRACTIONS) -> dict:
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
                    "under_1mm": round(sum(x < 1.0 for x in v) / len(v), 2),
                    "cuts": len(v),
                }
    return {"summary": summary, "rows": rows}


def hold_table(result: dict) -> str:
    """Per task and profile: the last target's travel (before) beside the in-place hold's (now)."""
    lines = [
        "| task | profile | median: last target → in place | max: last target → in place | cuts under 1 mm: target → in place |",
        "|---|---|---|---|---|",
    ]
    keys = sorted({k.rsplit("/", 1)[0] for k in result["summary"]}, key=lambda k: (k.startswith("all"), k))
    for key in keys:
        t, n = result["summary"][f"{key}/target"], result["summary"][f"{key}/in_place"]
        task, profile = key.split("/")
        lines.append(
            f"| {task} | {profile} | {t['median_mm']:.2f} → {n['median_mm']:.2f} mm | {t['max_mm']:.2f} → {n['max_mm']:.2f} mm"
            f" | {100 * t['under_1mm']:.0f} → {100 * n['under_1mm']:.0f} % of {n['cuts']} |"
        )
    return "\n".join(lines) + "\n"
