"""Session recordings on disk: one MCAP file, or several parts when the recorder was restarted.

The recorder (actors/recorder.py) never truncates: a restart within the same launch writes the next
part beside the first (`session.mcap`, `session.1.mcap`, `session.2.mcap`, ...), and
`read_recording` reads the parts in order as one recording (core/recording.py `Recording`). A part
whose writer was killed has no footer; the streaming reader still yields every complete record
before the cut.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata
from mcap.stream_reader import StreamReader

from core.recording import ChannelStats, EpisodeBook, Recording, steps_block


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


MCAP_MAGIC = b"\x89MCAP0\r\n"  # what every MCAP file begins with


class NotAnMcap(ValueError):
    """A file given as a recording that is not one (empty, or not beginning with the MCAP magic)."""


def check_mcap(path: str | Path) -> None:
    """Raise NotAnMcap naming `path` unless it begins with the MCAP magic (a recording's first part
    always does: the recorder writes it first; a file cut later is a truncated recording, not this)."""
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if head == MCAP_MAGIC:
        return
    if not head:
        raise NotAnMcap(f"{path}: empty file, not an MCAP recording")
    if MCAP_MAGIC.startswith(head):
        raise NotAnMcap(f"{path}: cut inside the MCAP magic ({len(head)} bytes): no recording in it")
    raise NotAnMcap(f"{path}: not an MCAP file (it does not begin with the MCAP magic)")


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


def read_recording(path: str | Path, keep_messages: bool = False) -> Recording:
    """Every part of the recording at `path`, read in order as one."""
    parts = part_paths(path)
    if not parts:
        raise FileNotFoundError(f"{path}: no such file")
    check_mcap(parts[0])
    channels: dict[int, ChannelStats] = {}
    by_topic: dict[str, int] = {}
    messages: dict[int, list[Message]] = {}
    metadata: dict[str, dict[str, str]] = {}
    episodes = EpisodeBook()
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
                        block = steps_block(st.topic, record.data)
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
