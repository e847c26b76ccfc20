"""What the follower actor needs of its arm beyond the control tick's `ArmBackend`: the few things
that differ between a simulated and a real arm (the scene reset, the task's outcome, what the arm's
own controller reports each step, how its faults clear, camera frames, the process's exit).

The actor (actors/follower.py) keeps what is common to every arm (the inbox, the gate, the tick
order, the lockstep and realtime loops, states, RPC plumbing) and calls these hooks; a backend uses
the actor only through `FollowerHost`.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import pinocchio as pin

from core.config import FollowerParams
from core.follower import ArmBackend, FollowerController
from core.messages import Header, ResetSceneRequest


class FrameSource(Protocol):
    """Camera frames of the arm's scene: `request` renders one (now, or on a thread of its own) and
    hands it to the actor's publisher; a request it has no time for is counted in `skipped`."""

    skipped: int

    def request(self, header: Header) -> None: ...
    def close(self) -> None: ...


class FollowerHost(Protocol):
    """What a backend may use of the follower actor."""

    params: FollowerParams
    lockstep: bool
    launch_id: str  # the supervisor run this process belongs to ("" = started by hand)
    controller: FollowerController  # built from the backend's arm: there once the backend is open

    def log(self, event: str, **fields: Any) -> None: ...
    def on_control_thread(self, fn: Callable[[], Any]) -> Any:
        """Run `fn` on the control thread between two steps and return its result (or raise its error)."""
        ...

    def now(self) -> float:
        """Controller time in seconds: simulated in lockstep, monotonic wall clock in realtime."""
        ...

    def spawn(self, target: Callable[[], None], name: str) -> threading.Thread:
        """A thread of the actor whose death is logged and ends the actor (actors/runtime.Actor.spawn)."""
        ...

    def restart_stream(self, tick: int | None, window: int = 1) -> int:
        """End the reference stream: the next command starts a new one (lockstep: at `tick`, None =
        any, with up to `window` ticks in flight); returns the window granted."""
        ...


class FollowerBackend(Protocol):
    """One kind of arm under the follower actor. Hooks marked (control thread) run between two
    control steps; the RPC hooks (`reset_scene`, `outcome`) on the RPC thread, their caller waiting."""

    arm: ArmBackend

    def camera(self, publish: Callable[[np.ndarray, Header], None]) -> FrameSource | None:
        """The scene's camera frames, each handed to `publish`, or None where the backend has none."""
        ...

    def reset_scene(self, pose: pin.SE3, request: ResetSceneRequest) -> dict:
        """The `reset_scene` RPC: the arm at the TCP `pose` for a new playback; the reply's fields."""
        ...

    def outcome(self) -> dict:
        """The `outcome` RPC: the task's result now, or ValueError where the backend cannot judge it."""
        ...

    def confirm_fault_cleared(self) -> None:
        """(control thread) Before a controller fault is cleared: ValueError while the arm's own
        controller still reports one."""
        ...

    def watch(self, now_s: float) -> None:
        """(control thread, realtime) Each step before the commands: what the arm's controller
        reports. Raises to end the actor (its restart policy decides)."""
        ...

    def busy(self) -> str | None:
        """Why commands are refused now, the backend driving the arm itself (the stream watchdog is
        off meanwhile), or None."""
        ...

    def after_step(self, now_s: float) -> None:
        """(control thread, realtime) After each control step: what the backend drives goes on."""
        ...

    def close(self) -> None:
        """The actor's loop ended: release the arm."""
        ...

    def exit(self, code: int) -> None:
        """The actor's last word before its process returns `code`: a backend whose client cannot be
        shut down cleanly ends the process here."""
        ...
