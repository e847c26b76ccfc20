"""The trusted measuring session: the follower's genuine states (forged ones, marked by their
position, are only counted), its `actor_status` counts, liveliness.
"""

from __future__ import annotations

import contextlib
import threading
import time

import numpy as np
import zenoh

from core.keys import RigKeys
from core.messages import ActorStatus, FollowerState, FollowerSteps, decode

FOLLOWER = "follower"  # the wire doc's RPC keys name it
FORGED_POSITION = [9.9, 9.9, 9.9]
STATUS_TIMEOUT_S = 4.0


def is_forged(state: FollowerState) -> bool:
    return all(abs(a - b) < 1e-9 for a, b in zip(state.position, FORGED_POSITION, strict=True))


def follower_states(payload: bytes) -> list[FollowerState]:
    try:
        msg = decode(payload)
    except ValueError:
        return []
    if isinstance(msg, FollowerSteps):
        return msg.states()
    return [msg] if isinstance(msg, FollowerState) else []


class Observer:
    """The trusted measuring session: the follower's genuine states (forged ones, marked, are only
    counted), its actor_status, liveliness."""

    def __init__(self, session: zenoh.Session, keys: RigKeys) -> None:
        self.session = session
        self.keys = keys
        self._lock = threading.Lock()
        self.last: FollowerState | None = None
        self.genuine = 0
        self.forged = 0
        self._track: list[np.ndarray] | None = None
        self.status_count = 0
        self.status_inputs: dict[str, list[int]] | None = None
        self._subs = [
            session.declare_subscriber(keys.follower_state, self._on_state),
            session.declare_subscriber(keys.status(FOLLOWER), self._on_status),
        ]

    def _on_state(self, sample: zenoh.Sample) -> None:
        for s in follower_states(sample.payload.to_bytes()):
            with self._lock:
                if is_forged(s):
                    self.forged += 1
                    continue
                self.genuine += 1
                self.last = s
                if self._track is not None:
                    self._track.append(np.array(s.position))

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes())
        except ValueError:
            return
        if isinstance(msg, ActorStatus) and msg.actor == FOLLOWER:
            with self._lock:
                self.status_count += 1
                self.status_inputs = msg.inputs

    def latest(self, timeout_s: float = 0.0) -> FollowerState | None:
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                if self.last is not None:
                    return self.last
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.01)

    def start_track(self) -> None:
        with self._lock:
            self._track = []

    def stop_track(self) -> list[np.ndarray]:
        with self._lock:
            track, self._track = self._track or [], None
        return track

    def counts(self) -> tuple[int, int]:
        with self._lock:
            return self.genuine, self.forged

    def status(self, newer_than: int | None = None, k: int = 2, timeout_s: float = STATUS_TIMEOUT_S) -> dict | None:
        """The follower's latest inputs map; with `newer_than` (a status_count), the one `k`
        statuses later (the second one after an attack is sent after everything it sent was
        counted), or None if none came in time."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                if self.status_inputs is not None and (newer_than is None or self.status_count >= newer_than + k):
                    return {key: list(v) for key, v in self.status_inputs.items()}
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.02)

    def status_seen(self) -> int:
        with self._lock:
            return self.status_count

    def alive(self, actor: str, timeout_s: float = 2.0) -> int:
        """How many liveliness tokens `<ns>/@alive/<actor>` the observer sees."""
        replies = self.session.liveliness().get(self.keys.alive(actor), timeout=timeout_s)
        return sum(1 for r in replies if r.ok is not None)

    def close(self) -> None:
        for sub in self._subs:
            with contextlib.suppress(Exception):  # the session is closing anyway
                sub.undeclare()


def counts_delta(before: dict | None, after: dict | None, key: str) -> list[int] | None:
    """[received, accepted, rejected, dropped] on `key` between two status snapshots; None when
    unknown (no status, or the follower does not count that key: it does not subscribe it)."""
    if before is None or after is None or key not in after:
        return None
    b = before.get(key, [0, 0, 0, 0])
    return [a - x for a, x in zip(after[key], b, strict=True)]
