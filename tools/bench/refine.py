"""`hasten bench refine`: one full I2RLC schedule (speeds 2..10, I = 3) against the simulated time it
executes, and the cost of DTW between two 3,000-sample trajectories. Medians over repeats.

The schedule runs in-process on the simulator (the scheduler actor over Zenoh is not built yet).
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from core.metrics import dtw
from core.refine import Demonstration, SessionClock, i2rlc
from core.sim.demos import demo_reference
from core.sim.env import SimArm
from core.sim.playback import SimFollower
from core.sim.profile import IDEAL
from core.sim.scenes import build_scene


def bench_refine(task: str = "flat-erase", repeats: int = 3) -> dict:
    scene = build_scene(task)
    follower = SimFollower(SimArm(scene, IDEAL))  # the ideal plant: the cost of the schedule itself
    ref = demo_reference(scene)
    demo = Demonstration(reference=ref, measured=follower.execute(ref).measured)
    walls, sim_s = [], 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        clock = SessionClock(follower.arm.profile.ft.reset_duration_s)
        its = list(i2rlc(follower.execute, demo, 10, 3, 0.4, clock=clock))
        walls.append(time.perf_counter() - t0)
        sim_s = sum(it.reference.duration_s for it in its)
    rng = np.random.default_rng(0)
    a = np.cumsum(rng.normal(scale=1e-3, size=(3000, 3)), axis=0)
    b = a + rng.normal(scale=5e-4, size=(3000, 3))
    dtw_ms = []
    for _ in range(max(repeats, 3)):
        t0 = time.perf_counter()
        dtw(a, b)
        dtw_ms.append((time.perf_counter() - t0) * 1000)
    wall = statistics.median(walls)
    return {
        "schedule_wall_s": round(wall, 3),
        "schedule_sim_s": round(sim_s, 3),
        "realtime_factor": round(sim_s / wall, 2),
        "dtw_3000_ms": round(statistics.median(dtw_ms), 2),
    }
