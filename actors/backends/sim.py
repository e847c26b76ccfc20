"""The simulated follower's arm: the rig's task scene on the config's plant (its profile and every
override in [rig.plant]), powered on where an in-process follower starts (`SimFollower`)."""

from __future__ import annotations

from core.config import RigConfig
from core.sim.env import SimArm
from core.sim.plant import arm_for, power_on_q


def open_sim_arm(rig: RigConfig) -> SimArm:
    """The arm a sim follower actor drives: every plant parameter from `rig.rig_profile()`, none from elsewhere."""
    arm = arm_for(rig.task, rig.offset, rig.rig_profile())
    arm.reset(power_on_q(arm.scene))
    return arm
