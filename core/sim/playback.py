"""In-process playback on the simulated arm, through the follower's one control tick.

`SimFollower` is a simulated arm with its `FollowerController` (core/follower.py): the same gate,
filter, force limit and FDCC as the follower actor, stepped in lockstep. References arrive at 50 Hz
and are held for the tick's 10 control steps (zero-order hold, as a ROS target-frame topic feeds
FZI's controller). The measured pose of sample k is the end-of-tick state of tick k, as the
scheduler measures it through the actors.
"""

from __future__ import annotations

from core.fdcc import FdccGains
from core.follower import Execution, FollowerController, execute, start_playback
from core.safety import SafetyLimits
from core.se3 import PoseTrajectory
from core.sim.env import SimArm


class SimFollower:
    """The simulated arm with its control tick, ready to execute references."""

    def __init__(self, arm: SimArm, gains: FdccGains | None = None, limits: SafetyLimits | None = None) -> None:
        self.arm = arm
        self.controller = FollowerController(arm, arm.scene.tcp_offset, limits or SafetyLimits(), 0.0, gains=gains)

    def start_at(self, reference: PoseTrajectory) -> None:
        """The scene reset of a playback of `reference`, without playing it."""
        start_playback(self.controller, reference)

    def execute(self, reference: PoseTrajectory, start: bool = True) -> Execution:
        """Play `reference` (from a scene reset at its first pose, unless `start` is False)."""
        return execute(self.controller, reference, start=start)

    __call__ = execute
