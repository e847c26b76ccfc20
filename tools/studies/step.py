"""`hasten study step`: the whole rig's free-space step response, per profile.

The peg scene's arm 6 cm above the hole (nothing touches), the reference stepped 10 mm along x at
t = 0 and held, through the follower's control tick (gate, filter, FDCC, servo model, physics).
The step passes the reference gate (its 1 m/s tracked-speed limit makes it a 10 ms ramp). Reports
the 10-90 % rise time, the time to 63 %, the overshoot and the 2 % settling time, from the
TCP position at every control step. Not random: the sensor's noise, bias and drift are off for the measurement.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from core.safety import SafetyLimits
from core.sim.demos import tool_down_rotation
from core.sim.env import FtNoise
from core.sim.plant import arm_for
from core.sim.playback import SimFollower
from core.sim.profile import RigProfile, get_profile
from core.timing import CONTROL_DT

STEP_M = 0.010
HOLD_S = 3.0


def step_response(profile: RigProfile, axis: int = 0, step_m: float = STEP_M, hold_s: float = HOLD_S) -> dict:
    # The dynamics only: no sensor noise, bias or drift (a bias b would shift the end by b / Kc).
    quiet = profile.with_overrides(
        {
            "ft.bias_force_std_n": 0.0,
            "ft.bias_torque_std_nm": 0.0,
            "ft.drift_force_std_n_per_min": 0.0,
            "ft.drift_torque_std_nm_per_min": 0.0,
        }
    )
    arm = arm_for("peg-in-hole", (0.0, 0.0), quiet, FtNoise(0.0, 0.0))
    follower = SimFollower(arm, limits=SafetyLimits())
    ctl = follower.controller
    p0 = arm.scene.center + np.array([0.0, 0.0, 0.06])
    pose = pin.SE3(tool_down_rotation(), p0)
    ctl.reset_scene(pose, 0, 0.0, session=0)
    for tick in range(25):  # the stream's first reference (glided to), held: at rest there
        ctl.run_tick(tick, p0, pose.rotation)
    p0 = ctl.pose.translation.copy()
    target = p0.copy()
    target[axis] += step_m
    xs = []
    tick = 25
    for _ in range(int(hold_s * 50)):
        ctl.run_tick(tick, target, pose.rotation, on_step=lambda: xs.append(ctl.pose.translation[axis]))
        tick += 1
    x = (np.array(xs) - p0[axis]) / step_m
    t = (np.arange(len(x)) + 1) * CONTROL_DT

    def first(level: float) -> float | None:
        idx = np.nonzero(x >= level)[0]
        return float(t[idx[0]]) if len(idx) else None

    t10, t63, t90 = first(0.1), first(0.632), first(0.9)
    outside = np.nonzero(np.abs(x - 1.0) > 0.02)[0]
    settle = float(t[outside[-1]]) if len(outside) and outside[-1] + 1 < len(t) else None
    arm.close()
    return {
        "profile": profile.name,
        "rise_10_90_s": None if t10 is None or t90 is None else round(t90 - t10, 4),
        "t63_s": None if t63 is None else round(t63, 4),
        "overshoot_pct": round(max(0.0, float(x.max()) - 1.0) * 100, 1),
        "settling_2pct_s": None if settle is None else round(settle, 3),
        "final_fraction": round(float(x[-1]), 4),
    }


def bench_step(profiles: list[str] | None = None) -> dict:
    variants = {
        "ideal": get_profile("ideal"),
        "rig": get_profile("rig"),
        "rig, solver.iterations=1": get_profile("rig", {"solver.iterations": 1}),
        "rig, solver.iterations=3": get_profile("rig", {"solver.iterations": 3}),
        "rig, no servo lag": get_profile("rig", {"servo.lag_s": 0.0}),
        "rig, ft.filter=omron": get_profile("rig", {"ft.filter": "omron"}),
    }
    if profiles:
        variants = {k: v for k, v in variants.items() if k in profiles}
    return {name: step_response(p) for name, p in variants.items()}


def print_table(result: dict) -> None:
    print(f"free-space step of {STEP_M * 1000:.0f} mm along x, whole rig (control tick + servo model + physics)")
    print(f"{'profile':<28} {'rise 10-90 s':>12} {'t63 s':>7} {'overshoot %':>11} {'settle 2% s':>11} {'final':>6}")
    for name, r in result.items():
        cells = [r["rise_10_90_s"], r["t63_s"], r["overshoot_pct"], r["settling_2pct_s"], r["final_fraction"]]
        print(f"{name:<28} " + " ".join(f"{('-' if c is None else c)!s:>11}" for c in cells))


# The results file's names of the variants (docs/simulated-rig.md).
VARIANT_LABELS = {
    "ideal": "`ideal` (1 iteration, ideal servos)",
    "rig": "**`rig`** (10 iterations, 4 ms + 30 ms servo, flange mass, commanded first pose)",
    "rig, solver.iterations=1": "rig, 1 iteration",
    "rig, solver.iterations=3": "rig, 3 iterations",
    "rig, no servo lag": "rig, no servo lag",
    "rig, ft.filter=omron": "rig, OMRON's filter as it runs",
}
COLUMNS = ["variant", "rise 10–90 % s", "t63 s", "overshoot %", "settles (2 %) s", "at 3 s"]


def results_file(result: dict, command: str) -> dict:
    from tools.bench.provenance import provenance

    def cell(value: float | None, digits: int) -> str:
        return "–" if value is None else f"{value:.{digits}f}"

    rows = [
        [
            VARIANT_LABELS.get(name, name),
            cell(r["rise_10_90_s"], 3),
            cell(r["t63_s"], 3),
            cell(r["overshoot_pct"], 1),
            cell(r["settling_2pct_s"], 3),
            cell(r["final_fraction"], 3),
        ]
        for name, r in result.items()
    ]
    return {**provenance(command), "tables": {"step": {"columns": COLUMNS, "rows": rows}}}
