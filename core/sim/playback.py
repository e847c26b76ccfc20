"""In-process playback on the simulated arm, through the follower's one control tick.

`SimFollower` is a simulated arm with its `FollowerController` (core/follower.py): the same gate,
filter, force limit and FDCC as the follower actor, stepped in lockstep, with the solver settings
and F/T filter of the arm's rig profile. References arrive at 50 Hz and are held for the tick's 10
control steps (zero-order hold, as a ROS target-frame topic feeds FZI's controller). The measured
pose of sample k is the end-of-tick state of tick k, as the scheduler measures it through the actors.

As an executor of `core.refine`, it puts each refinement run in its own sensor session
(`label()`, `core.refine.sensor_session`), as the scheduler does through the actors.
"""

from __future__ import annotations

from core.fdcc import FdccGains
from core.follower import Execution, controller_for, execute, start_playback
from core.refine import SessionClock, replay_of, sensor_session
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
        self.session: int | None = None  # the sensor session of the next playbacks (None: the current)
        self.replay = 0  # the noise realisation of the next playbacks (core.refine.replay_of)
        self.clock = SessionClock(arm.profile.ft.reset_duration_s)

    def label(self, method: str, speed: int, iteration: int) -> None:
        """core.refine's hook before each playback: the run's sensor session and noise realisation."""
        self.session = sensor_session(method, speed, iteration)
        self.replay = replay_of(method, iteration)

    def start_at(self, reference: PoseTrajectory, session: int | None = None, replay: int = 0) -> None:
        """The scene reset of a playback of `reference` (in `session`, else the labelled one, else
        the current one; at the session's time by this follower's clock; `replay` > 0: a fresh noise
        realisation), without playing it."""
        s = self.session if session is None else session
        s = (self.arm.session or 0) if s is None else s
        t = self.clock.start(s, reference.duration_s, reference.digest(), replay)
        start_playback(self.controller, reference, session=s, session_time_s=t, replay=replay)

    def execute(
        self, reference: PoseTrajectory, start: bool = True, session: int | None = None, replay: int | None = None
    ) -> Execution:
        """Play `reference` (from a scene reset at its first pose, unless `start` is False)."""
        if start:
            self.start_at(reference, session, self.replay if replay is None else replay)
        return execute(self.controller, reference, start=False)

    __call__ = execute
