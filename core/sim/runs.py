"""One `hasten sim` run: a task's demonstration played n-fold faster through FDCC, measured."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.follower import Execution
from core.metrics import dtw, rms_force
from core.safety import SafetyLimits
from core.sim.demos import demo_reference
from core.sim.env import INSERTED_MIN_DEPTH_M, FtNoise, SimArm
from core.sim.ink import erased_fraction_from_images
from core.sim.playback import SimFollower
from core.sim.scenes import build_scene


@dataclass
class SimRun:
    report: dict
    execution: Execution
    final_image: np.ndarray | None = None


def run_speed(
    task: str,
    speed: int,
    offset: tuple[float, float] = (0.0, 0.0),
    force_limit_n: float = SafetyLimits.force_limit_n,
    noise: FtNoise | None = None,
    render: bool = False,
    measure_images: bool = True,
) -> SimRun:
    """Play the demonstration downsampled `speed`-fold and report tracking, force and outcome.

    The desired path is the demonstration's measured 1x TCP path downsampled the same way (the
    paper's tau_hat_n), so the demonstration is executed once at 1x first.
    """
    if speed < 1:
        raise ValueError(f"--speed must be a positive integer, got {speed}")
    scene = build_scene(task, offset)
    arm = SimArm(scene, noise)
    follower = SimFollower(arm, limits=SafetyLimits(force_limit_n=force_limit_n))
    demo = demo_reference(scene)
    demo_exec = follower.execute(demo)
    desired = demo_exec.measured.downsample(speed)
    reference = demo.downsample(speed)
    follower.start_at(reference)
    erasing = scene.ink is not None
    before = arm.render("board_top", show_robot=False) if erasing and measure_images else None
    ex = follower.execute(reference, start=False)
    result = dtw(ex.measured.positions, desired.positions)
    report = {
        "task": task,
        "speed": speed,
        "duration_s": round(reference.duration_s, 3),
        "tracking_dtw_mm": round(result.mean * 1000, 4),
        "rms_force_n": round(rms_force(ex.forces), 4),
        "peak_force_n": round(ex.peak_force_n, 4),
        "protective_stop": ex.protective_stop,
    }
    if erasing:
        if measure_images:
            after = arm.render("board_top", show_robot=False)
            report["erased_fraction"] = round(erased_fraction_from_images(before, after), 4)
        else:
            report["erased_fraction"] = round(scene.ink.erased_fraction, 4)
    else:
        depth = arm.insertion_depth()
        report["inserted"] = bool(depth >= INSERTED_MIN_DEPTH_M)
        report["insertion_depth_mm"] = round(depth * 1000, 3)
    image = arm.render("front") if render else None
    arm.close()
    return SimRun(report=report, execution=ex, final_image=image)
