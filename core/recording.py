"""A session recording on disk: one MCAP file, or several parts when the recorder was restarted.

The recorder never truncates: a restart within the same launch writes the next part beside the
first (`session.mcap`, `session.1.mcap`, `session.2.mcap`, ...), and `read_recording` reads the
parts in order as one recording. A part whose writer was killed has no footer; the streaming reader
still yields every complete record before the cut.

Episodes come from the episode channel, across parts: `start` opens one, `end` finishes it,
`abort` discards it (its producer ran it again as a new episode). An episode started and never
ended or aborted is reported with `end_ns = None`.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader

from core.messages import Episode, FollowerState, FollowerSteps, MessageError, decode

REJECTED_TOPIC = "_rejected"  # the recorder's quarantine: what it refused, with the reason


def part_paths(path: str | Path) -> list[Path]:
    """The parts of a recording, in order: `path` itself, then `<stem>.<n>.mcap` by n."""
    path = Path(path)
    pattern = re.compile(rf"^{re.escape(path.stem)}\.(\d+){re.escape(path.suffix)}$")
    numbered = []
    if path.parent.exists():
        for p in path.parent.iterdir():
            m = pattern.match(p.name)
            if m:
                numbered.append((int(m.group(1)), p))
    parts = [path] if path.exists() else []
    return parts + [p for _, p in sorted(numbered)]


def next_part_path(path: str | Path) -> Path:
    """Where the next part of the recording at `path` goes."""
    path = Path(path)
    parts = part_paths(path)
    if not parts:
        return path
    last = parts[-1]
    n = 0 if last == path else int(last.name[len(path.stem) + 1 : -len(path.suffix)])
    return path.with_name(f"{path.stem}.{n + 1}{path.suffix}")


def session_metadata(path: str | Path) -> dict[str, str] | None:
    """The `session` metadata of one MCAP file (written first, so a cut-off file has it too)."""
    try:
        with open(path, "rb") as f:
            for record in StreamReader(f, skip_magic=False).records:
                if isinstance(record, Metadata) and record.name == "session":
                    return dict(record.metadata)
    except (McapError, EOFError, ValueError, struct.error, OSError):
        return None
    return None


def _steps_block(topic: str, data: bytes) -> FollowerSteps | None:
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


class _Episodes:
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


def read_recording(path: str | Path, keep_messages: bool = False) -> Recording:
    """Every part of the recording at `path`, read in order as one."""
    parts = part_paths(path)
    if not parts:
        raise FileNotFoundError(f"{path}: no such file")
    channels: dict[int, ChannelStats] = {}
    by_topic: dict[str, int] = {}
    messages: dict[int, list[Message]] = {}
    metadata: dict[str, dict[str, str]] = {}
    episodes = _Episodes()
    part_reports = []
    truncated = True
    for part in parts:
        local: dict[int, int] = {}  # this part's channel id -> the recording's
        truncated = True
        count = 0
        with open(part, "rb") as f:
            reader = StreamReader(f, skip_magic=False)
            try:
                for record in reader.records:
                    if isinstance(record, Channel):
                        cid = by_topic.setdefault(record.topic, len(by_topic))
                        channels.setdefault(cid, ChannelStats(topic=record.topic))
                        local[record.id] = cid
                    elif isinstance(record, Message):
                        cid = local.get(record.channel_id)
                        if cid is None:
                            continue
                        st = channels[cid]
                        if st.count == 0:
                            st.first_ns = record.publish_time
                        block = _steps_block(st.topic, record.data)
                        if block is None:
                            st.count += 1
                            st.last_ns = record.publish_time
                            st.sequences.append(record.sequence)
                        else:  # a lockstep block: its steps are the channel's samples
                            steps = block.states()
                            st.count += len(steps)
                            st.last_ns = steps[-1].header.t_ns
                            st.sequences.extend(s.header.seq & 0xFFFFFFFF for s in steps)
                        st.messages += 1
                        count += 1
                        if keep_messages:
                            messages.setdefault(cid, []).append(record)
                        if st.topic.endswith("/episodes"):
                            episodes.take(record.data)
                    elif isinstance(record, Metadata):
                        if record.name == "session" and "session" in metadata:
                            continue  # the first part's describes the session
                        metadata[record.name] = dict(record.metadata)
                    elif isinstance(record, Footer):
                        truncated = False
            except (McapError, EOFError, ValueError, struct.error):
                truncated = True  # a cut-off record: everything complete before it has been read
        part_reports.append({"path": str(part), "truncated": truncated, "messages": count})
    done, aborted = episodes.result()
    return Recording(channels, done, aborted, metadata, truncated, part_reports, messages if keep_messages else None)
