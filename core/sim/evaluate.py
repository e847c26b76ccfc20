"""Policy evaluation in the simulator, like the paper's §IV-D.

Each rollout: the scene reset, the arm settled at the evaluation's start pose, then per 50 Hz tick
the policy sees the end-of-tick observation (front camera, TCP pose, filtered wrench) and its runner
(temporal ensembling by default) gives the next reference, which goes through the same follower
control tick as on the rig (`core/follower.py`: reference gate with its speed limits, FDCC,
protective stop) for 10 control steps.

peg-in-hole: the hole stays where it was demonstrated; a position offset moves the arm's start
(the paper's "initial positions", 3 cm either side, unseen in training). Success = the peg tip at
least 20 mm into the hole at the end and no protective stop; its time = the first tick it got there.
flat-erase: a position offset moves the board and its line (the paper's line patterns); the arm
starts hovering over the start of that line; the result is the erased-area rate from images.
Rollouts differ by their F/T noise and a small start jitter (uniform +-2 mm in x and y).
A rollout lasts as long as the training episodes plus a margin (the caller's `ticks`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from core.act.policy import Observation, PolicyRunner
from core.follower import controller_for, start_playback, wire_rotation
from core.metrics import dtw, rms_force
from core.refine import sensor_session
from core.robot import HOME_Q, Kinematics
from core.safety import SafetyLimits
from core.sim.demos import demo_reference
from core.sim.env import INSERTED_MIN_DEPTH_M
from core.sim.ink import erased_fraction_from_images
from core.sim.plant import arm_for, operator_for
from core.sim.profile import RigProfile, get_profile
from core.timing import ticks_to_s

START_JITTER_M = 0.002

# The paper's seven line patterns (three seen in training, four unseen), as board offsets along y.
ERASE_PATTERNS = {1: -0.045, 2: -0.03, 3: -0.015, 4: 0.0, 5: 0.015, 6: 0.03, 7: 0.045}
ERASE_SEEN = (2, 4, 6)


@dataclass
class RolloutResult:
    success: bool | None
    rms_force_n: float
    duration_s: float | None  # peg: time to insertion; erasing: the rollout's length
    erased_fraction: float | None
    protective_stop: bool
    insertion_depth_mm: float | None
    path_dtw_xy_mm: float | None = None  # erasing: executed XY path against the line's demonstration
    rms_force_episode_n: float | None = None  # over the first `episode_ticks` (the training episodes' length)


def run_policy_rollout(
    runner: PolicyRunner,
    task: str,
    scene_offset: tuple[float, float],
    start_offset: tuple[float, float],
    ticks: int,
    rollout_seed: int,
    image_camera: str = "front",
    limits: SafetyLimits | None = None,
    episode_ticks: int = 0,
    *,
    profile: RigProfile | str,
) -> RolloutResult:
    """One closed-loop rollout of the policy on the plant of `profile` (its servos, solver, sensor
    session and ink law); each rollout is zeroed in the evaluation's own sensor session, a sitting
    other than the rollouts' its dataset was recorded in."""
    profile = get_profile(profile)
    arm = arm_for(task, scene_offset, profile)
    scene = arm.scene
    rng = np.random.default_rng([rollout_seed, 7])
    demo = demo_reference(scene)
    start = demo.pose(0)
    jitter = rng.uniform(-START_JITTER_M, START_JITTER_M, 2)
    start = pin.SE3(start.rotation, start.translation + np.array([start_offset[0] + jitter[0], start_offset[1] + jitter[1], 0.0]))
    q0 = Kinematics(scene.tcp_offset).ik(start, HOME_Q)
    session = sensor_session("policy", 0)
    arm.reset(q0, noise_run=rollout_seed, session=session)
    controller = controller_for(arm, limits or SafetyLimits())
    # Then reset as every playback is: the arm settled at the start pose under FDCC, as a real
    # arm's move there ends (core/follower.py), not set there out of equilibrium.
    controller.reset_scene(start, rollout_seed, 0.0, session=session)
    h, w = runner.policy.config.image_size
    erasing = scene.ink is not None
    before = arm.render("board_top", show_robot=False) if erasing else None
    runner.reset()
    forces = []
    path = []
    inserted_at = None
    for k in range(ticks):
        pose = controller.pose
        obs = Observation(
            image=arm.render(image_camera, size=(w, h)),
            position=pose.translation.copy(),
            rotation=pose.rotation.copy(),
            wrench=controller.wrench_base.copy(),
        )
        p_ref, r_ref = runner.step(obs)
        controller.run_tick(k, p_ref, r_ref)  # a refused reference: the gate holds, as on the rig
        forces.append(controller.wrench_base[:3].copy())
        path.append(controller.pose.translation.copy())
        if controller.gate.stopped:
            break
        if not erasing and inserted_at is None and arm.insertion_depth() >= INSERTED_MIN_DEPTH_M:
            inserted_at = k + 1
    stop = bool(controller.gate.stopped)
    result = RolloutResult(
        success=None,
        rms_force_n=rms_force(np.array(forces)),
        duration_s=None,
        erased_fraction=None,
        protective_stop=stop,
        insertion_depth_mm=None,
        rms_force_episode_n=rms_force(np.array(forces[:episode_ticks])) if episode_ticks else None,
    )
    if erasing:
        after = arm.render("board_top", show_robot=False)
        result.erased_fraction = erased_fraction_from_images(before, after)
        result.duration_s = ticks_to_s(len(forces))
        # Mean distance per aligned pair between where the pad went and where the line's own
        # demonstration went (XY): finer than the erased rate, which a 40 x 24 mm pad saturates.
        result.path_dtw_xy_mm = dtw(np.array(path)[:, :2], demo.positions[:, :2]).mean * 1000
    else:
        depth = arm.insertion_depth()
        result.insertion_depth_mm = depth * 1000
        result.success = bool(depth >= INSERTED_MIN_DEPTH_M and not stop)
        result.duration_s = ticks_to_s(inserted_at) if inserted_at is not None else None
    arm.close()
    return result


def demo_time_to_insert(profile: RigProfile | str, scene_offset: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float | None]:
    """(duration of the human-speed demonstration, time at which its peg was first 20 mm in), on the
    plant of `profile`: its demonstration (the scripted path, or its simulated person's first) played
    at 1x in the demonstration's sensor session."""
    from core.refine import DEMO_SESSION

    profile = get_profile(profile)
    arm = arm_for("peg-in-hole", scene_offset, profile)
    controller = controller_for(arm)
    ref = demo_reference(arm.scene, operator_for(profile, 0))
    start_playback(controller, ref, session=DEMO_SESSION)
    t_in = None
    for k in range(len(ref)):
        controller.run_tick(k, ref.positions[k], wire_rotation(ref.rotations[k]))
        if arm.insertion_depth() >= INSERTED_MIN_DEPTH_M:
            t_in = ticks_to_s(k + 1)
            break
    arm.close()
    return ref.duration_s, t_in


def demo_duration_s(task: str, profile: RigProfile | str) -> float:
    """How long the task's demonstration on `profile` lasts (the scripted path, or its simulated person's first)."""
    from core.sim.plant import scene_for

    profile = get_profile(profile)
    return demo_reference(scene_for(task, (0.0, 0.0), profile), operator_for(profile, 0)).duration_s


def summarise(task: str, per_position: dict[str, list[RolloutResult]], demo_duration_s: float, demo_time_s: float | None) -> dict:
    """The `hasten eval --json` object."""
    positions = {}
    for key, results in per_position.items():
        f = np.array([r.rms_force_n for r in results])
        entry: dict = {"rollouts": len(results), "rms_force_n": [round(float(f.mean()), 3), round(float(f.std()), 3)]}
        entry["protective_stops"] = sum(r.protective_stop for r in results)
        if all(r.rms_force_episode_n is not None for r in results):
            fe = np.array([r.rms_force_episode_n for r in results])
            entry["rms_force_episode_n"] = [round(float(fe.mean()), 3), round(float(fe.std()), 3)]
        if task == "peg-in-hole":
            ok = [r for r in results if r.success]
            entry["success_rate"] = round(len(ok) / len(results), 3)
            times = [r.duration_s for r in ok if r.duration_s is not None]
            entry["duration_s"] = round(float(np.mean(times)), 3) if times else None
            if times and demo_time_s:
                entry["speedup_vs_demo"] = round(demo_time_s / float(np.mean(times)), 2)
        else:
            e = np.array([r.erased_fraction for r in results])
            entry["erased_fraction"] = [round(float(e.mean()), 4), round(float(e.std()), 4)]
            d = np.array([r.path_dtw_xy_mm for r in results])
            entry["path_dtw_xy_mm"] = [round(float(d.mean()), 3), round(float(d.std()), 3)]
            entry["duration_s"] = round(float(np.mean([r.duration_s for r in results])), 3)
        positions[key] = entry
    out = {"task": task, "demo_duration_s": round(demo_duration_s, 3), "positions": positions}
    if demo_time_s is not None:
        out["demo_time_to_insert_s"] = round(demo_time_s, 3)
    return out
