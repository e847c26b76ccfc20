"""`python -m tools.studies.peg_wedge`: what a sideways reference does to a peg in its hole, without
any refinement method. The task bound's guided part (core/refine/settings.py TASK_BOUND_SHAPES) is set
from it.

Each demonstration (operator and plant seed d) is played at its own reference, the part of it in the
hole (the reference's last HOLE_DEPTH_M + 20 mm of descent, as the bound reads it) offset sideways by
0-18 mm, ramped in and out over 50 ms. Per offset: the largest force in the hole, its median, and
whether the 50 N protective stop tripped. Inside a hole with 1 mm of radial clearance a sideways
reference cannot move the peg; it presses it into the wall, and past some offset it wedges it.
"""

from __future__ import annotations

import argparse

import numpy as np

from core.refine.sessions import Playback
from core.refine.settings import task_bound
from core.se3 import PoseTrajectory

OFFSETS_MM = (0, 2, 5, 8, 10, 12, 15, 18)


def offset_in_hole(reference: PoseTrajectory, offset_m: float, depth_m: float) -> tuple[PoseTrajectory, np.ndarray]:
    """`reference` moved `offset_m` along +y where it is within `depth_m` of its lowest point, ramped
    over 50 ms either side; and that part's mask."""
    z = reference.positions[:, 2]
    guided = z < z.min() + depth_m
    idx = np.flatnonzero(guided)
    ramp_n = max(1, int(0.05 * reference.rate_hz))
    t = np.arange(len(z))
    ramp = np.clip(np.minimum((t - idx[0]) / ramp_n, 1 + (idx[-1] - t) / ramp_n), 0.0, 1.0)
    pos = reference.positions.copy()
    pos[:, 1] += ramp * offset_m
    return PoseTrajectory(pos, reference.rotations.copy(), reference.rate_hz), guided


def wedge_rows(demos: list[int], speeds: list[float], offsets_mm: tuple[float, ...] = OFFSETS_MM) -> list[dict]:
    from tools.studies.methods import demonstration_on_plant  # the simulator, loaded when run

    depth = task_bound("peg-in-hole").guided_depth_m
    rows = []
    for d in demos:
        follower, demo, _, _ = demonstration_on_plant("peg-in-hole", d)
        for n in speeds:
            _, first = demo.at_speed(n)
            for mm in offsets_mm:
                ref, guided = offset_in_hole(first, mm * 1e-3, depth)
                ex = follower(ref, Playback("peg-wedge", n, 1, session=0))
                f = np.linalg.norm(np.asarray(ex.forces), axis=1)
                inside = f[guided[: len(f)]]
                rows.append(
                    {
                        "demo": d,
                        "speed": n,
                        "offset_mm": mm,
                        "max_force_n": round(float(inside.max()), 1),
                        "median_force_n": round(float(np.median(inside)), 1),
                        "stop": bool(ex.protective_stop),
                    }
                )
                print(
                    f"demo {d} {n:g}x offset {mm:>4g} mm: largest force in the hole {rows[-1]['max_force_n']:6.1f} N,"
                    f" median {rows[-1]['median_force_n']:5.1f} N{', protective stop' if ex.protective_stop else ''}",
                    flush=True,
                )
    return rows


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m tools.studies.peg_wedge", description=__doc__.split("\n\n")[0])
    ap.add_argument("--demos", default="0,7,10,11,12", help="demonstrations (operator and plant seeds)")
    ap.add_argument("--speeds", default="2,15")
    args = ap.parse_args(argv)
    wedge_rows([int(x) for x in args.demos.split(",")], [float(x) for x in args.speeds.split(",")])


if __name__ == "__main__":
    main()
