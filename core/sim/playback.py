"""In-process playback on the simulated arm, through the follower's one control tick.

`SimFollower` is a simulated arm with its `FollowerController` (core/follower.py): the same gate,
filter, force limit and FDCC as the follower actor, stepped in lockstep, with the solver settings
and F/T filter of the arm's rig profile. References arrive at 50 Hz and are held for the tick's 10
control steps (zero-order hold, as a ROS target-frame topic feeds FZI's controller). The measured
pose of sample k is the end-of-tick state of tick k, as the scheduler measures it through the actors.

As an executor of `core.refine` (`execute(reference, playback)`), it starts each playback in the
sitting, noise realisation and sitting time its `core.refine.Playback` names, as the scheduler
does through the actors.
"""

from __future__ import annotations

from core.fdcc import FdccGains
from core.follower import Execution, controller_for, execute, start_playback
from core.refine import Playback, SessionClock
from core.safety import SafetyLimits
from core.se3 import PoseTrajectory
from core.sim.env import SimArm
from core.sim.plant import power_on_q


class SimFollower:
    """The simulated arm with its control tick, ready to execute references."""

    def __init__(self, arm: SimArm, gains: FdccGains | None = None, limits: SafetyLimits | None = None) -> None:
        """An arm never reset is powered on as the follower actor's is (`power_on_q`, session 0)."""
        self.arm = arm
        if arm.session is None:
            arm.reset(power_on_q(arm.scene))
        self.controller = controller_for(arm, limits or SafetyLimits(), gains=gains)
        self.clock = SessionClock(arm.profile.ft.reset_duration_s)  # of the ad-hoc runs (no Playback)

    def start_at(self, reference: PoseTrajectory, playback: Playback | None = None, session: int | None = None) -> None:
        """The scene reset of `playback` of `reference` (its sitting, noise realisation and sitting
        time), without playing it. No `playback`: an ad-hoc run (a bench, a study) in `session` (None:
        the arm's current one) at this follower's own clock, the reference's own noise."""
        if playback is not None:
            start_playback(
                self.controller,
                reference,
                session=playback.session,
                session_time_s=playback.session_time_s,
                replay=playback.replay,
            )
            return
        s = (self.arm.session or 0) if session is None else session
        t = self.clock.start(s, reference.duration_s, reference.digest())
        start_playback(self.controller, reference, session=s, session_time_s=t)

    def execute(
        self, reference: PoseTrajectory, playback: Playback | None = None, start: bool = True, session: int | None = None
    ) -> Execution:
        """Play `reference` (from a scene reset at its first pose, unless `start` is False)."""
        if start:
            self.start_at(reference, playback, session)
        return execute(self.controller, reference, start=False)

    __call__ = execute
