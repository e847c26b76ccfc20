"""A rig profile made into the simulated follower's parts: scene, arm, power-on pose, operator.

Every path that builds a simulated follower (the follower actor, the UR emulator's robot, `hasten
sim/refine/eval`, the studies and benchmarks) goes through `arm_for`, and its control tick through
`core.follower.controller_for` (the arm's `controller_settings`: the profile's solver, F/T filter and
zeroing), so one profile gives one plant everywhere.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from core.sim.env import FtNoise, SimArm
from core.sim.ink import InkArc
from core.sim.profile import RigProfile
from core.sim.scenes import Scene, build_scene


def scene_for(task: str, offset: tuple[float, float], profile: RigProfile, arc: InkArc | None = None) -> Scene:
    ink = profile.ink
    return build_scene(task, offset, arc=arc, pad_size=(ink.pad_length_m, ink.pad_width_m), line_width=ink.line_width_m)


def arm_for(
    task: str, offset: tuple[float, float], profile: RigProfile, noise: FtNoise | None = None, arc: InkArc | None = None
) -> SimArm:
    return SimArm(scene_for(task, offset, profile, arc), profile, noise)


POWER_ON_HEIGHT_M = 0.06  # a simulated follower starts above the task centre, tool down


def power_on_q(scene: Scene) -> np.ndarray:
    """The joints a simulated follower starts at (the actor and `SimFollower` alike)."""
    from core.robot import HOME_Q, Kinematics
    from core.sim.demos import tool_down_rotation

    start = pin.SE3(tool_down_rotation(), scene.center + np.array([0.0, 0.0, POWER_ON_HEIGHT_M]))
    return Kinematics(scene.tcp_offset).ik(start, HOME_Q)


def operator_for(profile: RigProfile, demo_index: int = 0):
    """The simulated person of the profile (None: the scripted demonstration); `demo_index` picks
    one of their demonstrations (two of one task differ)."""
    if profile.operator.model == "scripted":
        return None
    from core.sim.operator import Operator

    return Operator(seed=profile.operator.seed * 1000 + demo_index)
