"""Which playback an execution is (`Playback`): its method, speed and iteration, the sensor session
(sitting) it belongs to, its noise realisation, and the time since the sitting's zeroing
(`SessionClock`). Pure bookkeeping, kept by the producer (the refinement, the rollouts) and read by
every executor (the in-process follower, the scheduler actor), which derives none of it again."""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from core.se3 import PoseTrajectory

# Sensor sessions (core/sim/env.py): one sitting between F/T zeroings each. The demonstration is
# recorded in one, the playback sweep runs in one, each IRLC run (one speed, from scratch) in one,
# the I2RLC run (all its stages, back to back) in one, rollouts in one, a policy's evaluation in
# one more. The simulated sensor draws its bias and drift per session, so what the demonstration's
# sensor got wrong differs from what a refinement's does, and a refinement can learn its own
# session's error but not the demonstration's.
DEMO_SESSION = 0
POLICY_SESSION = 5  # a policy's evaluation: a sitting of its own, not its dataset's rollouts' (3)


class SessionClock:
    """The time since each session's zeroing at the start of each of its playbacks: the playbacks
    before it in the session (their durations) and a reset between each two. Kept by the producer
    and sent with each scene reset, so the sensor's drift of a run is a fact of the run, not of
    the follower process that plays it (a restart, a replay from a checkpoint give the same)."""

    def __init__(self, reset_duration_s: float) -> None:
        self.reset_duration_s = reset_duration_s
        self._elapsed: dict[int, float] = {}
        self._played: dict[tuple[int, str], float] = {}

    def start(self, session: int, duration_s: float, reference: str = "", replay: int = 0) -> float:
        """A playback of `duration_s` (of the reference with digest `reference`) begins in `session`:
        the session's time at its start. A held-out replay (`replay` > 0) of a reference already
        played in the session is put at that playback's time and does not advance the clock: it
        differs from it in the noise alone, not in how far the sensor has drifted since."""
        if replay and (session, reference) in self._played:
            return self._played[(session, reference)]
        t = self._elapsed.get(session, 0.0)
        self._elapsed[session] = t + duration_s + self.reset_duration_s
        if reference and not replay:
            self._played[(session, reference)] = t
        return t

    def playback(self, method: str, speed: float, iteration: int, reference: PoseTrajectory) -> Playback:
        """The playback of `reference` labelled (method, speed, iteration): its session, noise
        realisation, and session time (this clock advanced past it)."""
        session = sensor_session(method, speed, iteration)
        replay = replay_of(method, iteration)
        return Playback(
            method, speed, iteration, session, replay, self.start(session, reference.duration_s, reference.digest(), replay)
        )


@dataclass(frozen=True)
class Playback:
    """Which playback an execution is, as `execute(reference, playback)` receives it. `method`:
    playback / irlc / i2rlc / lirlc, a held-out replay's with HELDOUT or NEW_SITTING appended, a
    rollout's the method rolled out (the episode's label: method, speed, iteration). `session`:
    the sensor sitting it runs in; `replay`: its noise realisation (`PoseTrajectory.noise_run`; 0:
    the reference's own); `session_time_s`: the time since the sitting's zeroing at its start
    (what the simulated sensor has drifted)."""

    method: str
    speed: float
    iteration: int
    session: int
    replay: int = 0
    session_time_s: float = 0.0


HELDOUT = ":heldout"  # a label's method suffix: a held-out replay of that method's final reference, same sitting
NEW_SITTING = ":new-sitting"  # the same, in a sitting of its own (the sensor zeroed again: a fresh bias)
UNADAPTED = ":unadapted"  # after NEW_SITTING: the final replayed as it is, not adapted to the sitting (the ablation)
CALIBRATION = ":calibration"  # a sitting's calibration hold (core/refine/sittings.py), in the sitting its label names


def replay_of(method: str, iteration: int) -> int:
    """The noise realisation index of a labelled playback (`PoseTrajectory.noise_run`): held-out
    replays are numbered by their iteration, a calibration hold has realisations of its own
    (per label: two sittings' holds at one pose do not share noise), everything else is replay 0."""
    if method.endswith(CALIBRATION):
        return 1000 + 100 * (zlib.crc32(method.encode()) % 1000) + int(iteration)
    return int(iteration) if HELDOUT in method or NEW_SITTING in method else 0


def sensor_session(method: str, speed: int, iteration: int = 0) -> int:
    """The sensor session of a run of `method` at `speed` (see above). A held-out replay continues
    its method's session; a new-sitting replay k has a session of its own, which every method's
    replay k (and that sitting's calibration hold) shares; a calibration sits in its label's sitting."""
    method = method.removesuffix(CALIBRATION)
    if NEW_SITTING in method:
        return 9000 + 10 * int(iteration)
    method = method.removesuffix(HELDOUT)
    fixed = {"teleop": DEMO_SESSION, "demo": DEMO_SESSION, "playback": 1, "i2rlc": 2, "lirlc": 4, "policy": POLICY_SESSION}
    if method in fixed:
        return fixed[method]
    if method == "irlc":  # one sitting per speed
        return 100 + int(speed) if float(speed).is_integer() else 1000 + int(round(100 * float(speed)))
    return 3  # rollouts and anything else: one more sitting
