"""The rig's one definition of time: control rate, reference rate, steps per tick, lockstep stamps.

The follower's control loop (FDCC, the F/T filter, the simulated arm) runs at `CONTROL_RATE_HZ`;
references (leader joints, scheduler and policy commands) arrive at `REFERENCE_RATE_HZ`, one per
tick, and each tick is `STEPS_PER_TICK` control steps. In lockstep the clock is the producer's tick:
control step s of tick k is s = k * STEPS_PER_TICK + i, stamped s * CONTROL_PERIOD_NS, so a restarted
process continues the same clock. The simulated scene and the Butterworth filter are built for the
control rate: a sim backend or a lockstep rig at another rate is refused by the config.

`CycleTimer` paces every periodic actor loop (the follower's 500 Hz, the 50 Hz producers);
`LoopHealth` says, a window at a time, whether a loop keeps its rate (the follower's status).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

CONTROL_RATE_HZ = 500  # servoJ on the UR5e, FDCC and the F/T filter
REFERENCE_RATE_HZ = 50  # one reference (leader joints, pose command) per tick
STEPS_PER_TICK = CONTROL_RATE_HZ // REFERENCE_RATE_HZ
CONTROL_DT = 1.0 / CONTROL_RATE_HZ  # s
CONTROL_PERIOD_NS = 1_000_000_000 // CONTROL_RATE_HZ
TICK_PERIOD_NS = 1_000_000_000 // REFERENCE_RATE_HZ
# Lockstep: a producer waits this long for the follower's state of the tick it sent (a follower
# stepping a tick takes milliseconds; far longer is a lost follower, not a slow one).
TICK_TIMEOUT_S = 10.0
# Lockstep credit: the most ticks a producer may have in flight to a follower (the follower's
# `lockstep_window` grants at most this; its command queue holds them).
MAX_LOCKSTEP_WINDOW = 32


def step_t_ns(step: int) -> int:
    """Lockstep stamp of control step `step`."""
    return step * CONTROL_PERIOD_NS


def tick_t_ns(tick: int) -> int:
    """Lockstep stamp of reference tick `tick` (its first control step's)."""
    return tick * TICK_PERIOD_NS


def first_step(tick: int) -> int:
    """The first control step of tick `tick`."""
    return tick * STEPS_PER_TICK


def ends_tick(step: int) -> bool:
    """Whether control step `step` is the last of its tick (the end-of-tick state)."""
    return step % STEPS_PER_TICK == STEPS_PER_TICK - 1


def ticks_to_s(ticks: int) -> float:
    return ticks / REFERENCE_RATE_HZ


def steps_per_tick(control_rate_hz: float) -> int:
    """Control steps per reference tick at `control_rate_hz`; ValueError unless a whole number."""
    n = control_rate_hz / REFERENCE_RATE_HZ
    if n < 1 or abs(n - round(n)) > 1e-9:
        raise ValueError(f"a control rate of {control_rate_hz} Hz is not a whole number of steps per {REFERENCE_RATE_HZ} Hz tick")
    return int(round(n))


class CycleTimer:
    """Paces a loop at `rate_hz` on the monotonic clock: `wait()` sleeps until the next period.
    A loop more than a whole period behind does not try to catch up (it would burst): the schedule
    restarts from now and the miss is counted in `resyncs`."""

    def __init__(self, rate_hz: float) -> None:
        if rate_hz <= 0:
            raise ValueError(f"a cycle rate must be > 0 Hz, got {rate_hz}")
        self.period = 1.0 / rate_hz
        self.next_t = time.perf_counter() + self.period
        self.resyncs = 0
        self.cycles = 0

    def restart(self) -> None:
        self.next_t = time.perf_counter() + self.period

    def wait(self) -> bool:
        """Sleep until the next period; True when this cycle missed its period (its work ended more
        than half a period past the period's end: the next step starts late)."""
        self.cycles += 1
        delay = self.next_t - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        elif delay < -self.period:
            self.resyncs += 1
            self.next_t = time.perf_counter()
        self.next_t += self.period
        return delay < -0.5 * self.period


DEGRADED_MISSED_SHARE = 0.01  # a loop that misses more than 1 % of its periods in a window is degraded
HEALTH_WINDOW_S = 1.0


@dataclass
class LoopHealth:
    """A periodic loop's health, judged a window (`window_s` of its own clock) at a time: the rate it
    achieved and the share of its periods it missed; `state` "degraded" while that share is above
    DEGRADED_MISSED_SHARE, "ok" otherwise. `observe` once per cycle with the time and whether the
    cycle missed (`CycleTimer.wait`); it returns True when a window's end changed the state."""

    rate_hz: float
    window_s: float = HEALTH_WINDOW_S
    state: str = "ok"
    achieved_hz: float = 0.0  # over the last whole window (0 before the first)
    missed_share: float = 0.0
    windows: int = 0
    degraded_windows: int = 0
    _t0: float | None = field(default=None, repr=False)
    _cycles: int = field(default=0, repr=False)
    _missed: int = field(default=0, repr=False)

    def observe(self, t: float, missed: bool) -> bool:
        if self._t0 is None:
            self._t0 = t
            return False
        self._cycles += 1
        self._missed += bool(missed)
        elapsed = t - self._t0
        if elapsed < self.window_s:
            return False
        self.achieved_hz = self._cycles / elapsed
        self.missed_share = self._missed / self._cycles
        self._t0, self._cycles, self._missed = t, 0, 0
        self.windows += 1
        state = "degraded" if self.missed_share > DEGRADED_MISSED_SHARE else "ok"
        self.degraded_windows += state == "degraded"
        changed, self.state = state != self.state, state
        return changed
