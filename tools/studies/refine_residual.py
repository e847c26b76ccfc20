"""Where IRLC's remaining tracking error sits: per-axis pointwise error after each iteration, and the
error and contact force along the final execution next to the demonstration's force.

    python -m tools.studies.refine_residual --task flat-erase --speed 10 --iters 27 [--noise 0]

It shows why I2RLC and IRLC end on the same floor in the simulator (docs/refinement.md).
"""

from __future__ import annotations

import argparse

import numpy as np

from core.refine import Demonstration, SessionClock, irlc
from core.sim.demos import demo_reference
from core.sim.env import FtNoise, SimArm
from core.sim.playback import SimFollower
from core.sim.profile import IDEAL
from core.sim.scenes import TASKS, build_scene


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", choices=TASKS, default="flat-erase")
    ap.add_argument("--speed", type=int, default=10)
    ap.add_argument("--iters", type=int, default=27)
    ap.add_argument("--gain", type=float, default=0.4)
    ap.add_argument("--noise", type=float, default=1.0, help="F/T force noise std, N (torque: 5 %% of it)")
    ap.add_argument("--every", type=int, default=5, help="print every N-th sample of the final execution")
    args = ap.parse_args()

    scene = build_scene(args.task)
    follower = SimFollower(SimArm(scene, IDEAL, FtNoise(args.noise, 0.05 * args.noise)))
    ref = demo_reference(scene)
    demo_run = follower.execute(ref)
    demo = Demonstration(ref, demo_run.measured)
    desired, _ = demo.at_speed(args.speed)
    demo_force = np.linalg.norm(demo_run.forces, axis=1)[args.speed - 1 :: args.speed][: len(desired)]
    last = None
    clock = SessionClock(follower.arm.profile.ft.reset_duration_s)
    for it in irlc(follower.execute, demo, args.speed, args.iters, args.gain, clock=clock):
        err_mm = (it.measured.positions - desired.positions[: len(it.measured)]) * 1000
        rms = np.sqrt((err_mm**2).mean(axis=0))
        xyz = " / ".join(f"{v:.2f}" for v in rms)
        print(f"iteration {it.iteration:>2}: DTW {it.dtw_mm:6.3f} mm, pointwise RMS x/y/z {xyz} mm")
        last = (it, err_mm)
    it, err_mm = last
    force = np.linalg.norm(it.forces, axis=1)
    print("\nfinal execution: sample, error x/y/z [mm], contact force [N], the demonstration's force there [N]")
    for k in range(0, len(err_mm), args.every):
        e = err_mm[k]
        print(f"{k:>4}  {e[0]:6.2f} {e[1]:6.2f} {e[2]:6.2f}   {force[k]:5.1f}   {demo_force[k]:5.1f}")


if __name__ == "__main__":
    main()
