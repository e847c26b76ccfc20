"""The recorder: every data key of the rig into the session's MCAP recording.

One MCAP channel per Zenoh key (topic = key, message encoding msgpack, payload bytes as received:
lossless), zstd chunks, session metadata, one metadata record per finished episode. `log_time` is
the receive time; `publish_time` and `sequence` are the sender's `t_ns` and `seq` (low 32 bits).

Nothing a process sends can erase or corrupt the recording:
- a restart never truncates: the file is created exclusively, and a recorder restarted within the
  same launch writes the next part (`session.1.mcap`, ...; core/io/mcap.py reads them as one). A
  recording of another launch at the same path is an error, never overwritten;
- every message is validated as the type its key carries (size first, then core/messages) before it
  is written; what fails goes to the `_rejected` channel (key, reason, the first bytes) instead, and
  nothing a message holds can break the writer;
- the file is flushed every `flush_s` (a killed recorder loses at most that), and on `@rpc/sync`:
  a producer asks, after an episode, what was recorded of it (flushed to disk before the reply), and
  runs the episode again if anything is missing.

A full disk (ENOSPC, EDQUOT, EFBIG from a write, flush or fsync; any other OSError alike, as
`storage_failed`) stops the writing, not the recorder: one `disk_full` event and one line on stderr
name the file; the writer is never used again (no finish: it could not be written), the file is
closed and stays a valid truncated MCAP (core/io/mcap.py reads it, `hasten recover` finishes it);
the messages of the chunk that never reached the disk move from accepted to dropped (the file is
read back from the last flush to count them), every later message is counted as dropped, and
`@rpc/sync` answers an error naming the full disk, so no producer takes an episode for recorded.
- It keeps running rather than exiting with REFUSED_EXIT: it must keep draining its subscriber (the
  recorded streams BLOCK: a recorder that stopped reading would stall the follower), keep counting
  what it loses, and tell each producer why its episode is not recorded; a full disk does not free
  itself, so exiting would either stop the rig mid-motion (REFUSED_EXIT) or crash-loop the
  supervisor (a restart's new part fails again). The producers decide (the scheduler takes the
  sync error for a lost recorder: it aborts the playback, and fails after MAX_ATTEMPTS tries). At
  startup a disk too full for the header is a StartupRefused (REFUSED_EXIT): restarting would not
  help. When it is stopped after a full disk it exits 1 (an incomplete recording).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import struct
import sys
import threading
import time
from collections import Counter, OrderedDict
from pathlib import Path

import msgpack
import zenoh
from mcap.exceptions import McapError
from mcap.records import Message
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

from actors.runtime import Actor, StartupRefused
from core.config import RecorderParams
from core.inbox import Counts
from core.io.mcap import next_part_path, part_paths, session_metadata
from core.messages import (
    KEY_CARRIES,
    CameraFrame,
    Episode,
    FollowerState,
    FollowerSteps,
    LeaderJoints,
    MessageError,
    PoseCommand,
    decode,
    decode_sync,
    max_payload_bytes,
)
from core.recording import REJECTED_TOPIC
from core.timing import ends_tick

LIBRARY = "hasten-recorder/0.2"
MAX_KEY_LENGTH = 256
# Distinct keys beyond the rig's own (an unconfigured camera, an unknown actor's status): capped, so
# a key-spraying sender cannot grow the file's channel table, nor crowd out the rig's keys.
MAX_EXTRA_CHANNELS = 32
MAX_COUNTED_OTHER_KEYS = 16  # per-key accounting of keys beyond the rig's own; the rest: "<other keys>"
REJECTED_HEAD_BYTES = 1024
SYNC_WAIT_S = 10.0
TICKS_KEPT = 50_000  # per key: minutes of 50 Hz ticks, ~5 MB
EPISODES_KEPT = 4096  # episode events remembered for @rpc/sync
DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})


class RecordingExists(StartupRefused):
    pass


class RecordingStopped(ValueError):
    """`@rpc/sync` once the recording has stopped (disk full): the actor runtime turns a ValueError
    into an error reply with its message."""


def _close_quietly(stream) -> None:
    """Close a file whose last writes failed: flushing its buffer may fail again (what it holds
    comes after everything on disk, so the file stays a prefix of the stream either way); the
    file descriptor is closed all the same."""
    with contextlib.suppress(OSError):
        stream.close()
    if not stream.closed:
        with contextlib.suppress(OSError, AttributeError):
            stream.raw.close()


def session_path(out_dir: str, session_id: str) -> Path:
    return Path(out_dir) / session_id / "session.mcap"


class TickCounts:
    """Per key, how many messages were recorded for each recent tick (follower states: the
    end-of-tick ones). Bounded by insertion, not by tick value: a sender of far-away ticks can age
    entries out, but cannot crowd out the ticks of an episode just finished."""

    def __init__(self, keep: int = TICKS_KEPT) -> None:
        self.keep = keep
        self.by_key: dict[str, OrderedDict[int, int]] = {}

    def add(self, key: str, tick: int) -> None:
        d = self.by_key.setdefault(key, OrderedDict())
        d[tick] = d.get(tick, 0) + 1
        if len(d) > self.keep:
            d.popitem(last=False)

    def counts(self, first: int, end: int) -> dict[str, int]:
        return {key: sum(d.get(t, 0) for t in range(first, end)) for key, d in self.by_key.items()}


def open_part(path: Path, launch_id: str) -> tuple[Path, int]:
    """The file this recorder writes: `path` if new, else the next part if the recording there is
    this launch's (a restart). Anything else is refused: a recording is never overwritten."""
    parts = part_paths(path)
    if not parts:
        return path, 0
    meta = next((m for m in (session_metadata(p) for p in parts) if m is not None), None)
    if not launch_id or meta is None or meta.get("launch") != launch_id:
        who = f"session {meta.get('id')!r}, launch {meta.get('launch')!r}" if meta else "unreadable session metadata"
        raise RecordingExists(
            f"{path} already holds a recording ({who}, {len(parts)} part(s)); the recorder never overwrites one: "
            "record to another path (actors.<recorder>.path, or a new session) or move it away"
        )
    return next_part_path(path), len(parts)


class RecorderActor(Actor):
    kind = "recorder"
    announce_when_ready = True  # subscribed before anyone sees it alive

    def run(self) -> int:
        params: RecorderParams = self.config.actors[self.name].params
        rig = self.config.rig
        session_id = self.session_id or time.strftime("%Y%m%d-%H%M%S")
        base = Path(params.path) if params.path else session_path(rig.out_dir, session_id)
        base.parent.mkdir(parents=True, exist_ok=True)
        path, part = open_part(base, self.launch_id)
        self.path = path
        self.stopped_writing: str | None = None  # why the recording stopped (a full disk), once it has
        stream = open(path, "xb")  # noqa: SIM115 - exclusive: never truncates; closed in finally
        self.stream = stream
        try:
            self.writer = Writer(
                stream,
                chunk_size=256 * 1024,
                compression=CompressionType.ZSTD,
                # No ATTACHMENT index: mcap 1.6 writes an empty group for it, which doctors flag.
                index_types=IndexType.CHUNK | IndexType.MESSAGE | IndexType.METADATA,
            )
            self.writer.start(profile="", library=LIBRARY)
            self.writer.add_metadata(
                "session",
                {
                    "id": session_id,
                    "launch": self.launch_id,
                    "part": str(part),
                    "namespace": rig.namespace,
                    "task": rig.task,
                    "clock": rig.clock,
                    "config": str(self.config.path),
                },
            )
            stream.flush()  # the session metadata is on disk before anything else: a restart can check it
        except OSError as exc:
            _close_quietly(stream)
            # Ours (created exclusively) and without its session metadata: a restart must not find it.
            path.unlink(missing_ok=True)
            name = errno.errorcode.get(exc.errno, str(exc.errno))
            raise StartupRefused(
                f"{path}: {exc.strerror or exc} ({name}): the recording cannot start; free space on that disk"
                " or record elsewhere (actors.<recorder>.path)"
            ) from None
        # What is surely in the file: everything before byte `_mark` (the last flush), holding
        # `_written_at_mark` messages; accepted since then, per key: `_since_mark`.
        self._mark, self._written_at_mark, self._since_mark = stream.tell(), 0, Counter()
        self.channels: dict[str, int] = {}
        self.rig_keys = self._rig_keys()
        self.counts: dict[str, Counts] = {}
        self.open_episodes: dict[int, Episode] = {}
        self.ticks = TickCounts()  # for @rpc/sync
        self.episode_events: OrderedDict[int, set[str]] = OrderedDict()  # id -> {"start", "end", "abort"}
        self.written = 0
        self._syncs: list[tuple[int, threading.Event, list]] = []
        self._syncs_lock = threading.Lock()
        sub = self.session.declare_subscriber(self.keys.all_data, zenoh.handlers.FifoChannel(params.queue))
        received = sub.handler  # still readable once `sub` is undeclared
        self.serve("sync", self._rpc_sync)
        self.announce()
        self.log("recording", path=str(path), part=part)
        last_flush = time.monotonic()
        try:
            while not self.stopping.is_set():
                sample = received.try_recv()
                if sample is None:
                    self._answer_syncs()  # everything received so far is written
                    time.sleep(0.001)  # pacing an idle poll (syncs and flushes come between samples), no synchronisation
                else:
                    self._take(sample)
                if time.monotonic() - last_flush >= params.flush_s:
                    self._flush()
                    last_flush = time.monotonic()
            # Undeclared before the session closes (see actors/runtime.py undeclare_inputs); then
            # what already arrived is drained.
            sub.undeclare()
            with contextlib.suppress(zenoh.ZError):  # "empty and closed": all of it is taken
                while (sample := received.try_recv()) is not None:
                    self._take(sample)
            self._answer_syncs()
        finally:
            if self.stopped_writing is None:
                try:
                    # The recording's own account of its input, per key: [received, accepted, rejected, dropped].
                    self.writer.add_metadata("recorder-inputs", {k: json.dumps(v) for k, v in self.input_counts().items()})
                    self.writer.finish()
                    stream.flush()
                    os.fsync(stream.fileno())
                except OSError as exc:
                    self._stop_writing(exc, "finish")
            _close_quietly(stream)
            stopped = {} if self.stopped_writing is None else {"stopped": self.stopped_writing}
            self.log("finished", path=str(path), messages=self.written, channels=len(self.channels), **stopped)
        return 0 if self.stopped_writing is None else 1

    # --- accounting ------------------------------------------------------------------------------
    def input_counts(self) -> dict[str, list[int]]:
        out = super().input_counts()
        out.update({key: c.as_list() for key, c in list(getattr(self, "counts", {}).items())})
        return out

    def _counts_for(self, key: str) -> Counts:
        c = self.counts.get(key)
        if c is None:
            others = sum(1 for k in self.counts if k not in self.rig_keys)
            key = key if key in self.rig_keys or others < MAX_COUNTED_OTHER_KEYS else "<other keys>"
            c = self.counts.setdefault(key, Counts())
        return c

    # --- one sample ------------------------------------------------------------------------------
    def _take(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        counts = self._counts_for(key)
        counts.received += 1
        if self.stopped_writing is not None:  # the disk is full: counted, never silently lost
            counts.dropped += 1
            return
        size = len(sample.payload)
        try:
            mtype = self.keys.message_type(key) if len(key) <= MAX_KEY_LENGTH else None
            if mtype is None:
                raise MessageError("message", "key", f"{key[:MAX_KEY_LENGTH]!r} is not a data key of this rig")
            if size > max_payload_bytes(mtype):
                raise MessageError(mtype, "payload", f"{size} bytes exceed the limit of {max_payload_bytes(mtype)}")
            data = sample.payload.to_bytes()
            msg = decode(data)
            if not isinstance(msg, KEY_CARRIES[mtype]):
                raise MessageError(msg.TYPE, "type", f"{key} carries {mtype}, not {msg.TYPE}")
            if (
                key not in self.channels
                and key not in self.rig_keys
                and len(self.channels) - self._rig_channels() >= MAX_EXTRA_CHANNELS
            ):
                raise MessageError(mtype, "key", f"more than {MAX_EXTRA_CHANNELS} keys beyond the rig's own: {key} refused")
        except MessageError as exc:
            counts.rejected += 1
            self.log_rejected(key, exc)
            try:
                self._quarantine(key, str(exc), sample, size)
            except OSError as werr:
                self._stop_writing(werr, "write")
            return
        try:
            self._write(key, data, msg, sample)
        except OSError as exc:  # the file, not the message: it may or may not be on disk ...
            counts.accepted += 1
            self._since_mark[key] += 1
            self._stop_writing(exc, "write")  # ... which moves it to dropped if it is not
        except Exception as exc:  # nothing in a validated message should get here; if it does, it is refused
            counts.rejected += 1
            self.log("write_failed", key=key, error=f"{exc.__class__.__name__}: {exc}")
        else:
            counts.accepted += 1
            self._since_mark[key] += 1

    def _rig_keys(self) -> set[str]:
        """The keys this rig's configured actors publish (never capped)."""
        k = self.keys
        keys = {k.leader_joints, k.leader_feedback, k.follower_state, k.follower_cmd_pose, k.episodes}
        for actor in self.config.actors.values():
            keys.add(k.status(actor.name))
            if actor.kind == "follower":
                keys.add(k.follower_camera(actor.params.camera))
        return keys

    def _rig_channels(self) -> int:
        return sum(1 for key in self.channels if key in self.rig_keys or key == REJECTED_TOPIC)

    def _channel(self, topic: str, encoding: str) -> int:
        cid = self.channels.get(topic)
        if cid is None:
            cid = self.writer.register_channel(
                topic=topic, message_encoding="msgpack", schema_id=0, metadata={"encoding": encoding[:128]}
            )
            self.channels[topic] = cid
        return cid

    def _write(self, key: str, data: bytes, msg, sample: zenoh.Sample) -> None:
        cid = self._channel(key, str(sample.encoding))
        h = msg.header
        self.writer.add_message(cid, log_time=time.time_ns(), data=data, publish_time=h.t_ns, sequence=h.seq & 0xFFFFFFFF)
        self.written += 1
        if isinstance(msg, Episode):
            self._episode(msg)
        elif isinstance(msg, (PoseCommand, LeaderJoints, CameraFrame, FollowerSteps)) or (
            isinstance(msg, FollowerState) and ends_tick(msg.step)
        ):
            self.ticks.add(key, h.tick)

    def _quarantine(self, key: str, reason: str, sample: zenoh.Sample, size: int) -> None:
        head = sample.payload.to_bytes()[:REJECTED_HEAD_BYTES] if size <= 4 * 1024 * 1024 else b""
        record = msgpack.packb({"key": key[:MAX_KEY_LENGTH], "error": reason[:300], "size": size, "head": head})
        now = time.time_ns()
        self.writer.add_message(self._channel(REJECTED_TOPIC, "application/msgpack"), log_time=now, data=record, publish_time=now)

    def _episode(self, ep: Episode) -> None:
        self.episode_events.setdefault(ep.episode, set()).add(ep.event)
        self.episode_events.move_to_end(ep.episode)
        if len(self.episode_events) > EPISODES_KEPT:
            self.episode_events.popitem(last=False)
        if ep.event == "start":
            self.open_episodes[ep.episode] = ep
            while len(self.open_episodes) > EPISODES_KEPT:  # starts that never end (a forger's)
                self.open_episodes.pop(next(iter(self.open_episodes)))
            return
        start = self.open_episodes.pop(ep.episode, None)
        if ep.event == "end" and start is not None:
            self.writer.add_metadata(
                f"episode-{ep.episode}",
                {
                    "kind": start.kind,
                    "task": start.task,
                    "speed": str(start.speed),
                    "method": start.method,
                    "iteration": str(start.iteration),
                    "start_ns": str(start.header.t_ns),
                    "end_ns": str(ep.header.t_ns),
                    "start_tick": str(start.header.tick),
                    "end_tick": str(ep.header.tick),
                },
            )

    # --- a full disk -----------------------------------------------------------------------------
    def _flush(self, fsync: bool = False) -> bool:
        """Flush the writer (and fsync); False if the recording has stopped, or stops now."""
        if self.stopped_writing is not None:
            return False
        try:
            self.writer.flush()
            if fsync:
                os.fsync(self.stream.fileno())
        except OSError as exc:
            self._stop_writing(exc, "flush")
            return False
        self._mark, self._written_at_mark, self._since_mark = self.stream.tell(), self.written, Counter()
        return True

    def _stop_writing(self, exc: OSError, during: str) -> None:
        """The file cannot be written (a full disk): stop writing it for good, once."""
        if self.stopped_writing is not None:
            return
        reason = exc.strerror or str(exc)
        full = exc.errno in DISK_FULL_ERRNOS
        self.stopped_writing = f"{'disk full' if full else 'storage failed'}: {self.path}: {reason}"
        _close_quietly(self.stream)  # the writer is never used again: its state is that of a failed write
        lost, size = self._settle_accounts()
        self.log(
            "disk_full" if full else "storage_failed",
            path=str(self.path),
            error=reason,
            errno=errno.errorcode.get(exc.errno, exc.errno),
            during=during,
            written=self.written,
            lost=lost,
            file_bytes=size,
        )
        print(
            f"hasten: {self.name}: {self.path}: {reason}: recording stopped after {self.written} messages;"
            f" {lost} accepted ones did not reach the disk and every message from now on is dropped."
            f" The file is a valid truncated MCAP (hasten recover {self.path} finishes it)",
            file=sys.stderr,
            flush=True,
        )

    def _settle_accounts(self) -> tuple[int, int]:
        """Read the file back from the last flush: the messages accepted since then that are not
        in it move from accepted to dropped, and `written` becomes what the file holds. Returns
        (messages moved, the file's size)."""
        topics = {cid: topic for topic, cid in self.channels.items() if topic != REJECTED_TOPIC}
        found: Counter = Counter()
        size = 0
        try:
            with open(self.path, "rb") as f:
                size = os.fstat(f.fileno()).st_size
                f.seek(self._mark)
                for record in StreamReader(f, skip_magic=True, record_size_limit=size).records:
                    if isinstance(record, Message) and record.channel_id in topics:
                        found[topics[record.channel_id]] += 1
        except (McapError, EOFError, ValueError, struct.error, OSError):
            pass  # the cut (or an unreadable file: then nothing since the flush counts as written)
        moved = 0
        for key, accepted in self._since_mark.items():
            lost = max(0, accepted - found.get(key, 0))
            if lost:
                counts = self._counts_for(key)
                counts.accepted -= lost
                counts.dropped += lost
                moved += lost
        self.written = self._written_at_mark + sum(found.values())
        self._since_mark = Counter()
        return moved, size

    def _not_recorded(self, episode: int) -> RecordingStopped:
        return RecordingStopped(
            f"the recording has stopped ({self.stopped_writing}): episode {episode} is not recorded;"
            " free space on that disk (a restarted recorder writes the next part)"
        )

    # --- @rpc/sync -------------------------------------------------------------------------------
    def _rpc_sync(self, payload: bytes | None) -> dict:
        """What this recorder process recorded of an episode, once it is on disk; an error once
        the recording has stopped (a full disk)."""
        req = decode_sync(payload)
        if self.stopped_writing is not None:
            raise self._not_recorded(req.episode)
        done, answer = threading.Event(), []
        with self._syncs_lock:
            self._syncs.append((req, done, answer))
        if not done.wait(SYNC_WAIT_S):
            raise TimeoutError("the recorder did not get to the sync request")
        if isinstance(answer[0], Exception):
            raise answer[0]
        return answer[0]

    def _answer_syncs(self) -> None:
        with self._syncs_lock:
            syncs, self._syncs = self._syncs, []
        if not syncs:
            return
        self._flush(fsync=True)
        for req, done, answer in syncs:
            if self.stopped_writing is not None:
                answer.append(self._not_recorded(req.episode))
                done.set()
                continue
            events = self.episode_events.get(req.episode, set())
            answer.append(
                {
                    "episode": req.episode,
                    "started": "start" in events,
                    "ended": "end" in events,
                    "aborted": "abort" in events,
                    "counts": self.ticks.counts(req.first_tick, req.end_tick),
                }
            )
            done.set()
