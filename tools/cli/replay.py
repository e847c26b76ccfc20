"""`hasten replay`: a recording republished onto Zenoh with its original timing (or faster), so a
viewer, a dataset writer or a policy can run on recorded data as if the rig were running.

What goes out: every MCAP message of a data key of the config's rig, its payload byte for byte, on
its original key (the recorder's channel topic is the Zenoh key), with the channel's recorded
encoding, in the order the recorder wrote them (its parts in order). Timing: the recorder's
`log_time` is its receive time (wall clock, in every clock mode), so the gaps between consecutive
messages' log times, divided by `--speed`, are the gaps between the puts; `--as-fast-as-possible`
puts in order without waiting. How late each put went out against that schedule is measured and
reported (median / p99 / max).

What never goes out, counted per key with the reason:
- the recorder's own bookkeeping: its quarantine `_rejected` (core/recording.py REJECTED_TOPIC:
  what it refused, never a message of the rig);
- the actors' `<ns>/<actor>/status` (actor_status: the input accounting of processes that are not
  running now; replayed, they would speak for actors that do not exist, and a live recorder's
  accounting would be mixed with a dead one's);
- a topic that is not a data key of the config's rig;
- the keys a follower obeys (`follower/cmd/pose` always; `leader/joints` when a follower's
  `source` is the leader): a replay must never drive an arm. `--commands` sends them, and only when
  every follower of the config runs the `sim` backend (a config with a real arm, or none, is refused).

Nothing is sent before a subscriber has matched every replayed key (up to `--wait` seconds; keys no
one subscribes to are reported), since a Zenoh client drops puts that nobody subscribes to.

The network: the open profile just works (a client or peer per the config's [zenoh]). In the `mtls`
profile a replay needs an identity allowed to publish the rig's data keys, and the ACL
(core/network.py `permissions`) grants that to no operator or viewer, only to the actors that own
each key: the router would drop every put. A replay is refused there rather than borrowing an
actor's certificate (it would then be that actor) or widening the ACL; it needs a role of its own.
"""

from __future__ import annotations

import math
import struct
import sys
import time
from array import array
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

from mcap.exceptions import McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from core.io.mcap import part_paths, read_recording, session_metadata
from core.keys import RigKeys
from core.messages import ENCODING, Episode, MessageError, decode
from core.recording import REJECTED_TOPIC

if TYPE_CHECKING:
    from core.config import LaunchConfig

SKIP_COMMAND = "command: a follower obeys this key (--commands sends it, sim followers only)"
SKIP_BOOKKEEPING = "the recorder's bookkeeping (its quarantine of refused messages)"
SKIP_STATUS = "actor status: the input accounting of the recorded processes, not data"
SKIP_FOREIGN = "not a data key of this config's rig"
DEFAULT_WAIT_S = 5.0
PROGRESS_PERIOD_S = 2.0


@dataclass(frozen=True)
class Record:
    topic: str
    encoding: str
    log_time: int
    data: bytes


def records(path: str | Path) -> Iterator[Record]:
    """Every message of the recording at `path`, in the order the recorder wrote them (its parts
    in order; a part cut off by a kill yields what is complete before the cut)."""
    for part in part_paths(path):
        channels: dict[int, tuple[str, str]] = {}
        with open(part, "rb") as f:
            try:
                for record in StreamReader(f, skip_magic=False).records:
                    if isinstance(record, Channel):
                        channels[record.id] = (record.topic, record.metadata.get("encoding") or ENCODING)
                    elif isinstance(record, Message) and record.channel_id in channels:
                        topic, encoding = channels[record.channel_id]
                        yield Record(topic, encoding, record.log_time, record.data)
            except (McapError, EOFError, ValueError, struct.error):
                continue  # a cut-off record ends this part


def command_keys(config: LaunchConfig) -> set[str]:
    """The keys a follower of `config` obeys, or could: the pose command always, the leader's
    joints when a follower's source is the leader."""
    k = RigKeys(config.rig.namespace)
    out = {k.follower_cmd_pose}
    for actor in config.actors.values():
        if actor.kind == "follower" and actor.params.source == "leader":
            out.add(k.leader_joints)
    return out


def check_commands(config: LaunchConfig) -> None:
    """`--commands` only onto simulated followers: a replay never drives a real arm."""
    followers = [a for a in config.actors.values() if a.kind == "follower"]
    if not followers:
        raise ValueError(
            f"{config.path}: --commands: the config names no follower, so nothing says the arm that obeys these keys"
            ' is simulated; replay commands with a config whose follower has backend = "sim"'
        )
    for a in followers:
        if a.params.backend != "sim":
            raise ValueError(
                f"{config.path}: --commands: follower {a.name!r} has backend {a.params.backend!r}, not 'sim':"
                " a replay never drives a real arm (without --commands the command keys are skipped)"
            )


def check_network(config: LaunchConfig) -> None:
    """Refuse the mtls profile: no identity a replay could honestly be may publish data keys there."""
    if config.zenoh.security == "mtls":
        raise ValueError(
            f'{config.path}: zenoh.security = "mtls": a replay publishes the data keys of the rig, and the ACL'
            " (core/network.py permissions) lets no operator or viewer publish any, only the actor that owns each key;"
            " a replay would need a role of its own, which this rig does not have. Replay on an open-profile"
            " (simulated) rig instead"
        )


def classify(config: LaunchConfig, topic: str, commands: bool) -> str | None:
    """Why `topic` is not replayed, or None if it is."""
    k = RigKeys(config.rig.namespace)
    if topic == REJECTED_TOPIC:
        return SKIP_BOOKKEEPING
    mtype = k.message_type(topic)
    if mtype is None:
        return SKIP_FOREIGN
    if mtype == "actor_status":
        return SKIP_STATUS
    if topic in command_keys(config) and not commands:
        return SKIP_COMMAND
    return None


def episode_window(path: str | Path, episode: int) -> dict:
    """The episode `episode` (its id) of the recording: its entry in `read_recording().episodes`."""
    rec = read_recording(path)
    found = [e for e in rec.episodes if e["episode"] == episode]
    if not found:
        have = ", ".join(str(e["episode"]) for e in rec.episodes) or "none"
        why = " (it was aborted and run again as a later episode)" if any(e["episode"] == episode for e in rec.aborted) else ""
        raise ValueError(f"{path}: no episode {episode}{why}; episodes: {have}")
    return found[0]


def _marker(rec: Record, episodes_key: str, episode: int, event: str, t_ns: int | None) -> bool:
    if rec.topic != episodes_key or t_ns is None:
        return False
    try:
        msg = decode(rec.data)
    except MessageError:
        return False
    return isinstance(msg, Episode) and msg.episode == episode and msg.event == event and msg.header.t_ns == t_ns


def selected(path: str | Path, keys: RigKeys, window: dict | None, counts: dict) -> Iterator[Record]:
    """The recording's messages, or only those from the episode's start marker to its end marker
    (both included; an unfinished episode: to the end). Counts what lies outside in `counts`."""
    inside = window is None
    for rec in records(path):
        if not inside:
            if _marker(rec, keys.episodes, window["episode"], "start", window["start_ns"]):
                inside = True
            else:
                counts["outside_episode"] += 1
                continue
        yield rec
        if window is not None and _marker(rec, keys.episodes, window["episode"], "end", window["end_ns"]):
            return  # what follows the end marker is not read


def _percentile(sorted_values: list[float], q: float) -> float:
    if not sorted_values:
        return 0.0
    i = min(len(sorted_values) - 1, max(0, math.ceil(q * len(sorted_values)) - 1))
    return sorted_values[i]


def replay(
    config: LaunchConfig,
    path: str | Path,
    *,
    episode: int | None = None,
    speed: float = 1.0,
    as_fast_as_possible: bool = False,
    commands: bool = False,
    host: str | None = None,
    wait_s: float = DEFAULT_WAIT_S,
    progress: TextIO = sys.stderr,
) -> dict[str, Any]:
    """Republish the recording at `path` (see the module's docstring); the report."""
    path = Path(path)
    if not part_paths(path):
        raise FileNotFoundError(f"{path}: no such file")
    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"--speed must be a positive number, not {speed}")
    check_network(config)
    if commands:
        check_commands(config)
    meta = session_metadata(path) or {}
    ns = config.rig.namespace
    if meta.get("namespace") and meta["namespace"] != ns:
        raise ValueError(
            f"{path}: recorded on namespace {meta['namespace']!r}, the config's is {ns!r}:"
            " a replay publishes on the recorded keys, so give it the config of the rig that was recorded"
        )
    keys = RigKeys(ns)
    window = episode_window(path, episode) if episode is not None else None

    # The keys that will go out, from the channel table, so that every one has a subscriber first.
    topics: dict[str, str] = {}
    for part in part_paths(path):
        with open(part, "rb") as f:
            try:
                for record in StreamReader(f, skip_magic=False).records:
                    if isinstance(record, Channel):
                        topics.setdefault(record.topic, record.metadata.get("encoding") or ENCODING)
            except (McapError, EOFError, ValueError, struct.error):
                pass
    reasons = {t: classify(config, t, commands) for t in topics}
    sending = [t for t, why in reasons.items() if why is None]

    import zenoh

    from actors.runtime import open_session
    from core.network import Identity

    zenoh.init_log_from_env_or("error")
    session = open_session(config, Identity("operator", "replay"), host)
    counts: dict[str, int] = {"outside_episode": 0}
    sent: dict[str, int] = {}
    skipped: dict[str, dict[str, Any]] = {}
    lateness_us = array("d")
    sent_bytes = 0
    first_log = last_log = None
    try:
        qos = dict(congestion_control=zenoh.CongestionControl.BLOCK, express=not as_fast_as_possible)
        pubs = {t: session.declare_publisher(t, encoding=zenoh.Encoding(topics[t]), **qos) for t in sending}
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and not all(p.matching_status.matching for p in pubs.values()):
            time.sleep(0.02)
        unmatched = sorted(t for t, p in pubs.items() if not p.matching_status.matching)
        if unmatched:
            print(f"replay: no subscriber after {wait_s:g} s on {', '.join(unmatched)}", file=progress, flush=True)
        mode = "as fast as possible" if as_fast_as_possible else f"at {speed:g}x"
        what = f"episode {episode}" if episode is not None else "the whole recording"
        print(f"replay: {path}: {what} {mode}, {len(sending)} keys", file=progress, flush=True)

        t0 = base = None
        latest_log = 0
        next_progress = time.monotonic() + PROGRESS_PERIOD_S
        for rec in selected(path, keys, window, counts):
            if rec.topic not in reasons:  # a channel the table did not list (a cut-off part)
                reasons[rec.topic] = classify(config, rec.topic, commands)
            why = reasons[rec.topic]
            if why is not None:
                entry = skipped.setdefault(rec.topic, {"count": 0, "reason": why})
                entry["count"] += 1
                continue
            latest_log = max(latest_log, rec.log_time)  # a wall clock stepped back never reorders
            if t0 is None:
                t0 = time.monotonic_ns()
                first_log = base = latest_log
            last_log = latest_log
            if not as_fast_as_possible:
                target = t0 + (latest_log - base) / speed
                wait = (target - time.monotonic_ns()) / 1e9
                if wait > 0:
                    time.sleep(wait)
                lateness_us.append((time.monotonic_ns() - target) / 1e3)
            pub = pubs.get(rec.topic)
            if pub is None:
                pub = pubs[rec.topic] = session.declare_publisher(rec.topic, encoding=zenoh.Encoding(rec.encoding), **qos)
            pub.put(rec.data)
            sent[rec.topic] = sent.get(rec.topic, 0) + 1
            sent_bytes += len(rec.data)
            if time.monotonic() >= next_progress:
                next_progress += PROGRESS_PERIOD_S
                print(f"replay: {sum(sent.values())} sent", file=progress, flush=True)
        t_end = time.monotonic_ns()
    finally:
        session.close()
    duration_s = (t_end - t0) / 1e9 if t0 is not None else 0.0
    span_s = (last_log - first_log) / 1e9 if first_log is not None else 0.0
    late = sorted(lateness_us)
    lateness = None
    if not as_fast_as_possible and late:
        lateness = {
            "median_ms": round(_percentile(late, 0.5) / 1e3, 4),
            "p99_ms": round(_percentile(late, 0.99) / 1e3, 4),
            "max_ms": round(late[-1] / 1e3, 4),
        }
    report = {
        "recording": str(path),
        "episode": episode,
        "speed": None if as_fast_as_possible else speed,
        "as_fast_as_possible": as_fast_as_possible,
        "commands": commands,
        "sent": dict(sorted(sent.items())),
        "sent_total": sum(sent.values()),
        "sent_bytes": sent_bytes,
        "skipped": dict(sorted(skipped.items())),
        "skipped_total": sum(e["count"] for e in skipped.values()),
        "outside_episode": counts["outside_episode"] if episode is not None else 0,
        "unmatched_keys": unmatched,
        "recorded_span_s": round(span_s, 6),
        "duration_s": round(duration_s, 6),
        "lateness": lateness,
    }
    return report


def report_text(r: dict) -> str:
    """The report for people."""
    lines = [f"{r['recording']}: sent {r['sent_total']} messages ({r['sent_bytes']} bytes) in {r['duration_s']:.3f} s"]
    lines[0] += f" (recorded span {r['recorded_span_s']:.3f} s)"
    for key, n in r["sent"].items():
        lines.append(f"  sent     {n:>8}  {key}")
    for key, e in r["skipped"].items():
        lines.append(f"  skipped  {e['count']:>8}  {key}: {e['reason']}")
    if r["outside_episode"]:
        lines.append(f"  outside episode {r['episode']}: {r['outside_episode']} messages")
    if r["unmatched_keys"]:
        lines.append(f"  no subscriber when it started: {', '.join(r['unmatched_keys'])}")
    if r["lateness"]:
        late = r["lateness"]
        lines.append(f"  lateness  median {late['median_ms']:.3f} ms  p99 {late['p99_ms']:.3f} ms  max {late['max_ms']:.3f} ms")
    return "\n".join(lines)
