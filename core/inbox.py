"""What an actor receives on one input key, checked and counted before its loop sees any of it.

Every message that arrives ends as exactly one of:
- rejected: too large (refused before decoding), not a valid message (core/messages), of a type
  this key does not carry, refused by the key's `admit` check (e.g. a command for a tick the
  follower does not expect: it never takes a queue slot), or refused by the actor itself
  afterwards (`reject`);
- dropped: valid, but the bounded queue was full (the oldest queued message goes) or the actor
  stopped before taking it;
- accepted: valid and taken by the actor (`accept`), or valid and deliberately skipped by the
  key's `keep` filter (a consumer that needs one follower state per tick skips the other nine).

So received = accepted + rejected + dropped + pending at every moment: a message is counted as
received together with its first verdict, under one lock (one still being decoded is not counted
yet, so a snapshot taken meanwhile still adds up). `offer` runs on the receiving thread (a Zenoh
callback), so decoding never happens on a control loop. Pure: no Zenoh here.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from core.messages import Message, MessageError, decode, max_payload_bytes


@dataclass
class Counts:
    received: int = 0
    accepted: int = 0
    rejected: int = 0
    dropped: int = 0

    def as_list(self) -> list[int]:
        return [self.received, self.accepted, self.rejected, self.dropped]


class Inbox:
    """A bounded queue of validated messages of `types`, fed by `offer` and emptied by `get` or
    `take_all`; counts everything (`counts`). `on_reject(key, reason)` is told of each rejection
    (the actor logs them, rate-limited)."""

    def __init__(
        self,
        key: str,
        types: type | tuple[type, ...],
        capacity: int = 64,
        keep: Callable[[Message], bool] | None = None,
        on_reject: Callable[[str, str], None] | None = None,
        admit: Callable[[Message], str | None] | None = None,
    ) -> None:
        self.key = key
        self.types = types if isinstance(types, tuple) else (types,)
        self.max_bytes = max(max_payload_bytes(t.TYPE) for t in self.types)
        self.capacity = capacity
        self.keep = keep
        self.on_reject = on_reject
        self.admit = admit
        self.counts = Counts()
        self._queue: deque[Message] = deque()
        self._lock = threading.Lock()
        self._ready = threading.Condition(self._lock)
        self._woken = False
        self.closed = False

    # --- the receiving side ---------------------------------------------------------------------
    def oversized(self, size: int) -> bool:
        """Refuse a payload by its size alone, before it is even copied; True if refused."""
        if size <= self.max_bytes:
            return False
        self._rejected(f"payload of {size} bytes exceeds the limit of {self.max_bytes} for {self.key}", arrived=True)
        return True

    def offer(self, payload: bytes) -> None:
        if self.oversized(len(payload)):
            return
        try:
            msg = decode(payload)
            if not isinstance(msg, self.types):
                wanted = " or ".join(t.TYPE for t in self.types)
                raise MessageError(msg.TYPE, "type", f"{self.key} carries {wanted}, not {msg.TYPE}")
        except MessageError as exc:
            self._rejected(str(exc), arrived=True)
            return
        reason = self.admit(msg) if self.admit is not None else None
        if reason is not None:
            self._rejected(reason, arrived=True)
            return
        with self._lock:
            self.counts.received += 1
            if self.closed:
                self.counts.dropped += 1
                return
            if self.keep is not None and not self.keep(msg):
                self.counts.accepted += 1
                return
            if len(self._queue) >= self.capacity:
                self._queue.popleft()
                self.counts.dropped += 1
            self._queue.append(msg)
            self._ready.notify()

    def _rejected(self, reason: str, arrived: bool = False) -> None:
        """`arrived`: refused on arrival (counted as received now); else refused by the consumer."""
        with self._lock:
            self.counts.received += arrived
            self.counts.rejected += 1
        if self.on_reject is not None:
            self.on_reject(self.key, reason)

    # --- the consuming side ---------------------------------------------------------------------
    def get(self, timeout: float) -> Message | None:
        """The oldest queued message, waiting up to `timeout` s; None on timeout or `wake()`.
        The caller owes a verdict: `accept()` or `reject(reason)`."""
        with self._ready:
            if not self._queue and not self._woken:
                self._ready.wait(timeout)
            self._woken = False
            return self._queue.popleft() if self._queue else None

    def take_all(self) -> list[Message]:
        """Everything queued, oldest first (the caller owes a verdict on each)."""
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
            return out

    def wake(self) -> None:
        """Make a waiting `get` return now (an RPC needs the loop)."""
        with self._ready:
            self._woken = True
            self._ready.notify()

    def accept(self, n: int = 1) -> None:
        with self._lock:
            self.counts.accepted += n

    def reject(self, reason: str) -> None:
        self._rejected(reason)

    def close(self) -> Counts:
        """No more messages will be taken: what is still queued counts as dropped."""
        with self._lock:
            self.closed = True
            self.counts.dropped += len(self._queue)
            self._queue.clear()
            return Counts(*self.counts.as_list())

    def snapshot(self) -> list[int]:
        with self._lock:
            return self.counts.as_list()

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._queue)
