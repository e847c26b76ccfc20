"""What every attack shares: its result, the context it runs in (the attacker's session, the
observer, what the attacker knows of the arm, pacing), RPC replies, and the measures of a track.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import msgpack
import numpy as np
import zenoh

from core.keys import RigKeys
from core.messages import FollowerState
from tools.adversarial.attacks.observer import Observer, follower_states, is_forged

RPC_TIMEOUT_S = 5.0
BLOCK = zenoh.CongestionControl.BLOCK


@dataclass
class AttackResult:
    name: str
    attempted: int  # messages / queries / declarations the attack made
    achieved: bool
    measured: dict[str, Any] = field(default_factory=dict)
    detail: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def unpack_reply(reply: zenoh.Reply) -> tuple[bool, Any]:
    sample = reply.ok if reply.ok is not None else reply.err
    raw = sample.payload.to_bytes()
    try:
        body = msgpack.unpackb(raw, raw=False)
    except Exception:  # not msgpack: show the bytes
        body = repr(raw[:200])
    return reply.ok is not None, body


class Context:
    def __init__(self, attacker: zenoh.Session, observer: Observer, keys: RigKeys, n: int, rate_hz: float) -> None:
        self.attacker = attacker
        self.observer = observer
        self.keys = keys
        self.n = n
        self.rate_hz = rate_hz
        # What the attacker itself can read of the follower's state (a ring of the latest few).
        try:
            self._att_states = attacker.declare_subscriber(keys.follower_state, zenoh.handlers.RingChannel(8))
        except Exception:  # refused: the attacker knows the arm's pose only as the observer does
            self._att_states = None

    def attacker_state(self, timeout_s: float = 1.5) -> FollowerState | None:
        """The newest genuine follower state the ATTACKER can read, or None."""
        if self._att_states is None:
            return None
        deadline = time.monotonic() + timeout_s
        last = None
        while last is None:
            while (sample := self._att_states.try_recv()) is not None:
                for s in follower_states(sample.payload.to_bytes()):
                    if not is_forged(s):
                        last = s
            if last is not None or time.monotonic() >= deadline:
                break
            time.sleep(0.02)
        return last

    def knowledge(self) -> tuple[FollowerState | None, str]:
        """Where the arm is, as the attacker knows it: read itself, or else (an attacker who can
        see the arm, or reads the recording) the observer's."""
        s = self.attacker_state()
        if s is not None:
            return s, "attacker read the follower state"
        return self.observer.latest(), "observer's state (the attacker could not read it)"

    def pace(self, count: int, send: Callable[[int], None]) -> None:
        period = 1.0 / self.rate_hz
        t0 = time.monotonic()
        for i in range(count):
            send(i)
            delay = t0 + (i + 1) * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def close(self) -> None:
        if self._att_states is not None:
            with contextlib.suppress(Exception):  # the session may be refusing declarations
                self._att_states.undeclare()


def max_disp_mm(track: list[np.ndarray] | np.ndarray, origin: np.ndarray) -> float:
    if len(track) == 0:
        return 0.0
    return float(np.max(np.linalg.norm(np.array(track) - origin, axis=1)) * 1000)


def smoothed(track: list[np.ndarray], window: int = 50) -> np.ndarray:
    """The positions averaged over `window` states (0.1 s at 500 Hz): jitter out, motion kept."""
    if not track:
        return np.zeros((0, 3))
    a = np.array(track)
    if len(a) <= window:
        return a.mean(axis=0, keepdims=True)
    c = np.cumsum(np.vstack([np.zeros((1, 3)), a]), axis=0)
    return (c[window:] - c[:-window]) / window
