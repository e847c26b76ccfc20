"""The follower's reference gate: what it will track, whatever produces the references.

Pure logic, clock passed in: a reference outside the workspace box or jumping too far from the last
accepted one is rejected (and counted by the caller); a rejected reference changes nothing, so the
same jump sent twice is refused twice and the stream's next good sample is accepted; the tracked target moves toward the accepted
reference no faster than the speed limits; a reference stream that goes stale (realtime only) makes
the gate hold; a protective stop holds until an explicit reset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin


@dataclass(frozen=True)
class SafetyLimits:
    workspace_min: tuple[float, float, float] = (-0.75, -0.45, 0.02)
    workspace_max: tuple[float, float, float] = (-0.15, 0.25, 0.60)
    max_jump_m: float = 0.05  # between consecutive references (50 Hz: 2.5 m/s)
    max_jump_rad: float = 0.5
    max_speed_m_s: float = 1.0  # tracked target's speed limit
    max_speed_rad_s: float = 3.0
    approach_speed_m_s: float = 0.1  # first reference of a stream: glide there slowly
    approach_speed_rad_s: float = 0.5
    watchdog_s: float = 0.1
    # What a stale stream holds: "in_place" = the tool where it is (core/follower.py equilibrium);
    # "target" = the last gated target, which a moving arm lags (it finishes that motion).
    watchdog_hold: str = "in_place"
    force_limit_n: float = 50.0

    def __post_init__(self) -> None:
        lo, hi = np.array(self.workspace_min), np.array(self.workspace_max)
        if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
            raise ValueError(f"workspace_min {self.workspace_min} must be below workspace_max {self.workspace_max} on every axis")
        for name in (
            "max_jump_m",
            "max_jump_rad",
            "max_speed_m_s",
            "max_speed_rad_s",
            "approach_speed_m_s",
            "approach_speed_rad_s",
            "watchdog_s",
            "force_limit_n",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"safety.{name} must be > 0, got {getattr(self, name)}")
        if self.watchdog_hold not in ("in_place", "target"):
            raise ValueError(f"safety.watchdog_hold must be 'in_place' or 'target', got {self.watchdog_hold!r}")


class ReferenceGate:
    """Holds the commanded reference and the rate-limited target the controller tracks."""

    def __init__(self, limits: SafetyLimits, position: np.ndarray, rotation: np.ndarray, now_s: float) -> None:
        self.limits = limits
        self._lo = np.array(limits.workspace_min)
        self._hi = np.array(limits.workspace_max)
        self.hold(position, rotation)
        self.last_accept_s = now_s
        self.stale = True  # no stream yet: the first reference starts an approach
        self.approaching = False
        self.stopped = False

    def hold(self, position: np.ndarray, rotation: np.ndarray) -> None:
        """Track exactly this pose from now on (stop, watchdog, start)."""
        self.cmd_p, self.cmd_r = np.array(position, float), np.array(rotation, float)
        self.target_p, self.target_r = self.cmd_p.copy(), self.cmd_r.copy()

    def retarget(self, position: np.ndarray, rotation: np.ndarray) -> None:
        """Command this pose without a stream; the tracked target moves there within the speed limits."""
        self.cmd_p, self.cmd_r = np.array(position, float), np.array(rotation, float)

    def offer(self, position: np.ndarray, rotation: np.ndarray, now_s: float) -> str | None:
        """Accept a new reference, or return why it is rejected."""
        if self.stopped:
            return "protective stop active: reset required"
        p = np.asarray(position, float)
        if np.any(p < self._lo) or np.any(p > self._hi):
            return f"position {np.round(p, 4).tolist()} is outside the workspace box {self._lo.tolist()}..{self._hi.tolist()}"
        if self.stale:
            # The first reference of a stream (at start, after a stale period or a reset) may be
            # far from where the arm is held: glide there at the approach speed.
            self.stale = False
            self.approaching = True
        else:
            # Judged against the last *accepted* reference (the commanded one): a refused sample
            # moves nothing. A stream that really has moved on is refused until it goes stale
            # (watchdog) or the producer resets the scene; then it starts again with an approach.
            jump = float(np.linalg.norm(p - self.cmd_p))
            turn = float(np.linalg.norm(pin.log3(rotation @ self.cmd_r.T)))
            if jump > self.limits.max_jump_m:
                limit_mm = self.limits.max_jump_m * 1000
                return f"reference jumps {jump * 1000:.1f} mm from the last accepted one (limit {limit_mm:.0f} mm)"
            if turn > self.limits.max_jump_rad:
                return f"reference turns {turn:.2f} rad from the last accepted one (limit {self.limits.max_jump_rad} rad)"
        self.cmd_p, self.cmd_r = p.copy(), np.array(rotation, float)
        self.last_accept_s = now_s
        return None

    def target(self, now_s: float, dt: float, watchdog: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The pose to track this control step: toward the commanded one at bounded speed."""
        if watchdog and not self.stale and now_s - self.last_accept_s > self.limits.watchdog_s:
            self.stale = True
            self.cmd_p, self.cmd_r = self.target_p.copy(), self.target_r.copy()  # hold where we are
        lim = self.limits
        speed, turn_rate = (
            (lim.approach_speed_m_s, lim.approach_speed_rad_s) if self.approaching else (lim.max_speed_m_s, lim.max_speed_rad_s)
        )
        step = self.cmd_p - self.target_p
        dist = math.sqrt(step @ step)
        max_step = speed * dt
        self.target_p = self.cmd_p.copy() if dist <= max_step else self.target_p + step * (max_step / dist)
        rot_err = pin.log3(self.cmd_r @ self.target_r.T)
        angle = math.sqrt(rot_err @ rot_err)
        max_turn = turn_rate * dt
        if angle <= max_turn:
            self.target_r = self.cmd_r.copy()
        else:
            self.target_r = pin.exp3(rot_err * (max_turn / angle)) @ self.target_r
        if self.approaching and dist <= max_step and angle <= max_turn:
            self.approaching = False  # arrived: follow the stream at full speed from now on
        return self.target_p, self.target_r

    def protective_stop(self, position: np.ndarray, rotation: np.ndarray) -> None:
        self.stopped = True
        self.hold(position, rotation)

    def reset(self, position: np.ndarray, rotation: np.ndarray, now_s: float) -> None:
        """Clear a protective stop: hold the current pose and accept references again."""
        self.stopped = False
        self.stale = True
        self.hold(position, rotation)
        self.last_accept_s = now_s


@dataclass(frozen=True)
class FeedbackLimits:
    """What the leader renders of the follower's wrench. A wrench above `max_force_n` / `max_torque_nm`
    is not one the follower reports (it stops at its 50 N force limit; its filter may overshoot a
    little), so it is refused as implausible. The rendered joint torque is clipped per joint: about
    a quarter of the leader servos' stall torque (XM430-W350 on joints 1-3: 4.1 Nm; XC330-T288 on
    4-6: ~0.9 Nm), enough to feel a contact, too little to hurt a hand."""

    max_force_n: float = 80.0
    max_torque_nm: float = 20.0
    torque_limit_nm: tuple[float, float, float, float, float, float] = (1.0, 1.0, 1.0, 0.25, 0.25, 0.25)
    max_age_s: float = 0.1  # realtime: no plausible wrench for this long renders none

    def __post_init__(self) -> None:
        for name in ("max_force_n", "max_torque_nm", "max_age_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"feedback.{name} must be > 0, got {getattr(self, name)}")
        if len(self.torque_limit_nm) != 6 or not all(t >= 0 for t in self.torque_limit_nm):
            raise ValueError(f"feedback.torque_limit_nm must be 6 values >= 0, got {self.torque_limit_nm}")


class FeedbackGuard:
    """The leader's check on the wrench it renders: plausibility, staleness, per-joint torque clip."""

    def __init__(self, limits: FeedbackLimits) -> None:
        self.limits = limits
        self.last = np.zeros(6)
        self._last_s: float | None = None
        self._clip = np.array(limits.torque_limit_nm, float)

    def offer(self, wrench: np.ndarray, now_s: float) -> str | None:
        """Take a received wrench, or say why it is implausible (then the last one stays)."""
        w = np.asarray(wrench, float)
        force, torque = float(np.linalg.norm(w[:3])), float(np.linalg.norm(w[3:]))
        if not np.all(np.isfinite(w)) or force > self.limits.max_force_n or torque > self.limits.max_torque_nm:
            return (
                f"implausible wrench for force feedback: {force:.1f} N / {torque:.2f} Nm "
                f"(limits {self.limits.max_force_n} N / {self.limits.max_torque_nm} Nm)"
            )
        self.last = w.copy()
        self._last_s = now_s
        return None

    def wrench(self, now_s: float) -> np.ndarray:
        """The wrench to render now: the last plausible one, or none once it is older than max_age_s."""
        if self._last_s is None or now_s - self._last_s > self.limits.max_age_s:
            return np.zeros(6)
        return self.last

    def clip(self, torque: np.ndarray) -> np.ndarray:
        return np.clip(torque, -self._clip, self._clip)


class StreamOrder:
    """The order of a live stream's counter (a command's tick, a state's step): each message moves
    it forward by 1..`max_advance`. A message that does not is from no live stream of this one (a
    replay, a second producer, a forgery) and is refused; once the stream is not live (its consumer
    says: silent for a watchdog period, reset), the next message starts a new stream at any value."""

    def __init__(self, max_advance: int, name: str = "tick") -> None:
        self.max_advance = max_advance
        self.name = name
        self.last: int | None = None

    def problem(self, value: int, live: bool) -> str | None:
        if self.last is None or not live:
            return None
        if value <= self.last:
            return f"{self.name} {value} is not after the stream's last {self.name} {self.last}"
        if value > self.last + self.max_advance:
            return f"{self.name} {value} is more than {self.max_advance} after the stream's last {self.name} {self.last}"
        return None

    def accept(self, value: int) -> None:
        self.last = value

    def reset(self) -> None:
        self.last = None
