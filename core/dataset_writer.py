"""The dataset writer's pure half: rig messages in arrival order -> finished episodes' per-tick arrays.

`EpisodeAssembler.feed(msg)` takes decoded messages (core/messages) as they arrive: `Episode` markers,
`PoseCommand` (the action), `FollowerState` / `FollowerSteps` (the end-of-tick state,
`end_of_tick_state`) and `CameraFrame` (of one camera). It returns the episodes it finished: an episode
of a wanted kind (and method / speed) is finished once its `end` marker has arrived and the state, the
frame and the command of its last tick have (each stream arrives in order), or at `flush()` (the end of a
recording, the writer stopping) or at the next `start`. Its ticks are those commanded with
start.tick <= tick < end.tick; the join is on the 50 Hz tick: tick t's command, the follower's state at
the end of tick t and the camera frame of tick t.

- `abort` discards the episode (its producer runs it again as a new one);
- an episode whose states hit a stop status (`STOPPED_STATUS`) is skipped and counted: a rollout that
  tripped the force limit is not a demonstration to imitate;
- a tick missing its state or frame is an `EpisodeError` naming the episode and the tick.

`tools/cli/dataset.py` (offline: a recording replayed in the recorder's order) and `actors/dataset_writer.py`
(live) both go through this, so the same session gives the same episodes. Pure: numpy, pinocchio.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from core.act.data import Episode as TrainingEpisode
from core.act.data import pose_features
from core.messages import (
    STOPPED_STATUS,
    CameraFrame,
    Episode,
    FollowerState,
    FollowerSteps,
    PoseCommand,
    end_of_tick_state,
)

KEEP_TICKS = 100  # outside an episode, the newest ticks kept (a first tick's frame may come before its start)


class EpisodeError(ValueError):
    """A finished episode that cannot become training data (a tick without its state or frame)."""


@dataclass
class _Open:
    start: Episode
    number: int = -1
    end: Episode | None = None


@dataclass
class Finished:
    """One finished episode: `raw` its per-tick arrays (image, position, rotation, wrench, ref_position,
    ref_rotation, tick), `meta` (source, task, method, speed, rollout = its number among the finished)."""

    raw: dict
    meta: dict


@dataclass
class AssemblerCounts:
    finished: int = 0  # episodes of a wanted kind that ended (written, skipped or failed)
    skipped_stop: list[int] = field(default_factory=list)  # their numbers
    aborted: int = 0
    failed: int = 0


class EpisodeAssembler:
    def __init__(
        self,
        camera: str = "front",
        kinds: tuple[str, ...] = ("rollout",),
        method: str | None = None,
        speed: int | None = None,
        source: str = "",
    ) -> None:
        self.camera, self.kinds, self.method, self.speed, self.source = camera, tuple(kinds), method, speed, source
        self.cmds: dict[int, PoseCommand] = {}
        self.states: dict[int, FollowerState] = {}
        self.frames: dict[int, CameraFrame] = {}
        self.open: dict[int, _Open] = {}  # by episode id, in the order they started
        self.pending: list[_Open] = []  # ended, waiting for their last tick's data
        self.counts = AssemblerCounts()
        self.newest = {"cmd": -1, "state": -1, "frame": -1}  # the newest tick of each stream
        self.errors: list[EpisodeError] = []  # raised by feed/flush; also kept here

    def wanted(self, ep: Episode) -> bool:
        return (
            ep.kind in self.kinds
            and (self.method is None or ep.method == self.method)
            and (self.speed is None or ep.speed == self.speed)
        )

    # --- input -----------------------------------------------------------------------------------
    def feed(self, msg: object) -> list[Finished]:
        """Take one message; the episodes it finished (raises EpisodeError for a broken one)."""
        if isinstance(msg, Episode):
            return self._marker(msg)
        if isinstance(msg, PoseCommand):
            self.cmds[msg.header.tick] = msg
            self.newest["cmd"] = max(self.newest["cmd"], msg.header.tick)
        elif isinstance(msg, (FollowerState, FollowerSteps)):
            state = end_of_tick_state(msg)
            if state is None:
                return []
            self.states[state.header.tick] = state
            self.newest["state"] = max(self.newest["state"], state.header.tick)
        elif isinstance(msg, CameraFrame):
            self.frames[msg.header.tick] = msg
            self.newest["frame"] = max(self.newest["frame"], msg.header.tick)
        else:
            return []
        return self._ready(force=False)

    def flush(self) -> list[Finished]:
        """The end of the input: every ended episode is finished with what arrived."""
        return self._ready(force=True)

    def _marker(self, ep: Episode) -> list[Finished]:
        out: list[Finished] = []
        if ep.event == "start":
            out = self._ready(force=True)  # a new episode: the previous ones' data is all there is
            if self.wanted(ep):
                self.open[ep.episode] = _Open(ep)
        elif ep.event == "end" and ep.episode in self.open:
            o = self.open.pop(ep.episode)
            o.end = ep
            self.pending.append(o)
            out = self._ready(force=False)
        elif ep.event == "abort":
            dropped = self.open.pop(ep.episode, None)
            waiting = [o for o in self.pending if o.start.episode == ep.episode]
            self.pending = [o for o in self.pending if o.start.episode != ep.episode]
            self.counts.aborted += int(dropped is not None) + len(waiting)
        return out

    # --- output ----------------------------------------------------------------------------------
    def _arrived(self, tick: int) -> bool:
        return min(self.newest.values()) >= tick

    def _ready(self, force: bool) -> list[Finished]:
        out: list[Finished] = []
        error: EpisodeError | None = None
        while self.pending and (force or self._arrived(self.pending[0].end.header.tick - 1)):
            o = self.pending.pop(0)
            o.number = self.counts.finished
            self.counts.finished += 1
            try:
                done = self._join(o)
            except EpisodeError as exc:
                self.counts.failed += 1
                self.errors.append(exc)
                error = error or exc
                continue
            if done is not None:
                out.append(done)
        self._prune()
        if error is not None:
            error.finished = out  # what did finish alongside it
            raise error
        return out

    def _join(self, o: _Open) -> Finished | None:
        start, end, n = o.start, o.end, o.number
        ticks = [self.cmds[t] for t in sorted(self.cmds) if start.header.tick <= t < end.header.tick]
        if len(ticks) < 2:
            raise EpisodeError(f"{start.kind} episode {n} has {len(ticks)} commanded ticks")
        states, frames = self.states, self.frames
        if any(states[c.header.tick].status in STOPPED_STATUS for c in ticks if c.header.tick in states):
            self.counts.skipped_stop.append(n)
            return None
        for c in ticks:
            t = c.header.tick
            if t not in states:
                raise EpisodeError(f"{start.kind} episode {n}: no end-of-tick follower state for tick {t}")
            if t not in frames:
                raise EpisodeError(
                    f"{start.kind} episode {n}: no {self.camera} camera frame for tick {t}; "
                    "record rollouts with camera_rate_hz = 50"
                )
        raw = {
            "image": np.stack(
                [
                    np.frombuffer(frames[c.header.tick].rgb, np.uint8).reshape(
                        frames[c.header.tick].height, frames[c.header.tick].width, 3
                    )
                    for c in ticks
                ]
            ),
            "position": np.array([states[c.header.tick].position for c in ticks]),
            "rotation": np.array([pin.exp3(np.array(states[c.header.tick].rotvec)) for c in ticks]),
            "wrench": np.array([states[c.header.tick].wrench for c in ticks]),
            "ref_position": np.array([c.position for c in ticks]),
            "ref_rotation": np.array([pin.exp3(np.array(c.rotvec)) for c in ticks]),
            "tick": np.array([c.header.tick for c in ticks], np.int64),
        }
        meta = {"source": self.source, "task": start.task, "method": start.method, "speed": start.speed, "rollout": n}
        return Finished(raw, meta)

    def _prune(self) -> None:
        """Keep what an open or ended episode may still need; outside one, the newest KEEP_TICKS."""
        firsts = [o.start.header.tick for o in list(self.open.values()) + self.pending]
        keep_from = max(self.newest.values()) - KEEP_TICKS
        if firsts:
            keep_from = min(keep_from, *firsts)
        for d in (self.cmds, self.states, self.frames):
            while d and next(iter(d)) < keep_from:  # ticks arrive in order: the oldest is first
                del d[next(iter(d))]


def replay(messages, assembler: EpisodeAssembler) -> list[Finished]:
    """Feed decoded messages in order, then flush: every finished episode (the first broken one raises)."""
    out: list[Finished] = []
    for msg in messages:
        out += assembler.feed(msg)
    return out + assembler.flush()


def episode_features(raw: dict, origin: np.ndarray, meta: dict) -> TrainingEpisode:
    """One assembled episode as hasten's training Episode, its poses relative to `origin`."""
    return TrainingEpisode(
        image=raw["image"],
        pose=pose_features(raw["position"], raw["rotation"], origin),
        wrench=raw["wrench"],
        action=pose_features(raw["ref_position"], raw["ref_rotation"], origin),
        meta=meta,
    )
