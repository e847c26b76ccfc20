"""`hasten sim`: a task's demonstration played n-fold faster through FDCC, measured.

The demonstration is executed once at 1x in its own sensor session (its measured path is the
desired tau_hat); the playbacks at each speed run in the playback session (core.refine). On the
rig profile the demonstration is a simulated person's (seeded), the plant's draws seeded too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.follower import Execution
from core.metrics import dtw, rms_force
from core.refine import sensor_session
from core.safety import SafetyLimits
from core.sim.env import INSERTED_MIN_DEPTH_M, FtNoise
from core.sim.ink import erased_fraction_from_images
from core.sim.plant import arm_for
from core.sim.playback import SimFollower
from core.sim.profile import RigProfile, get_profile
from core.sim.teleop import demonstrate


@dataclass
class SimRun:
    report: dict
    execution: Execution
    final_image: np.ndarray | None = None


def run_speeds(
    task: str,
    speeds: list[float],
    offset: tuple[float, float] = (0.0, 0.0),
    profile: RigProfile | str | None = None,
    force_limit_n: float = SafetyLimits.force_limit_n,
    noise: FtNoise | None = None,
    render: bool = False,
    measure_images: bool = True,
) -> list[SimRun]:
    """The demonstration at 1x, then playback of it downsampled `speed`-fold for each speed (1
    included: the demonstration's own reference played again, in the playback session)."""
    if not speeds or min(speeds) < 1:
        raise ValueError(f"speeds must be >= 1, got {speeds}")
    profile = get_profile(profile)
    arm = arm_for(task, offset, profile, noise)
    scene = arm.scene
    follower = SimFollower(arm, limits=SafetyLimits(force_limit_n=force_limit_n))
    demo, demo_exec = demonstrate(follower, profile)
    erasing = scene.ink is not None
    runs = []
    for speed in speeds:
        desired = demo_exec.measured.at_speed(speed)
        reference = demo.at_speed(speed)
        follower.start_at(reference, session=sensor_session("playback", speed))
        before = arm.render("board_top", show_robot=False) if erasing and measure_images else None
        ex = follower.execute(reference, start=False)
        result = dtw(ex.measured.positions, desired.positions)
        report = {
            "task": task,
            "speed": speed,
            "profile": profile.name,
            "duration_s": round(reference.duration_s, 3),
            "tracking_dtw_mm": round(result.mean * 1000, 4),
            "rms_force_n": round(rms_force(ex.forces), 4),
            "peak_force_n": round(ex.peak_force_n, 4),
            "protective_stop": ex.protective_stop,
        }
        if erasing:
            report["demo_erased_fraction"] = round(demo_exec.outcome["erased_fraction"], 4)
            if measure_images:
                after = arm.render("board_top", show_robot=False)
                report["erased_fraction"] = round(erased_fraction_from_images(before, after), 4)
            else:
                report["erased_fraction"] = round(scene.ink.erased_fraction, 4)
        else:
            report["demo_inserted"] = bool(demo_exec.outcome["inserted"])
            depth = arm.insertion_depth()
            report["inserted"] = bool(depth >= INSERTED_MIN_DEPTH_M)
            report["insertion_depth_mm"] = round(depth * 1000, 3)
        image = arm.render("front") if render else None
        runs.append(SimRun(report=report, execution=ex, final_image=image))
    arm.close()
    return runs


def run_speed(task: str, speed: int, offset: tuple[float, float] = (0.0, 0.0), **kwargs) -> SimRun:
    """One speed (`run_speeds` with one)."""
    if speed < 1:
        raise ValueError(f"--speed must be a positive integer, got {speed}")
    return run_speeds(task, [speed], offset, **kwargs)[0]
