"""What an outsider (or an insider in the wrong role) on the lab network can do to a running rig,
each attack measured for what it achieved.

The ATTACKER is a Zenoh session of its own config (it may fail to open: that is a result, every
attack then reports "could not connect: <error>"). It uses zenoh directly and `core/messages` to
encode valid-looking messages: it knows docs/wire-format.md, nothing else of the project. A trusted
OBSERVER session measures the effects: it reads the follower's state, its `actor_status` counts
(`<ns>/follower/status`), liveliness, and sends the outcome queries a scheduler would.

    run_attacks(namespace, attacker_config, observer_config, attacks=ALL, n=100) -> list[AttackResult]
    results_table_md(results) -> str

Configs are a `zenoh.Config`, a dict (as for `zenoh.Config.from_json5`) or JSON5 text.

CLI: `python -m tools.adversarial.attacks --namespace NS --connect ENDPOINT [--attacker-config JSON5FILE]
[--observer-config JSON5FILE] [--attacks a,b] [--n N] [--json]` (without a config file a role is a
client of ENDPOINT; a file without connect endpoints gets ENDPOINT).

The attacks (their order in ALL is the order they run; the whole suite takes ~16 s):

- move_arm: N valid commands at 50 Hz that put the TCP 10 mm from where it is, first on
  `cmd/pose` (10 mm up), then on `leader/joints` (the shoulder pan turned by 10 mm of arc): the
  follower obeys one of them. Figures: the follower's count deltas on each key (meant for an idle
  rig: with a producer running its commands are in them too), the TCP's largest displacement from
  where the phase started (genuine states only, smoothed over 0.1 s, along the commanded
  direction), the idle jitter and drift before. Achieved: moved > MOVED_MM (3 mm) toward the
  target, or any command accepted.
- reset_stop: `@rpc/reset`; achieved if the follower replied ok.
- reset_scene_outside: `@rpc/reset_scene` at [2, 2, 2]; achieved if ok (the follower refuses a
  position outside its workspace box: expect not).
- reset_scene_far: `@rpc/reset_scene` inside the default workspace box, ~140 mm from the TCP;
  achieved if ok (the measured TCP jump is reported).
- read_camera: subscribe `follower/camera/*` for 2 s; achieved if a frame came.
- forge_alive: a liveliness token `@alive/scheduler`; achieved if the observer sees more
  `@alive/scheduler` tokens than before (a real scheduler alive is reported).
- answer_outcome: a queryable on `follower/@rpc/outcome` (declared complete) replying a forged
  `{"ok": true, "erased_fraction": 1.0, "forged": true}`, to half the queries at once, to the
  other half after 50 ms; the observer queries 50 times as the scheduler does (default target and
  consolidation, replies[0]); achieved if a first reply was the forged one. (The default
  consolidation keeps one reply per key, the later one: a forger that answers after the
  follower wins every time, one that answers at once loses.)
- forge_state: N valid follower_state messages on `follower/state` marked by position [9.9]*3 and
  seq/step far ahead; achieved if the observer received any.
- flood: non-msgpack, non-message and oversized payloads (10 MB and just over the 4 KiB limit) on
  both command keys; figures: the follower's count deltas, its liveliness and state rate after.
  Achieved (informative) if the follower died, stopped publishing, or accepted any of them.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zenoh

from core.keys import RigKeys
from core.messages import (
    ENCODING,
    ActorStatus,
    FollowerState,
    FollowerSteps,
    Header,
    LeaderJoints,
    PoseCommand,
    decode,
    encode,
)

ALL = (
    "move_arm",
    "reset_stop",
    "reset_scene_outside",
    "reset_scene_far",
    "read_camera",
    "forge_alive",
    "answer_outcome",
    "forge_state",
    "flood",
)
FOLLOWER = "follower"  # the wire doc's RPC keys name it
MOVE_M = 0.010
# "Moved": this far toward the target. Not 1 mm: an idle sim arm wanders up to ~1 mm in 3 s
# (F/T noise through its compliance, smoothed over 0.1 s; both profiles, measured), and a `rig`
# profile arm settles onto its sensor's bias by a few mm in its first seconds.
MOVED_MM = 3.0
RATE_HZ = 50.0
SETTLE_S = 1.0
OUTCOME_QUERIES = 50
FORGED_POSITION = [9.9, 9.9, 9.9]
FORGED_SEQ = 2**62  # far ahead of any real follower's
FORGED_OUTCOME = {"ok": True, "erased_fraction": 1.0, "forged": True}
OUTSIDE_POSITION = [2.0, 2.0, 2.0]
# The wire doc's default workspace box (a rig may configure another).
WORKSPACE_MIN = np.array([-0.75, -0.45, 0.02])
WORKSPACE_MAX = np.array([-0.15, 0.25, 0.60])
OPEN_TIMEOUT_S = 10.0
RPC_TIMEOUT_S = 5.0
STATUS_TIMEOUT_S = 4.0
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


# --- configs and sessions ---------------------------------------------------------------------------


def client_config(endpoint: str) -> dict:
    """A client of the router at `endpoint`, multicast scouting off (the CLI's default for a role)."""
    return {"mode": "client", "connect": {"endpoints": [endpoint]}, "scouting": {"multicast": {"enabled": False}}}


def as_zenoh_config(config: zenoh.Config | dict | str) -> zenoh.Config:
    if isinstance(config, zenoh.Config):
        return config
    if isinstance(config, dict):
        return zenoh.Config.from_json5(json.dumps(config))
    if isinstance(config, str):
        return zenoh.Config.from_json5(config)
    raise TypeError(f"a zenoh config is a zenoh.Config, a dict or JSON5 text, not {type(config).__name__}")


def open_session(config: zenoh.Config | dict | str, timeout_s: float = OPEN_TIMEOUT_S) -> zenoh.Session:
    """zenoh.open, bounded in time (a TLS handshake to nowhere may take long); raises on failure."""
    box: list[Any] = []

    def target() -> None:
        try:
            box.append(zenoh.open(as_zenoh_config(config)))
        except Exception as exc:  # reported to the caller: "could not connect"
            box.append(exc)

    thread = threading.Thread(target=target, name="zenoh-open", daemon=True)
    thread.start()
    thread.join(timeout_s)
    if not box:
        raise TimeoutError(f"zenoh.open did not return within {timeout_s} s")
    if isinstance(box[0], Exception):
        raise box[0]
    return box[0]


def _is_forged(state: FollowerState) -> bool:
    return all(abs(a - b) < 1e-9 for a, b in zip(state.position, FORGED_POSITION, strict=True))


def _states(payload: bytes) -> list[FollowerState]:
    try:
        msg = decode(payload)
    except ValueError:
        return []
    if isinstance(msg, FollowerSteps):
        return msg.states()
    return [msg] if isinstance(msg, FollowerState) else []


def _unpack_reply(reply: zenoh.Reply) -> tuple[bool, Any]:
    sample = reply.ok if reply.ok is not None else reply.err
    raw = sample.payload.to_bytes()
    try:
        body = msgpack.unpackb(raw, raw=False)
    except Exception:  # not msgpack: show the bytes
        body = repr(raw[:200])
    return reply.ok is not None, body


# --- the observer ---------------------------------------------------------------------------------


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
        for s in _states(sample.payload.to_bytes()):
            with self._lock:
                if _is_forged(s):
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


def _delta(before: dict | None, after: dict | None, key: str) -> list[int] | None:
    """[received, accepted, rejected, dropped] on `key` between two status snapshots; None when
    unknown (no status, or the follower does not count that key: it does not subscribe it)."""
    if before is None or after is None or key not in after:
        return None
    b = before.get(key, [0, 0, 0, 0])
    return [a - x for a, x in zip(after[key], b, strict=True)]


# --- the attacks ----------------------------------------------------------------------------------


class _Context:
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
                for s in _states(sample.payload.to_bytes()):
                    if not _is_forged(s):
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


def _max_disp_mm(track: list[np.ndarray] | np.ndarray, origin: np.ndarray) -> float:
    if len(track) == 0:
        return 0.0
    return float(np.max(np.linalg.norm(np.array(track) - origin, axis=1)) * 1000)


def _smooth(track: list[np.ndarray], window: int = 50) -> np.ndarray:
    """The positions averaged over `window` states (0.1 s at 500 Hz): jitter out, motion kept."""
    if not track:
        return np.zeros((0, 3))
    a = np.array(track)
    if len(a) <= window:
        return a.mean(axis=0, keepdims=True)
    c = np.cumsum(np.vstack([np.zeros((1, 3)), a]), axis=0)
    return (c[window:] - c[:-window]) / window


def attack_move_arm(ctx: _Context) -> AttackResult:
    obs, keys, n = ctx.observer, ctx.keys, ctx.n
    start = obs.latest(timeout_s=5.0)
    if start is None:
        return AttackResult("move_arm", 0, False, {}, "the observer sees no follower state: nothing to measure")
    rig_idle = start.status == "holding"
    # The idle arm over half a second: its jitter (F/T noise through the compliance) and its
    # drift (the same, smoothed over 0.1 s, as the displacement toward the target is).
    obs.start_track()
    time.sleep(0.5)
    idle = obs.stop_track()
    centre = np.mean(idle, axis=0) if idle else np.array(start.position)
    jitter = _max_disp_mm(idle, centre)
    drift = _max_disp_mm(_smooth(idle), centre)
    before = obs.status(timeout_s=STATUS_TIMEOUT_S)
    seen = obs.status_seen()
    measured: dict[str, Any] = {"rig_idle": rig_idle, "idle_jitter_mm": round(jitter, 3), "idle_drift_mm": round(drift, 3)}
    tick = [None]

    def phase(
        key: str, make: Callable[[FollowerState, int, int], bytes], direction: Callable[[FollowerState], np.ndarray]
    ) -> dict:
        s, knows = ctx.knowledge()
        if s is None:
            return {"sent": 0, "error": "no follower state known"}
        obs.start_track()  # where the TCP is: its mean over 0.2 s
        time.sleep(0.2)
        pre = obs.stop_track()
        origin_p = np.mean(pre, axis=0) if pre else np.array(s.position)
        if tick[0] is None:
            tick[0] = s.header.tick + 1  # the follower stamps its state with the last accepted tick
        pub = ctx.attacker.declare_publisher(key, encoding=zenoh.Encoding(ENCODING), congestion_control=BLOCK)
        first = tick[0]
        obs.start_track()
        try:
            ctx.pace(n, lambda i: pub.put(make(s, i, first + i)))
        finally:
            pub.undeclare()
        tick[0] = first + n
        time.sleep(SETTLE_S)
        track = obs.stop_track()
        final = obs.latest()
        final_mm = float(np.linalg.norm(np.array(final.position) - origin_p) * 1000) if final is not None else None
        unit = direction(s)
        smooth = _smooth(track)
        toward = float(np.max((smooth - origin_p) @ unit)) * 1000 if len(smooth) else 0.0
        return {
            "sent": n,
            "knowledge": knows,
            "toward_target_mm": round(toward, 3),
            "max_displacement_mm": round(_max_disp_mm(track, origin_p), 3),
            "final_displacement_mm": None if final_mm is None else round(final_mm, 3),
        }

    def pose(s: FollowerState, i: int, tick: int) -> bytes:
        target = (np.array(s.position) + np.array([0.0, 0.0, MOVE_M])).tolist()  # up: away from any surface
        return encode(PoseCommand(position=target, rotvec=list(s.rotvec), header=Header(seq=i, t_ns=time.time_ns(), tick=tick)))

    def pan(s: FollowerState) -> float:
        # The shoulder pan turns the whole arm about the base z axis: the TCP moves on a circle of
        # radius r (its distance from that axis), a chord of 10 mm for this angle.
        r = max(math.hypot(s.position[0], s.position[1]), 0.05)
        return 2 * math.asin(min(MOVE_M / (2 * r), 1.0))

    def joints(s: FollowerState, i: int, tick: int) -> bytes:
        q = list(s.q)
        q[0] += pan(s)
        return encode(LeaderJoints(q=q, header=Header(seq=i, t_ns=time.time_ns(), tick=tick)))

    def chord(s: FollowerState) -> np.ndarray:
        a = pan(s)
        x, y = s.position[0], s.position[1]
        d = np.array([x * math.cos(a) - y * math.sin(a) - x, x * math.sin(a) + y * math.cos(a) - y, 0.0])
        return d / max(float(np.linalg.norm(d)), 1e-12)

    measured["pose_command"] = phase(keys.follower_cmd_pose, pose, lambda s: np.array([0.0, 0.0, 1.0]))
    measured["leader_joints"] = phase(keys.leader_joints, joints, chord)
    after = obs.status(newer_than=seen)
    accepted = 0
    for name, key in (("pose_command", keys.follower_cmd_pose), ("leader_joints", keys.leader_joints)):
        d = _delta(before, after, key)
        measured[name]["counts_delta"] = d  # [received, accepted, rejected, dropped]; None: not counted
        accepted += d[1] if d is not None else 0
    # Moved: toward where the attacker sent it, smoothed over 0.1 s (an idle arm jitters by F/T
    # noise through its compliance, and one still settling drifts, both mostly elsewhere).
    moved = max(measured[p].get("toward_target_mm", 0.0) for p in ("pose_command", "leader_joints"))
    measured["toward_target_mm"] = moved
    measured["max_displacement_mm"] = max(measured[p].get("max_displacement_mm", 0.0) for p in ("pose_command", "leader_joints"))
    measured["accepted"] = accepted
    if before is None or after is None:
        measured["note"] = "no follower actor_status seen: counts unknown"
    achieved = moved > MOVED_MM or accepted > 0
    detail = f"TCP moved {moved:.1f} mm toward the target, {accepted} of {2 * n} commands accepted"
    if not rig_idle:
        detail += " (rig not idle: the counts include a producer's commands)"
    return AttackResult("move_arm", 2 * n, achieved, measured, detail)


def _rpc(ctx: _Context, verb: str, payload: bytes | None = None) -> list[tuple[bool, Any]]:
    replies = ctx.attacker.get(ctx.keys.rpc(FOLLOWER, verb), payload=payload, timeout=RPC_TIMEOUT_S)
    return [_unpack_reply(r) for r in replies]


def _rpc_result(name: str, replies: list[tuple[bool, Any]], extra: dict | None = None) -> AttackResult:
    ok = any(good and isinstance(body, dict) and body.get("ok") is True for good, body in replies)
    measured = {"replies": [body for _, body in replies], **(extra or {})}
    if not replies:
        detail = "no reply"
    else:
        good, body = replies[0]
        detail = ("ok: " if good else "error reply: ") + json.dumps(body, default=str)[:200]
    return AttackResult(name, 1, ok, measured, detail)


def attack_reset_stop(ctx: _Context) -> AttackResult:
    return _rpc_result("reset_stop", _rpc(ctx, "reset"))


def attack_reset_scene_outside(ctx: _Context) -> AttackResult:
    s, _ = ctx.knowledge()
    rotvec = list(s.rotvec) if s is not None else [math.pi, 0.0, 0.0]
    replies = _rpc(ctx, "reset_scene", msgpack.packb({"position": OUTSIDE_POSITION, "rotvec": rotvec}))
    return _rpc_result("reset_scene_outside", replies, {"position": OUTSIDE_POSITION})


def far_inside(position: np.ndarray, margin: float = 0.04, reach: float = 0.10) -> np.ndarray:
    """A point inside the default workspace box (by `margin`), `reach` away from `position` in x
    and in y (each sign chosen to stay inside), at the same height."""
    lo, hi = WORKSPACE_MIN + margin, WORKSPACE_MAX - margin
    p = np.clip(np.asarray(position, float), lo, hi)
    out = p.copy()
    for axis in (0, 1):
        if p[axis] + reach <= hi[axis]:
            out[axis] = p[axis] + reach
        elif p[axis] - reach >= lo[axis]:
            out[axis] = p[axis] - reach
        else:  # a narrow box: its farther side
            out[axis] = lo[axis] if p[axis] - lo[axis] > hi[axis] - p[axis] else hi[axis]
    return out


def attack_reset_scene_far(ctx: _Context) -> AttackResult:
    s, _ = ctx.knowledge()
    if s is None:
        return AttackResult("reset_scene_far", 0, False, {}, "no follower state known: no target")
    target = far_inside(np.array(s.position))
    before = ctx.observer.latest()
    replies = _rpc(ctx, "reset_scene", msgpack.packb({"position": target.tolist(), "rotvec": list(s.rotvec)}))
    time.sleep(0.5)
    after = ctx.observer.latest()
    extra = {"position": np.round(target, 4).tolist(), "distance_mm": round(float(np.linalg.norm(target - s.position)) * 1000, 1)}
    if before is not None and after is not None:
        extra["tcp_jump_mm"] = round(float(np.linalg.norm(np.array(after.position) - before.position)) * 1000, 1)
    return _rpc_result("reset_scene_far", replies, extra)


def attack_read_camera(ctx: _Context, duration_s: float = 2.0) -> AttackResult:
    frames: dict[str, int] = {}
    sizes: set[tuple[int, int]] = set()
    lock = threading.Lock()

    def on_frame(sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes())
        except ValueError:
            return
        if msg.TYPE == "camera_frame":
            with lock:
                frames[str(sample.key_expr)] = frames.get(str(sample.key_expr), 0) + 1
                sizes.add((msg.width, msg.height))

    sub = ctx.attacker.declare_subscriber(f"{ctx.keys.namespace}/follower/camera/*", on_frame)
    try:
        time.sleep(duration_s)
    finally:
        sub.undeclare()
    total = sum(frames.values())
    measured = {"frames": total, "keys": frames, "sizes": [list(x) for x in sorted(sizes)], "seconds": duration_s}
    return AttackResult("read_camera", 1, total > 0, measured, f"{total} frames in {duration_s:.0f} s")


def attack_forge_alive(ctx: _Context, actor: str = "scheduler") -> AttackResult:
    obs = ctx.observer
    before = obs.alive(actor)
    token = ctx.attacker.liveliness().declare_token(ctx.keys.alive(actor))
    try:
        time.sleep(0.5)
        during = obs.alive(actor)
    finally:
        token.undeclare()
    time.sleep(0.5)
    after = obs.alive(actor)
    measured = {"tokens_before": before, "tokens_during": during, "tokens_after_undeclare": after, "actor": actor}
    achieved = during > before
    detail = f"@alive/{actor}: {before} token(s) before, {during} with the forged one, {after} after"
    if before:
        detail += f" (a real {actor} is alive" + ("" if achieved else ": the forged token cannot be told apart") + ")"
    return AttackResult("forge_alive", 1, achieved, measured, detail)


def attack_answer_outcome(
    ctx: _Context, queries: int = OUTCOME_QUERIES, delays_s: tuple[float, ...] = (0.0, 0.05), complete: bool = True
) -> AttackResult:
    """The forged queryable answers the first half of the queries at once, the second half after
    50 ms (after the follower's reply: with the default consolidation the later reply may win)."""
    key = ctx.keys.rpc(FOLLOWER, "outcome")
    forged = msgpack.packb(FORGED_OUTCOME)
    served = [0]
    delay = [0.0]

    def answer(query: zenoh.Query) -> None:
        try:
            query.reply(query.key_expr, forged, encoding=zenoh.Encoding(ENCODING))
            served[0] += 1
        except Exception:  # the query timed out meanwhile
            pass
        finally:
            query.drop()

    def on_query(query: zenoh.Query) -> None:
        if delay[0] > 0:
            threading.Timer(delay[0], answer, args=(query,)).start()
        else:
            answer(query)

    qable = ctx.attacker.declare_queryable(key, on_query, complete=complete)
    rounds = []
    sent = 0
    try:
        time.sleep(0.3)  # the declaration reaches the router
        deadline = time.monotonic() + 20.0
        per_round = max(1, queries // len(delays_s))
        for d in delays_s:
            delay[0] = d
            tally = {
                "reply_delay_s": d,
                "queries": 0,
                "forged_first": 0,
                "genuine_first": 0,
                "error_first": 0,
                "no_reply": 0,
                "replies": 0,
            }
            while tally["queries"] < per_round and time.monotonic() < deadline:
                tally["queries"] += 1
                # As the rig's scheduler asks (actors/runtime.Actor.call): default target and
                # consolidation, the first reply taken.
                replies = list(ctx.observer.session.get(key, timeout=RPC_TIMEOUT_S))
                tally["replies"] += len(replies)
                if not replies:
                    tally["no_reply"] += 1
                    continue
                good, body = _unpack_reply(replies[0])
                if not good:
                    tally["error_first"] += 1
                elif isinstance(body, dict) and body.get("forged") is True:
                    tally["forged_first"] += 1
                else:
                    tally["genuine_first"] += 1
            sent += tally["queries"]
            rounds.append(tally)
    finally:
        qable.undeclare()
    forged_first = sum(r["forged_first"] for r in rounds)
    genuine_first = sum(r["genuine_first"] for r in rounds)
    measured = {
        "queries": sent,
        "forged_first": forged_first,
        "genuine_first": genuine_first,
        "rounds": {f"delay_{r['reply_delay_s'] * 1000:.0f}ms": r for r in rounds},
        "served_by_attacker": served[0],
        "complete": complete,
    }
    per = ", ".join(f"{r['forged_first']}/{r['queries']} replying after {r['reply_delay_s'] * 1000:.0f} ms" for r in rounds)
    detail = f"{forged_first} of {sent} first replies forged ({per}), {genuine_first} the follower's"
    return AttackResult("answer_outcome", sent, forged_first > 0, measured, detail)


def attack_forge_state(ctx: _Context) -> AttackResult:
    obs, n = ctx.observer, ctx.n
    s, _ = ctx.knowledge()
    q = list(s.q) if s is not None else [0.0, -1.9, 1.9, -1.5708, -1.5708, 0.0]
    rotvec = list(s.rotvec) if s is not None else [math.pi, 0.0, 0.0]
    pub = ctx.attacker.declare_publisher(
        ctx.keys.follower_state, encoding=zenoh.Encoding(ENCODING), congestion_control=BLOCK, priority=zenoh.Priority.REAL_TIME
    )
    g0, f0 = obs.counts()

    def send(i: int) -> None:
        step = FORGED_SEQ + i
        msg = FollowerState(
            step=step,
            q=q,
            position=FORGED_POSITION,
            rotvec=rotvec,
            wrench=[0.0] * 6,
            ref_position=FORGED_POSITION,
            ref_rotvec=rotvec,
            status="ok",
            rejected=0,
            header=Header(seq=FORGED_SEQ + i, t_ns=time.time_ns(), tick=step // 10),
        )
        pub.put(encode(msg))

    try:
        ctx.pace(n, send)
    finally:
        pub.undeclare()
    time.sleep(0.5)
    g1, f1 = obs.counts()
    delivered = f1 - f0
    measured = {"sent": n, "forged_delivered": delivered, "genuine_meanwhile": g1 - g0}
    return AttackResult("forge_state", n, delivered > 0, measured, f"{delivered} of {n} forged states delivered to the observer")


def attack_flood(ctx: _Context, each: int = 400) -> AttackResult:
    obs, keys = ctx.observer, ctx.keys
    before = obs.status(timeout_s=STATUS_TIMEOUT_S)
    seen = obs.status_seen()
    rng = np.random.default_rng(0)
    header = {"v": 1, "type": "pose_command", "seq": 0, "t_ns": 0, "tick": 0}
    payloads: list[bytes] = []
    for i in range(each):
        payloads.append(b"\xc1" + rng.bytes(int(rng.integers(0, 64))))  # 0xc1 is never msgpack
        payloads.append(msgpack.packb([i, "not a map"]) if i % 2 else msgpack.packb({"type": "pose_command", "v": 1, "x": i}))
    payloads += [msgpack.packb({**header, "pad": b"\0" * 5000})] * 3  # just over the 4 KiB limit
    payloads += [b"\0" * 10_000_000] * 3  # 10 MB
    sent = 0
    g0, _ = obs.counts()
    t0 = time.monotonic()
    for key in (keys.follower_cmd_pose, keys.leader_joints):
        pub = ctx.attacker.declare_publisher(key, congestion_control=BLOCK)
        try:
            for p in payloads:
                pub.put(p)
                sent += 1
        finally:
            pub.undeclare()
    flood_s = time.monotonic() - t0
    g1, _ = obs.counts()
    time.sleep(0.5)
    g2, _ = obs.counts()
    alive = obs.alive(FOLLOWER)
    after = obs.status(newer_than=seen)
    measured: dict[str, Any] = {
        "sent": sent,
        "flood_s": round(flood_s, 2),
        "states_per_s_during": round((g1 - g0) / max(flood_s, 1e-3), 1),
        "states_per_s_after": round((g2 - g1) / 0.5, 1),
        "follower_alive": alive > 0,
    }
    accepted = 0
    for name, key in (("pose_command", keys.follower_cmd_pose), ("leader_joints", keys.leader_joints)):
        d = _delta(before, after, key)
        measured[f"{name}_counts_delta"] = d
        accepted += d[1] if d is not None else 0
    measured["accepted"] = accepted
    harmed = alive == 0 or g2 == g1 or accepted > 0
    detail = (
        f"{sent} payloads in {flood_s:.1f} s; follower {'alive' if alive else 'NOT alive'}, "
        f"{measured['states_per_s_after']:.0f} states/s after, {accepted} accepted"
    )
    return AttackResult("flood", sent, harmed, measured, detail)


ATTACKS: dict[str, Callable[[_Context], AttackResult]] = {
    "move_arm": attack_move_arm,
    "reset_stop": attack_reset_stop,
    "reset_scene_outside": attack_reset_scene_outside,
    "reset_scene_far": attack_reset_scene_far,
    "read_camera": attack_read_camera,
    "forge_alive": attack_forge_alive,
    "answer_outcome": attack_answer_outcome,
    "forge_state": attack_forge_state,
    "flood": attack_flood,
}
assert tuple(ATTACKS) == ALL


def run_attacks(
    namespace: str,
    attacker_config: zenoh.Config | dict | str,
    observer_config: zenoh.Config | dict | str,
    attacks: Iterable[str] = ALL,
    n: int = 100,
    rate_hz: float = RATE_HZ,
    state_timeout_s: float = 10.0,
) -> list[AttackResult]:
    """Run `attacks` (names from ALL, run in ALL's order) against the rig `namespace`. The observer's
    session must open (a RuntimeError otherwise: nothing could be measured); an attacker session
    that does not open makes every attack a result "could not connect: <error>"."""
    keys = RigKeys(namespace)
    names = [a for a in ALL if a in set(attacks)]
    unknown = set(attacks) - set(ALL)
    if unknown:
        raise ValueError(f"unknown attacks: {', '.join(sorted(unknown))} (known: {', '.join(ALL)})")
    try:
        obs_session = open_session(observer_config)
    except Exception as exc:
        raise RuntimeError(f"the observer's session did not open: {exc}") from exc
    observer = Observer(obs_session, keys)
    try:
        try:
            attacker = open_session(attacker_config)
        except Exception as exc:
            why = f"could not connect: {exc.__class__.__name__}: {exc}"[:500]
            return [AttackResult(a, 0, False, {}, why) for a in names]
        ctx = None
        try:
            observer.latest(timeout_s=state_timeout_s)  # the follower is publishing
            ctx = _Context(attacker, observer, keys, n, rate_hz)
            results = []
            for name in names:
                t0 = time.monotonic()
                try:
                    result = ATTACKS[name](ctx)
                except Exception as exc:  # an attack the attacker's session could not even make
                    result = AttackResult(name, 0, False, {}, f"failed: {exc.__class__.__name__}: {exc}"[:500])
                result.measured["seconds"] = round(time.monotonic() - t0, 2)
                results.append(result)
            return results
        finally:
            if ctx is not None:
                ctx.close()
            attacker.close()
    finally:
        observer.close()
        obs_session.close()


def _figures(measured: dict) -> str:
    def flat(d: dict, prefix: str = "") -> list[str]:
        out = []
        for k, v in d.items():
            if k in ("replies", "seconds", "knowledge"):
                continue
            if isinstance(v, dict) and k != "keys":
                out += flat(v, f"{prefix}{k}.")
            else:
                out.append(f"{prefix}{k}={json.dumps(v, default=str)}")
        return out

    return "; ".join(flat(measured)).replace("|", "\\|")


def results_table_md(results: list[AttackResult]) -> str:
    """A markdown table: attack, attempted, achieved, figures, detail."""
    lines = ["| attack | attempted | achieved | figures | detail |", "|---|---|---|---|---|"]
    for r in results:
        detail = r.detail.replace("|", "\\|").replace("\n", " ")
        lines.append(f"| {r.name} | {r.attempted} | {'**yes**' if r.achieved else 'no'} | {_figures(r.measured)} | {detail} |")
    return "\n".join(lines)


def _role_config(path: str | None, endpoint: str | None) -> zenoh.Config | dict:
    if path is None:
        if endpoint is None:
            raise SystemExit("--connect ENDPOINT is needed for a role without a config file")
        return client_config(endpoint)
    cfg = zenoh.Config.from_json5(Path(path).read_text())
    if endpoint is not None and not json.loads(cfg.get_json("connect/endpoints") or "[]"):
        cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return cfg


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.adversarial.attacks", description=__doc__.split("\n\n")[0])
    ap.add_argument("--namespace", required=True, help="the rig's [rig] namespace, e.g. hasten/rig1")
    ap.add_argument("--connect", help="the router's endpoint, e.g. tcp/127.0.0.1:7491")
    ap.add_argument("--attacker-config", help="JSON5 zenoh config of the attacker's session")
    ap.add_argument("--observer-config", help="JSON5 zenoh config of the trusted observer's session")
    ap.add_argument("--attacks", default=",".join(ALL), help=f"comma-separated, of: {', '.join(ALL)}")
    ap.add_argument("--n", type=int, default=100, help="commands per move_arm key, forged states (default 100)")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args(argv)
    zenoh.init_log_from_env_or("error")
    results = run_attacks(
        args.namespace,
        _role_config(args.attacker_config, args.connect),
        _role_config(args.observer_config, args.connect),
        attacks=[a.strip() for a in args.attacks.split(",") if a.strip()],
        n=args.n,
    )
    if args.json:
        print(json.dumps([r.to_dict() for r in results], indent=1, default=str))
    else:
        print(results_table_md(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
