"""`hasten bench sim`: control steps per second of MuJoCo alone and of the whole control tick, per
scene and rig profile, with the tick's cost broken down.

Both loops run the same scene through the same motion, side by side in one process: first the
demonstration's first 8 s are executed through the follower's control tick (core/follower.py: read
F/T, filter, force limit, gate, FDCC, servo model, physics, ink) and its joint commands recorded;
"MuJoCo alone" replays those commands (set ctrl, one 2 ms physics step per tick). Each rig profile
(`rig`: 10 solver iterations, servo delay and lag, sensor errors, Preston ink; `ideal`: 1 iteration)
is measured in the same run. The breakdown times each part of the rig tick on its own, on the
states the tick went through. Medians over repeats.
"""

from __future__ import annotations

import statistics
import time

import mujoco
import numpy as np

from core.sim.demos import demo_reference
from core.sim.env import PHYSICS_STEPS_PER_CONTROL
from core.sim.plant import arm_for
from core.sim.playback import SimFollower
from core.sim.profile import get_profile
from core.sim.scenes import TASKS
from core.timing import CONTROL_DT

TICKS = 4000  # 8 s of the demonstration: approach and contact
PROFILES = ("rig", "ideal")


def _bench_scene(task: str, profile_name: str, repeats: int) -> dict:
    profile = get_profile(profile_name)
    arm = arm_for(task, (0.0, 0.0), profile)
    follower = SimFollower(arm)
    reference = demo_reference(arm.scene)
    controller = follower.controller
    n_ref = TICKS // controller.steps_per_tick

    def tick_loop() -> tuple[float, np.ndarray]:
        follower.start_at(reference)
        cmds = []
        record = lambda: cmds.append(controller.q_cmd)  # noqa: E731
        t0 = time.perf_counter()
        for k in range(n_ref):
            controller.run_tick(k, reference.positions[k], reference.rotations[k], on_step=record)
        return time.perf_counter() - t0, np.array(cmds)

    def mujoco_loop(cmds: np.ndarray) -> float:
        follower.start_at(reference)
        model, data = arm.model, arm.data
        t0 = time.perf_counter()
        for q_cmd in cmds:
            data.ctrl[:6] = q_cmd
            for _ in range(PHYSICS_STEPS_PER_CONTROL):
                mujoco.mj_step(model, data)
        return time.perf_counter() - t0

    tick_times, mj_times = [], []
    cmds = np.zeros((0, 6))
    for _ in range(repeats):
        t, cmds = tick_loop()
        tick_times.append(t)
        mj_times.append(mujoco_loop(cmds))
    breakdown = _breakdown(follower, reference, cmds, n_ref) if profile_name == "rig" else None
    render_ms = []
    for _ in range(max(repeats, 5)):
        t0 = time.perf_counter()
        arm.render("front")
        render_ms.append((time.perf_counter() - t0) * 1000)
    arm.close()
    mj_rate = TICKS / statistics.median(mj_times)
    tick_rate = TICKS / statistics.median(tick_times)
    out = {
        "mujoco_steps_per_s": round(mj_rate, 1),
        "fdcc_steps_per_s": round(tick_rate, 1),
        "fdcc_over_mujoco": round(mj_rate / tick_rate, 3),
        "realtime_factor": round(tick_rate * CONTROL_DT, 2),
        "render_ms": round(statistics.median(render_ms[1:]), 2),  # first frame includes GL setup
    }
    if breakdown is not None:
        out["breakdown_us"] = breakdown
    return out


def _breakdown(follower: SimFollower, reference, cmds: np.ndarray, n_ref: int) -> dict:
    """Microseconds per control step of each part of the tick, timed separately over the run."""
    ctl, arm = follower.controller, follower.arm
    follower.start_at(reference)
    parts = {"ft_read": 0.0, "ft_filter": 0.0, "fdcc": 0.0, "servo_command": 0.0, "physics_and_ink": 0.0, "gate_and_rest": 0.0}
    steps = 0
    clock = time.perf_counter
    for k in range(n_ref):
        ctl.step_index = k * ctl.steps_per_tick
        ctl.offer(reference.positions[k], reference.rotations[k], ctl.step_index * ctl.dt)
        for _ in range(ctl.steps_per_tick):
            t0 = clock()
            w_raw = arm.wrench()
            t1 = clock()
            w = ctl.filter(w_raw) - ctl.ft_offset
            t2 = clock()
            q = arm.q()
            p_ref, r_ref = ctl.gate.target(ctl.step_index * ctl.dt, ctl.dt, False)
            t3 = clock()
            q_cmd = ctl.fdcc.step(q, p_ref, r_ref, w)
            t4 = clock()
            arm.command(q_cmd)
            t5 = clock()
            arm.step()
            t6 = clock()
            ctl.step_index += 1
            parts["ft_read"] += t1 - t0
            parts["ft_filter"] += t2 - t1
            parts["gate_and_rest"] += t3 - t2
            parts["fdcc"] += t4 - t3
            parts["servo_command"] += t5 - t4
            parts["physics_and_ink"] += t6 - t5
            steps += 1
    return {k: round(v / steps * 1e6, 2) for k, v in parts.items()}


def bench_sim(repeats: int = 5) -> dict:
    return {"scenes": {task: {name: _bench_scene(task, name, repeats) for name in PROFILES} for task in TASKS}}


def print_table(result: dict) -> None:
    print(f"{'scene':<14}{'profile':<8}{'mujoco steps/s':>16}{'tick steps/s':>14}{'ratio':>8}{'x realtime':>12}{'render ms':>11}")
    for task, per in result["scenes"].items():
        for name, r in per.items():
            print(
                f"{task:<14}{name:<8}{r['mujoco_steps_per_s']:>16.0f}{r['fdcc_steps_per_s']:>14.0f}"
                f"{r['fdcc_over_mujoco']:>8.2f}{r['realtime_factor']:>12.1f}{r['render_ms']:>11.1f}"
            )
    print("control step = 2 ms (one 2 ms physics step); tick = F/T read + filter + gate + FDCC + servo + physics + ink")
    print("rig tick, us per control step (each part timed on its own):")
    for task, per in result["scenes"].items():
        b = per["rig"].get("breakdown_us")
        if b:
            print(f"  {task:<14}" + "  ".join(f"{k} {v:.1f}" for k, v in b.items()) + f"  (sum {sum(b.values()):.1f})")
