"""`hasten study sittings`: where a final replayed in another sitting misses, and why.

In-process on the rig profile, LIRLC (task bound) refined on demonstrations 0..N-1 of each erasing
task (operator and plant seed d), its 10x final replayed under fresh noise in its own sitting, in new
sittings adapted by a calibration hold (core/refine/sittings.py), and there as it is. For each replay:
the tool's error to the demonstration's path sample by sample (not DTW), in the first `START_S` of
the playback and after it, and the error at the first sample.

First, method-free: how a scene reset leaves the arm in a sitting. The demonstration's start pose
held (the calibration hold, no method) after each of three resets in the same sitting and noise: the
arm set at the pose (what the simulator once did: out of equilibrium by the sitting's rest offset, which
FDCC relaxes over the first few hundred milliseconds), settled there under FDCC by `MoveTo`'s rule (the
simulator's reset, core/follower.py), and moved there from elsewhere as a real arm's reset does
(core/follower.MoveTo: lift, carry, lower, settle, the sitting's sensor error acting all the way). How
far the tool is from where it comes to rest, at the first sample and over the first `START_S`.
"""

from __future__ import annotations

import statistics

import numpy as np
import pinocchio as pin

from core.config import FollowerParams
from core.follower import MoveTo, execute, wire_rotation
from core.refine import Demonstration, LeadConfig, RefinementConfig, SessionClock, compare_methods, task_bound
from core.refine.sittings import CALIBRATION_SETTLED_S, calibration_hold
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


RESETS = {
    "set": "set at the pose",
    "settled": "settled at the pose (the simulator's reset)",
    "moved": "moved there, as on the rig (MoveTo)",
}
AWAY_M = np.array([0.02, 0.02, 0.01])  # where the "moved" reset starts: as a playback might have ended
SITTING_TIME_S = 5.0  # each reset at the same time since the sitting's zeroing: only the reset differs


def reset_rest_errors(task: str, demo_index: int, sittings: int = 3) -> list[dict]:
    """The calibration hold after each kind of reset, in new sittings 1..`sittings`: how far the
    tool is from its rest (the hold's mean after the settling) at the first sample and early on."""
    profile = get_profile("rig").with_overrides({"seed": demo_index})
    follower = SimFollower(arm_for(task, (0.0, 0.0), profile))
    ref, _ = demonstrate(follower, profile, demo_index=demo_index)
    hold = calibration_hold(ref.pose(0), ref.rate_hz)
    start = pin.SE3(wire_rotation(hold.rotations[0]), hold.positions[0])
    c = follower.controller
    k_start = int(round(START_S * hold.rate_hz))
    k_rest = int(round(CALIBRATION_SETTLED_S * hold.rate_hz))
    rows = []
    for sitting in range(1, sittings + 1):
        for kind, label in RESETS.items():
            where = pin.SE3(start.rotation, start.translation + AWAY_M) if kind == "moved" else start
            c.reset_scene(where, hold.noise_run(0), 0.0, session=sitting, session_time_s=SITTING_TIME_S, settle=kind != "set")
            if kind == "moved" and not MoveTo(c, start, FollowerParams().reset_lift_m, 0.0).run(0.0):
                raise RuntimeError(f"{task} demonstration {demo_index}: the move to the start pose did not settle")
            c.step_index = 0
            p = execute(c, hold, start=False).measured.positions
            rest = p[k_rest:].mean(axis=0)
            from_rest = np.linalg.norm(p - rest, axis=1) * 1000
            rows.append(
                {
                    "task": task,
                    "demo": demo_index,
                    "sitting": sitting,
                    "reset": label,
                    "rest_offset_mm": float(np.linalg.norm(rest - hold.positions[0]) * 1000),
                    "first_sample_mm": float(from_rest[0]),
                    "start_mm": float(from_rest[:k_start].mean()),
                }
            )
    return rows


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
    resets = [r for task in (*tasks, "peg-in-hole") for d in range(demos) for r in reset_rest_errors(task, d)]
    reset_summary = []
    for task in (*tasks, "peg-in-hole"):
        for label in RESETS.values():
            sel = [r for r in resets if r["task"] == task and r["reset"] == label]
            reset_summary.append(
                {
                    "task": task,
                    "reset": label,
                    "holds": len(sel),
                    **{
                        f: [min(r[f] for r in sel), statistics.fmean(r[f] for r in sel), max(r[f] for r in sel)]
                        for f in RESET_FIELDS
                    },
                }
            )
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
    return {
        "demos": demos,
        "start_s": START_S,
        "rows": rows,
        "summary": summary,
        "resets": resets,
        "reset_summary": reset_summary,
    }


RESET_FIELDS = ("rest_offset_mm", "first_sample_mm", "start_mm")
RESET_COLUMNS = [
    "task",
    "scene reset",
    "holds",
    "rest offset mm (min / mean / max)",
    "from rest at the first sample mm",
    f"from rest, first {START_S} s mm",
]


def _reset_rows(result: dict) -> list[list]:
    return [
        [s["task"], s["reset"], s["holds"], *("{:.2f} / {:.2f} / {:.2f}".format(*s[f]) for f in RESET_FIELDS)]
        for s in result["reset_summary"]
    ]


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


def _markdown(columns: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(columns) + " |", "|---" * len(columns) + "|"]
    lines += ["| " + " | ".join(map(str, r)) + " |" for r in rows]
    return "\n".join(lines)


def sittings_table(result: dict) -> str:
    return _markdown(RESET_COLUMNS, _reset_rows(result)) + "\n\n" + _markdown(COLUMNS, _rows(result))


def results_file(result: dict, command: str) -> dict:
    from tools.bench.provenance import provenance

    tables = {
        "resets": {"columns": RESET_COLUMNS, "rows": _reset_rows(result)},
        "sittings": {"columns": COLUMNS, "rows": _rows(result)},
    }
    return {**provenance(command), "tables": tables, "rows": result["rows"], "resets": result["resets"]}
