"""`hasten bench sim`: control steps per second of MuJoCo alone and of MuJoCo + FDCC + sensing.

Both loops run the same scene through the same motion, side by side in one process: first the
demonstration is executed once through FDCC and its joint commands recorded; "MuJoCo alone"
replays those commands (set ctrl, one 2 ms physics step per tick), "FDCC" runs the follower's
control tick (core/follower.py: read F/T, filter, force limit, gate, FDCC update, command, step).
Medians over repeats.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from core.sim.demos import demo_reference
from core.sim.env import PHYSICS_STEPS_PER_CONTROL, SimArm
from core.sim.playback import SimFollower
from core.sim.scenes import TASKS, build_scene
from core.timing import CONTROL_DT

TICKS = 4000  # 8 s of the demonstration: approach and contact


def _bench_scene(task: str, repeats: int) -> dict:
    scene = build_scene(task)
    arm = SimArm(scene)
    follower = SimFollower(arm)
    reference = demo_reference(scene)
    controller = follower.controller
    n_ref = TICKS // controller.steps_per_tick

    def fdcc_loop() -> tuple[float, np.ndarray]:
        follower.start_at(reference)
        cmds = []
        record = lambda: cmds.append(controller.q_cmd)  # noqa: E731
        t0 = time.perf_counter()
        for k in range(n_ref):
            controller.run_tick(k, reference.positions[k], reference.rotations[k], on_step=record)
        return time.perf_counter() - t0, np.array(cmds)

    def mujoco_loop(cmds: np.ndarray) -> float:
        follower.start_at(reference)
        import mujoco

        model, data = arm.model, arm.data
        t0 = time.perf_counter()
        for q_cmd in cmds:
            data.ctrl[:6] = q_cmd
            for _ in range(PHYSICS_STEPS_PER_CONTROL):
                mujoco.mj_step(model, data)
        return time.perf_counter() - t0

    fdcc_times, mj_times = [], []
    for _ in range(repeats):
        t, cmds = fdcc_loop()
        fdcc_times.append(t)
        mj_times.append(mujoco_loop(cmds))
    render_ms = []
    for _ in range(max(repeats, 5)):
        t0 = time.perf_counter()
        arm.render("front")
        render_ms.append((time.perf_counter() - t0) * 1000)
    arm.close()
    mj_rate = TICKS / statistics.median(mj_times)
    fdcc_rate = TICKS / statistics.median(fdcc_times)
    return {
        "mujoco_steps_per_s": round(mj_rate, 1),
        "fdcc_steps_per_s": round(fdcc_rate, 1),
        "fdcc_over_mujoco": round(mj_rate / fdcc_rate, 3),
        "realtime_factor": round(fdcc_rate * CONTROL_DT, 2),
        "render_ms": round(statistics.median(render_ms[1:]), 2),  # first frame includes GL setup
    }


def bench_sim(repeats: int = 5) -> dict:
    return {"scenes": {task: _bench_scene(task, repeats) for task in TASKS}}


def print_table(result: dict) -> None:
    print(f"{'scene':<14}{'mujoco steps/s':>16}{'fdcc steps/s':>14}{'ratio':>8}{'x realtime':>12}{'render ms':>11}")
    for task, r in result["scenes"].items():
        print(
            f"{task:<14}{r['mujoco_steps_per_s']:>16.0f}{r['fdcc_steps_per_s']:>14.0f}"
            f"{r['fdcc_over_mujoco']:>8.2f}{r['realtime_factor']:>12.1f}{r['render_ms']:>11.1f}"
        )
    print("control step = 2 ms (one 2 ms physics step); fdcc = F/T read + filter + FDCC + command + step")
