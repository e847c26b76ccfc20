"""A session recording, as read: per-topic channel statistics, episodes, metadata (core/io/mcap.py
reads the files into it), and the decoding of recorded messages.

A recording is one MCAP file, or several parts when the recorder was restarted (`session.mcap`,
`session.1.mcap`, ...: core/io/mcap.py finds and reads them in order as one).

Episodes come from the episode channel, across parts: `start` opens one, `end` finishes it,
`abort` discards it (its producer ran it again as a new episode). An episode started and never
ended or aborted is reported with `end_ns = None`.

Pure: no file is read here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mcap.records import Message

from core.messages import Episode, FollowerState, FollowerSteps, MessageError, decode

REJECTED_TOPIC = "_rejected"  # the recorder's quarantine: what it refused, with the reason


def steps_block(topic: str, data: bytes) -> FollowerSteps | None:
    """The follower_steps block a follower-state record holds (wire format 2), else None."""
    if not topic.endswith("/follower/state") or b"follower_steps" not in data:
        return None
    try:
        msg = decode(data)
    except MessageError:
        return None
    return msg if isinstance(msg, FollowerSteps) else None


@dataclass
class ChannelStats:
    """Per topic: samples (`count`: a follower_steps block counts its steps, so the follower's
    state reads at 500 Hz in either wire format), MCAP messages, sender-time span, sequences."""

    topic: str
    count: int = 0
    first_ns: int = 0
    last_ns: int = 0
    sequences: list[int] = field(default_factory=list)
    messages: int = 0

    @property
    def rate_hz(self) -> float:
        """Samples per second of the sender's clock (simulated time in lockstep recordings)."""
        span = (self.last_ns - self.first_ns) / 1e9
        return (self.count - 1) / span if self.count > 1 and span > 0 else 0.0


@dataclass
class Recording:
    channels: dict[int, ChannelStats]  # one per topic, over all parts
    episodes: list[dict]  # finished (and unfinished: end_ns None), in the order they started
    aborted: list[dict]
    metadata: dict[str, dict[str, str]]
    truncated: bool  # the last part has no footer: the recorder did not finish it
    parts: list[dict]  # path, truncated, messages
    messages: dict[int, list[Message]] | None = None

    def topic(self, topic: str) -> list[Message]:
        for cid, stats in self.channels.items():
            if stats.topic == topic:
                return self.messages.get(cid, []) if self.messages else []
        return []


class EpisodeBook:
    """Episode bookkeeping across parts: start / end / abort by episode id."""

    def __init__(self) -> None:
        self.open: dict[int, dict] = {}
        self.done: list[dict] = []
        self.aborted: list[dict] = []

    def take(self, data: bytes) -> None:
        try:
            ep = decode(data)
        except MessageError:
            return
        if not isinstance(ep, Episode):
            return
        if ep.event == "start":
            if ep.episode in self.open:  # started again without an end: the first one never finished
                self.done.append(self.open.pop(ep.episode))
            self.open[ep.episode] = {
                "episode": ep.episode,
                "kind": ep.kind,
                "task": ep.task,
                "speed": ep.speed,
                "method": ep.method,
                "iteration": ep.iteration,
                "start_ns": ep.header.t_ns,
                "end_ns": None,
                "start_tick": ep.header.tick,
                "end_tick": None,
            }
        elif ep.event == "end" and ep.episode in self.open:
            entry = self.open.pop(ep.episode)
            entry.update(end_ns=ep.header.t_ns, end_tick=ep.header.tick)
            self.done.append(entry)
        elif ep.event == "abort":
            if ep.episode in self.open:
                self.aborted.append(self.open.pop(ep.episode))
            else:
                for entry in [e for e in self.done if e["episode"] == ep.episode]:
                    self.done.remove(entry)
                    self.aborted.append(entry)

    def result(self) -> tuple[list[dict], list[dict]]:
        episodes = self.done + list(self.open.values())
        episodes.sort(key=lambda e: (e["start_ns"], e["episode"]))
        return episodes, self.aborted


def decoded(messages: list[Message], cls: type) -> list:
    """The valid messages of type `cls` among recorded ones (a recording made before the recorder
    validated its input may hold others). FollowerState includes the steps of lockstep blocks
    (follower_steps, wire format 2): the per-step states read the same from either."""
    out = []
    for m in messages:
        try:
            msg = decode(m.data)
        except MessageError:
            continue
        if isinstance(msg, cls):
            out.append(msg)
        elif cls is FollowerState and isinstance(msg, FollowerSteps):
            out.extend(msg.states())
    return out
