"""`hasten study peg-plant`: the peg's plant without any refinement method (its calibration check).

The peg demonstration (rig profile, the simulated operator's demonstration 0, plant seed 0) replayed as
it is, at 1x, 3x and 10x, in the demonstration's own sitting and in six new ones (the sensor zeroed
again: a fresh bias), and in the demonstration's sitting shifted 0-5 mm sideways (what another bias does
to it) -- once with the peg mount's lateral give (core.sim.scenes.PEG_MOUNT_LATERAL_N_PER_M) and once
rigid laterally, as the scene was before. Per case: protective stop, peak force, insertion depth.
The paper's playback inserts at every speed (its Table: 1.00 mm at 3x to 0.63 mm at 10x).
"""

from __future__ import annotations

import numpy as np

import core.sim.scenes as scenes
from core.se3 import PoseTrajectory
from core.sim.plant import arm_for
from core.sim.playback import SimFollower
from core.sim.profile import RIG
from core.sim.teleop import demonstrate

SITTINGS = (0, 1, 2, 4, 9000, 9010, 9020)  # the demonstration's, playback's, I2RLC's, LIRLC's, 3 new ones
SPEEDS = (1, 3, 10)
SHIFTS_MM = (0.0, 1.0, 2.0, 3.0, 5.0)


def _replays(lateral_n_per_m: float) -> list[dict]:
    saved = scenes.PEG_MOUNT_LATERAL_N_PER_M
    scenes.PEG_MOUNT_LATERAL_N_PER_M = lateral_n_per_m
    try:
        follower = SimFollower(arm_for("peg-in-hole", (0.0, 0.0), RIG))
    finally:
        scenes.PEG_MOUNT_LATERAL_N_PER_M = saved
    ref, _ = demonstrate(follower, RIG)
    cases = [(s, n, 0.0) for s in SITTINGS for n in SPEEDS] + [(0, n, dx) for dx in SHIFTS_MM[1:] for n in (1, 3)]
    rows = []
    for session, speed, dx in cases:
        r = PoseTrajectory(ref.positions + np.array([dx * 1e-3, 0.0, 0.0]), ref.rotations, ref.rate_hz)
        run = follower.execute(r.at_speed(speed) if speed > 1 else r, session=session)
        rows.append(
            {
                "lateral_n_per_m": lateral_n_per_m,
                "sitting": session,
                "speed": speed,
                "shift_mm": dx,
                "protective_stop": run.protective_stop,
                "peak_force_n": round(run.peak_force_n, 2),
                "insertion_depth_mm": float(run.outcome["insertion_depth_mm"]),
            }
        )
    return rows


def bench_peg_plant() -> dict:
    rows = _replays(scenes.PEG_MOUNT_LATERAL_N_PER_M) + _replays(0.0)
    summary = {}
    for name, k in (("mount", scenes.PEG_MOUNT_LATERAL_N_PER_M), ("rigid", 0.0)):
        new = [r for r in rows if r["lateral_n_per_m"] == k and r["sitting"] != 0]
        shifted = [r for r in rows if r["lateral_n_per_m"] == k and r["sitting"] == 0]
        summary[name] = {
            "new_sittings_stops": sum(r["protective_stop"] for r in new),
            "new_sittings_replays": len(new),
            "new_sittings_peak_force_n": [min(r["peak_force_n"] for r in new), max(r["peak_force_n"] for r in new)],
            "shifted_stops": {f"{dx:g}": sum(r["protective_stop"] for r in shifted if r["shift_mm"] == dx) for dx in SHIFTS_MM},
        }
    return {"rows": rows, "summary": summary}


def peg_plant_table(result: dict) -> str:
    lines = [
        "| peg mount | new sittings: stops / replays (1x, 3x, 10x) | peak force N "
        "| demo's sitting shifted 0 / 1 / 2 / 3 / 5 mm: stops |",
        "|---|---|---|---|",
    ]
    for name, s in result["summary"].items():
        lo, hi = s["new_sittings_peak_force_n"]
        shifted = " / ".join(str(v) for v in s["shifted_stops"].values())
        lines.append(f"| {name} | {s['new_sittings_stops']} / {s['new_sittings_replays']} | {lo:.1f}–{hi:.1f} | {shifted} |")
    return "\n".join(lines)


COLUMNS = [
    "peg mount",
    "demonstration replayed in 6 new sittings at 1x, 3x, 10x: stops / replays",
    "peak force N",
    "demonstration's sitting, shifted 0 / 1 / 2 / 3 / 5 mm: stops (1x, 3x)",
]
MOUNT_LABELS = {"mount": "20 kN/m at the tip (the mount's lateral give)", "rigid": "rigid"}


def results_file(result: dict, command: str) -> dict:
    from tools.bench.provenance import provenance

    rows = []
    for name, s in result["summary"].items():
        lo, hi = s["new_sittings_peak_force_n"]
        shifted = " / ".join(str(v) for v in s["shifted_stops"].values())
        rows.append(
            [
                MOUNT_LABELS.get(name, name),
                f"{s['new_sittings_stops']} / {s['new_sittings_replays']}",
                f"{lo:.1f}–{hi:.1f}",
                shifted,
            ]
        )
    return {**provenance(command), "tables": {"peg-plant": {"columns": COLUMNS, "rows": rows}}, "replays": result["rows"]}
