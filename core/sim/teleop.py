"""The simulated person's eyes: teleoperating, they correct slow offsets they see.

A person demonstrating through the leader watches the tool: where the follower's eraser sits beside
the line, or the peg beside the hole, they move the leader until it is where they want it. They do
this slowly (visual correction of a steady offset, well below the bandwidth of arm motion) and only
across the surface (x, y): the press depth they feel, not see. So a sensor bias that shifts the
follower during the demonstration is compensated in the demonstration's reference, as it is on the
real rig, and the demonstration succeeds; a later session with another bias does not have it.

`VisualCorrection` is used tick by tick by the leader actor (on the follower's reported position)
and by `record_demonstration` in-process, so both record the same kind of demonstration.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from core.follower import Execution, FollowerController, start_playback, wire_rotation
from core.messages import STOPPED_STATUS
from core.se3 import PoseTrajectory
from core.timing import REFERENCE_RATE_HZ


@dataclass(frozen=True)
class VisualCorrectionParams:
    bandwidth_hz: float = 0.3  # a person's visual correction of a steady offset: a few seconds
    max_correction_m: float = 0.015  # a person corrects what they see beside the line, not a collision
    axes: tuple[float, float, float] = (1.0, 1.0, 0.0)  # across the surface only; depth is felt


class VisualCorrection:
    def __init__(self, params: VisualCorrectionParams | None = None, rate_hz: float = REFERENCE_RATE_HZ) -> None:
        self.params = params or VisualCorrectionParams()
        self._alpha = 1.0 - math.exp(-2 * math.pi * self.params.bandwidth_hz / rate_hz)
        self._axes = np.asarray(self.params.axes, float)
        self.offset = np.zeros(3)

    def reset(self) -> None:
        self.offset = np.zeros(3)

    def update(self, intended: np.ndarray, follower_position: np.ndarray | None) -> np.ndarray:
        """The offset to add to the next reference, given where the person wants the tool and where
        they see it (None: not seen yet)."""
        if follower_position is not None:
            err = (np.asarray(intended, float) - np.asarray(follower_position, float)) * self._axes
            self.offset = self.offset + self._alpha * err
            norm = float(np.linalg.norm(self.offset))
            if norm > self.params.max_correction_m:
                self.offset *= self.params.max_correction_m / norm
        return self.offset


def record_demonstration(
    controller: FollowerController, intended: PoseTrajectory, session: int, correction: VisualCorrection | None = None
) -> tuple[PoseTrajectory, Execution]:
    """In-process teleoperation: the person's intended path, corrected by what they see, played tick
    by tick. Returns the reference actually sent (the demonstration's reference, as the leader's
    joints give it) and the execution (its measured path)."""
    correction = correction or VisualCorrection()
    start_playback(controller, intended, session=session)
    tick = controller.step_index // controller.steps_per_tick
    sent = np.empty_like(intended.positions)
    states = []
    seen = None
    for k in range(len(intended)):
        p = intended.positions[k] + correction.update(intended.positions[k - 1] if k else intended.positions[0], seen)
        sent[k] = p
        controller.run_tick(tick + k, p, wire_rotation(intended.rotations[k]))
        s = controller.state()
        states.append(s)
        seen = s.position
        if s.status in STOPPED_STATUS:
            break
    outcome = controller.arm.outcome() if hasattr(controller.arm, "outcome") else None
    ex = Execution.from_tick_states(states, intended.rate_hz, outcome)
    return PoseTrajectory(sent[: len(states)], intended.rotations[: len(states)].copy(), intended.rate_hz), ex


def demonstrate(follower, profile, demo_index: int = 0) -> tuple[PoseTrajectory, Execution]:
    """The demonstration of the follower's task on `profile`, in the demonstration's sensor session:
    the scripted path played open loop (ideal), or a simulated person's, corrected by eye (rig);
    `demo_index` picks one of the person's demonstrations. `follower`: a `core.sim.playback.SimFollower`."""
    from core.refine import DEMO_SESSION
    from core.sim.demos import demo_reference
    from core.sim.plant import operator_for

    intended = demo_reference(follower.arm.scene, operator_for(profile, demo_index))
    if profile.operator.model == "scripted":
        return intended, follower.execute(intended, session=DEMO_SESSION)
    return record_demonstration(follower.controller, intended, DEMO_SESSION)
