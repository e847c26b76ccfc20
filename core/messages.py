"""Every message on the rig's Zenoh keys: its fields, its msgpack encoding and its validation.

Wire format (docs/wire-format.md has the full table): a msgpack map with
    v      schema version (int, currently 1)
    type   message type name (str)
    seq    per-publisher sequence number (int >= 0), +1 per message
    t_ns   sender time (int ns): wall clock in realtime mode, simulated time in lockstep mode
    tick   reference tick (int >= 0, 50 Hz) the message belongs to
plus the type's own fields. Vectors are msgpack arrays of floats; images are raw bytes.
Units: m, rad, N, Nm, s; poses are in the robot base frame, rotations as rotation vectors.

`decode(payload)` is the one entry point for incoming bytes: it raises `MessageError` naming the
field at fault for anything malformed, wrongly typed, non-finite or out of range. Receivers check
`len(payload) <= max_payload_bytes(type)` before they decode anything, so an oversized payload costs
no decoding. The RPC requests (`reset`, `reset_scene`, `outcome`, `sync`) are decoded here too.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import msgpack

from core.timing import CONTROL_PERIOD_NS as STEP_PERIOD_NS
from core.timing import MAX_LOCKSTEP_WINDOW, ends_tick

# The one version on the wire, checked by `decode`. docs/wire-format.md numbers its own revisions
# (each added fields or values that older recordings read the same); no message carries that number.
SCHEMA_VERSION = 1
ENCODING = "application/msgpack"

# Tracking, holding (no valid stream), or stopped: the follower's own protective stop (its force
# limit), or a fault the arm's controller reports (a real UR: its protective stop, an emergency stop,
# its program stopped, the connection to it lost). A stopped follower refuses commands.
ACTOR_HEALTH = ("ok", "degraded")
FOLLOWER_STATUS = ("ok", "holding", "protective_stop", "emergency_stop", "script_stopped", "disconnected")
STOPPED_STATUS = frozenset(FOLLOWER_STATUS[2:])
MAX_STEPS_PER_BLOCK = 50  # follower_steps: a tick's control steps (10 at 500 Hz)
EPISODE_KINDS = ("demo", "playback", "rollout")
# `abort` discards an episode (started, or even ended): its producer lost the follower or the
# recorder part-way and will run it again as a new episode.
EPISODE_EVENTS = ("start", "end", "abort")

MAX_INT = 2**63 - 1  # integers fit an int64 (MCAP times are uint64, its sequence uint32)
MAX_TEXT = 64  # characters of a free-text field (task, method, actor name)
MAX_STATUS_INPUTS = 64
# Largest payload per message type, checked before decoding: the biggest legitimate message plus
# slack. A camera frame is at most 4096 x 4096 RGB8.
MAX_PAYLOAD_BYTES = {"camera_frame": 4096 * 4096 * 3 + 1024, "actor_status": 32 * 1024}
# The follower's state key carries a tick's block of steps in lockstep (follower_steps).
MAX_PAYLOAD_BYTES["follower_state"] = MAX_PAYLOAD_BYTES["follower_steps"] = 32 * 1024
DEFAULT_MAX_PAYLOAD_BYTES = 4 * 1024
RPC_MAX_PAYLOAD_BYTES = 4 * 1024


def max_payload_bytes(message_type: str) -> int:
    return MAX_PAYLOAD_BYTES.get(message_type, DEFAULT_MAX_PAYLOAD_BYTES)


class MessageError(ValueError):
    """A message that failed decoding or validation; `field` names the culprit."""

    def __init__(self, message_type: str, field_name: str, problem: str) -> None:
        super().__init__(f"{message_type}.{field_name}: {problem}")
        self.message_type = message_type
        self.field = field_name


def _vector(mtype: str, name: str, value: Any, length: int, limit: float = math.inf) -> list[float]:
    if not isinstance(value, (list, tuple)):
        raise MessageError(mtype, name, f"expected an array of {length} numbers, got {type(value).__name__}")
    if len(value) != length:
        raise MessageError(mtype, name, f"expected {length} numbers, got {len(value)}")
    out = []
    for x in value:
        # Fast path: a float or int within the limit (NaN and inf fail the comparison).
        t = type(x)
        if (t is float or t is int) and -limit <= x <= limit and x == x and abs(x) != math.inf:
            out.append(float(x))
            continue
        i = len(out)
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise MessageError(mtype, f"{name}[{i}]", f"expected a number, got {type(x).__name__}")
        if not math.isfinite(x):
            raise MessageError(mtype, f"{name}[{i}]", f"non-finite value {x}")
        raise MessageError(mtype, f"{name}[{i}]", f"{x} is outside +-{limit}")
    return out


def _rows(mtype: str, name: str, value: Any, rows: int, length: int, limit: float) -> list[list[float]]:
    if not isinstance(value, list) or len(value) != rows:
        raise MessageError(mtype, name, f"expected {rows} rows of {length} numbers")
    # Fast path, in C-level builtins (a block of 10 steps is 240 numbers, decoded by every subscriber):
    # rows of `length` floats, finite (their sum is), within the limit. They are returned as they are,
    # which is what the element-wise check below returns for them; anything else goes through it.
    if value and set(map(type, value)) == {list} and set(map(len, value)) == {length}:
        flat = list(itertools.chain.from_iterable(value))
        if set(map(type, flat)) == {float}:
            total = sum(flat)
            if total == total and abs(total) != math.inf and -limit <= min(flat) and max(flat) <= limit:
                return value
    return [_vector(mtype, f"{name}[{i}]", row, length, limit) for i, row in enumerate(value)]


def _int(mtype: str, name: str, value: Any, lo: int = 0, hi: int = MAX_INT) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise MessageError(mtype, name, f"expected an integer, got {type(value).__name__}")
    if value < lo or value > hi:
        raise MessageError(mtype, name, f"{value} is outside [{lo}, {hi}]")
    return value


def _str(mtype: str, name: str, value: Any, choices: tuple[str, ...] | None = None, max_len: int = MAX_TEXT) -> str:
    if not isinstance(value, str):
        raise MessageError(mtype, name, f"expected a string, got {type(value).__name__}")
    if choices is not None and value not in choices:
        raise MessageError(mtype, name, f"{value[:MAX_TEXT]!r} is not one of {', '.join(choices)}")
    if len(value) > max_len or not value.isprintable():
        raise MessageError(mtype, name, f"expected at most {max_len} printable characters, got {len(value)}")
    return value


@dataclass
class Header:
    seq: int = 0
    t_ns: int = 0
    tick: int = 0


@dataclass
class LeaderJoints:
    """Leader arm joint angles (rad), 50 Hz; the follower maps them through the shared kinematics."""

    TYPE: ClassVar[str] = "leader_joints"
    q: list[float]
    header: Header = field(default_factory=Header)


@dataclass
class LeaderFeedback:
    """The force feedback the leader renders: joint torques K_f J^T F_ext (Nm) and the wrench used."""

    TYPE: ClassVar[str] = "leader_feedback"
    torque: list[float]
    wrench: list[float]
    header: Header = field(default_factory=Header)


@dataclass
class PoseCommand:
    """A TCP pose reference: position (m) and rotation vector (rad), base frame."""

    TYPE: ClassVar[str] = "pose_command"
    position: list[float]
    rotvec: list[float]
    header: Header = field(default_factory=Header)


@dataclass
class FollowerState:
    """The follower every control tick (500 Hz): joints, TCP pose, filtered wrench on the tool in
    base axes, the reference it tracks, status, and its counters."""

    TYPE: ClassVar[str] = "follower_state"
    step: int  # control step index (500 Hz)
    q: list[float]
    position: list[float]
    rotvec: list[float]
    wrench: list[float]
    ref_position: list[float]
    ref_rotvec: list[float]
    status: str
    rejected: int
    header: Header = field(default_factory=Header)


@dataclass
class FollowerSteps:
    """Lockstep: one message per reference tick carrying its control steps (first_step ..
    first_step + n - 1), the follower_state fields as columns (n rows each). The header's t_ns is
    the first step's; step i is stamped t_ns + i x 2 ms. `states()` gives the per-step messages."""

    TYPE: ClassVar[str] = "follower_steps"
    first_step: int
    q: list[list[float]]
    position: list[list[float]]
    rotvec: list[list[float]]
    wrench: list[list[float]]
    ref_position: list[list[float]]
    ref_rotvec: list[list[float]]
    status: list[str]
    rejected: int
    header: Header = field(default_factory=Header)

    def state(self, i: int) -> FollowerState:
        """Step i of the block (negative: from the end) as a follower_state."""
        n = len(self.status)
        i = i % n
        h = self.header
        return FollowerState(
            step=self.first_step + i,
            q=self.q[i],
            position=self.position[i],
            rotvec=self.rotvec[i],
            wrench=self.wrench[i],
            ref_position=self.ref_position[i],
            ref_rotvec=self.ref_rotvec[i],
            status=self.status[i],
            rejected=self.rejected,
            header=Header(seq=h.seq * n + i, t_ns=h.t_ns + i * (STEP_PERIOD_NS), tick=h.tick),
        )

    def states(self) -> list[FollowerState]:
        return [self.state(i) for i in range(len(self.status))]


def end_of_tick_state(msg: FollowerState | FollowerSteps) -> FollowerState | None:
    """The end-of-tick state a follower message carries (the last step of a block, or a single
    state that ends its tick), or None: what the producers and the recorder go by."""
    state = msg.state(-1) if isinstance(msg, FollowerSteps) else msg
    return state if ends_tick(state.step) else None


@dataclass
class CameraFrame:
    """An RGB image, row-major, 8 bits per channel."""

    TYPE: ClassVar[str] = "camera_frame"
    width: int
    height: int
    rgb: bytes
    header: Header = field(default_factory=Header)


@dataclass
class Episode:
    """Start, end or abort of an episode (a demonstration, a playback or a rollout). The header's
    tick is the episode's first tick (start) or one past its last (end): its commands are exactly
    those with start.tick <= tick < end.tick."""

    TYPE: ClassVar[str] = "episode"
    event: str
    episode: int
    kind: str
    task: str
    speed: int | float = 1  # an integer, or a fractional speed-up such as 2.5
    method: str = ""
    iteration: int = 0
    header: Header = field(default_factory=Header)


@dataclass
class ActorStatus:
    """An actor's input accounting, about once a second and once more at exit (`final`): per input
    key [received, accepted, rejected, dropped]; received = accepted + rejected + dropped + the few
    still queued. `t_ns` is the wall clock, in every clock mode."""

    TYPE: ClassVar[str] = "actor_status"
    actor: str
    inputs: dict[str, list[int]]
    outputs: dict[str, list[int]] = field(default_factory=dict)  # per key sent off-thread: [sent, dropped]
    final: bool = False
    # A periodic loop's health over the last second (core.timing.LoopHealth; the realtime follower's
    # 500 Hz): "degraded" while it misses more than 1 % of its periods; rate_hz 0 = no such loop.
    health: str = "ok"
    rate_hz: float = 0.0
    missed_share: float = 0.0
    header: Header = field(default_factory=Header)


MESSAGE_TYPES = {
    cls.TYPE: cls
    for cls in (LeaderJoints, LeaderFeedback, PoseCommand, FollowerState, FollowerSteps, CameraFrame, Episode, ActorStatus)
}
Message = LeaderJoints | LeaderFeedback | PoseCommand | FollowerState | FollowerSteps | CameraFrame | Episode | ActorStatus
# What a key of each type may carry: the follower's state key carries single steps (realtime) or a
# tick's block of them (lockstep).
KEY_CARRIES: dict[str, tuple[type, ...]] = {name: (cls,) for name, cls in MESSAGE_TYPES.items()}
KEY_CARRIES["follower_state"] = (FollowerState, FollowerSteps)
# The wire fields of each type: its own plus the common ones (the header travels flattened).
_FIELDS = {
    name: {f.name for f in fields(cls) if f.name != "header"} | {"v", "type", "seq", "t_ns", "tick"}
    for name, cls in MESSAGE_TYPES.items()
}

POSITION_LIMIT_M = 10.0
JOINT_LIMIT_RAD = 2 * math.pi + 1e-6
ROTVEC_LIMIT = math.pi + 1e-6
WRENCH_LIMIT = 1e4


def encode(msg: Message) -> bytes:
    # A shallow dict: dataclasses.asdict deep-copies every list and costs ~200 us per state.
    body = {k: v for k, v in vars(msg).items() if k != "header"}
    body.update(v=SCHEMA_VERSION, type=msg.TYPE, seq=msg.header.seq, t_ns=msg.header.t_ns, tick=msg.header.tick)
    return msgpack.packb(body, use_bin_type=True)


def decode(payload: bytes) -> Message:
    """Decode and validate one message; raises MessageError naming the field at fault."""
    try:
        raw = msgpack.unpackb(payload, raw=False)
    except Exception as exc:  # msgpack raises several unrelated types for garbage
        raise MessageError("message", "payload", f"not msgpack ({exc.__class__.__name__})") from None
    if not isinstance(raw, dict):
        raise MessageError("message", "payload", f"expected a map, got {type(raw).__name__}")
    mtype = raw.get("type")
    if not isinstance(mtype, str) or mtype not in MESSAGE_TYPES:
        raise MessageError("message", "type", f"unknown message type {str(mtype)[:MAX_TEXT]!r}")
    version = raw.get("v")
    # Exactly the integer 1: 1.0 and true compare equal to 1 in Python but are not schema version 1.
    if type(version) is not int or version != SCHEMA_VERSION:
        raise MessageError(mtype, "v", f"schema version {str(version)[:MAX_TEXT]!r} is not the integer {SCHEMA_VERSION}")
    cls = MESSAGE_TYPES[mtype]
    extra = set(raw) - _FIELDS[mtype]
    if extra:
        raise MessageError(mtype, str(sorted(map(str, extra))[0])[:MAX_TEXT], "unknown field")
    header = Header(
        seq=_int(mtype, "seq", raw.get("seq")),
        t_ns=_int(mtype, "t_ns", raw.get("t_ns")),
        tick=_int(mtype, "tick", raw.get("tick")),
    )

    def need(name: str) -> Any:
        if name not in raw:
            raise MessageError(mtype, name, "missing")
        return raw[name]

    if cls is LeaderJoints:
        return LeaderJoints(q=_vector(mtype, "q", need("q"), 6, JOINT_LIMIT_RAD), header=header)
    if cls is LeaderFeedback:
        return LeaderFeedback(
            torque=_vector(mtype, "torque", need("torque"), 6, WRENCH_LIMIT),
            wrench=_vector(mtype, "wrench", need("wrench"), 6, WRENCH_LIMIT),
            header=header,
        )
    if cls is PoseCommand:
        return PoseCommand(
            position=_vector(mtype, "position", need("position"), 3, POSITION_LIMIT_M),
            rotvec=_vector(mtype, "rotvec", need("rotvec"), 3, ROTVEC_LIMIT),
            header=header,
        )
    if cls is FollowerState:
        return FollowerState(
            step=_int(mtype, "step", need("step")),
            q=_vector(mtype, "q", need("q"), 6, JOINT_LIMIT_RAD),
            position=_vector(mtype, "position", need("position"), 3, POSITION_LIMIT_M),
            rotvec=_vector(mtype, "rotvec", need("rotvec"), 3, ROTVEC_LIMIT),
            wrench=_vector(mtype, "wrench", need("wrench"), 6, WRENCH_LIMIT),
            ref_position=_vector(mtype, "ref_position", need("ref_position"), 3, POSITION_LIMIT_M),
            ref_rotvec=_vector(mtype, "ref_rotvec", need("ref_rotvec"), 3, ROTVEC_LIMIT),
            status=_str(mtype, "status", need("status"), FOLLOWER_STATUS),
            rejected=_int(mtype, "rejected", need("rejected")),
            header=header,
        )
    if cls is FollowerSteps:
        status = need("status")
        if not isinstance(status, list) or not 1 <= len(status) <= MAX_STEPS_PER_BLOCK:
            raise MessageError(mtype, "status", f"expected an array of 1..{MAX_STEPS_PER_BLOCK} statuses")
        n = len(status)
        return FollowerSteps(
            first_step=_int(mtype, "first_step", need("first_step"), 0, MAX_INT - MAX_STEPS_PER_BLOCK),
            q=_rows(mtype, "q", need("q"), n, 6, JOINT_LIMIT_RAD),
            position=_rows(mtype, "position", need("position"), n, 3, POSITION_LIMIT_M),
            rotvec=_rows(mtype, "rotvec", need("rotvec"), n, 3, ROTVEC_LIMIT),
            wrench=_rows(mtype, "wrench", need("wrench"), n, 6, WRENCH_LIMIT),
            ref_position=_rows(mtype, "ref_position", need("ref_position"), n, 3, POSITION_LIMIT_M),
            ref_rotvec=_rows(mtype, "ref_rotvec", need("ref_rotvec"), n, 3, ROTVEC_LIMIT),
            status=[_str(mtype, f"status[{i}]", x, FOLLOWER_STATUS) for i, x in enumerate(status)],
            rejected=_int(mtype, "rejected", need("rejected")),
            header=header,
        )
    if cls is CameraFrame:
        width = _int(mtype, "width", need("width"), 1, 4096)
        height = _int(mtype, "height", need("height"), 1, 4096)
        rgb = need("rgb")
        if not isinstance(rgb, bytes) or len(rgb) != width * height * 3:
            raise MessageError(mtype, "rgb", f"expected {width * height * 3} bytes of RGB")
        return CameraFrame(width=width, height=height, rgb=rgb, header=header)
    if cls is ActorStatus:
        return ActorStatus(
            actor=_str(mtype, "actor", need("actor")),
            inputs=_status_inputs(mtype, need("inputs")),
            outputs=_status_inputs(mtype, raw.get("outputs", {}), "outputs", 2),
            final=_bool(mtype, "final", raw.get("final", False)),
            health=_str(mtype, "health", raw.get("health", "ok"), ACTOR_HEALTH),
            rate_hz=_number(mtype, "rate_hz", raw.get("rate_hz", 0.0), 0.0, 1e6),
            missed_share=_number(mtype, "missed_share", raw.get("missed_share", 0.0), 0.0, 1.0),
            header=header,
        )
    return Episode(
        event=_str(mtype, "event", need("event"), EPISODE_EVENTS),
        episode=_int(mtype, "episode", need("episode")),
        kind=_str(mtype, "kind", need("kind"), EPISODE_KINDS),
        task=_str(mtype, "task", need("task")),
        speed=_speed(mtype, raw.get("speed", 1)),
        method=_str(mtype, "method", raw.get("method", "")),
        iteration=_int(mtype, "iteration", raw.get("iteration", 0)),
        header=header,
    )


def _speed(mtype: str, value: Any) -> int | float:
    """An episode's speed-up: an integer >= 1, or a finite number >= 1 (2.5); 3.0 reads as 3."""
    if type(value) is int:
        return _int(mtype, "speed", value, 1)
    if type(value) is not float or not math.isfinite(value) or not 1.0 <= value <= 1000.0:
        raise MessageError(mtype, "speed", f"expected a number from 1 to 1000, got {str(value)[:MAX_TEXT]!r}")
    return int(value) if value.is_integer() else value


def _number(mtype: str, name: str, value: Any, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or not lo <= value <= hi:
        raise MessageError(mtype, name, f"expected a number from {lo:g} to {hi:g}, got {str(value)[:MAX_TEXT]!r}")
    return float(value)


def _bool(mtype: str, name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise MessageError(mtype, name, f"expected true or false, got {type(value).__name__}")
    return value


def _status_inputs(mtype: str, value: Any, name: str = "inputs", width: int = 4) -> dict[str, list[int]]:
    """inputs: key -> [received, accepted, rejected, dropped]; outputs: key -> [sent, dropped]."""
    if not isinstance(value, dict) or len(value) > MAX_STATUS_INPUTS:
        raise MessageError(mtype, name, f"expected a map of at most {MAX_STATUS_INPUTS} keys")
    out = {}
    for key, counts in value.items():
        _str(mtype, name, key, max_len=256)
        if not isinstance(counts, list) or len(counts) != width:
            what = "[received, accepted, rejected, dropped]" if width == 4 else "[sent, dropped]"
            raise MessageError(mtype, f"{name}[{key[:MAX_TEXT]}]", f"expected {what}")
        out[key] = [_int(mtype, f"{name}[{key[:MAX_TEXT]}]", c) for c in counts]
    return out


# --- RPC requests (queries on `<ns>/<actor>/@rpc/<verb>`) --------------------------------------------
# Replies are msgpack maps: `{"ok": true, ...}` on success, an error reply `{"ok": false, "error": str}`.


@dataclass(frozen=True)
class ResetSceneRequest:
    """Sim: fresh scene, arm settled at this TCP pose, F/T noise realisation `noise_run`; `tick`, when
    given, is the next tick the producer will send (the follower steps for that tick and on only);
    `session`, when given, the F/T sensor session (a new one is zeroed and draws its bias), and
    `session_time_s` the time since that session's zeroing (what its drift has had); `window` (lockstep)
    the ticks the producer would have in flight: the reply's `window` is what the follower grants."""

    position: list[float]
    rotvec: list[float]
    noise_run: int = 0
    tick: int | None = None
    session: int | None = None
    session_time_s: float | None = None
    window: int = 1


@dataclass(frozen=True)
class SyncRequest:
    """Recorder: report (after flushing to disk) what it recorded of episode `episode`: its start,
    end or abort, and per key the messages of ticks first_tick .. end_tick - 1."""

    episode: int
    first_tick: int = 0
    end_tick: int = 0


def _request_map(verb: str, payload: bytes | None, allowed: set[str]) -> dict:
    if payload is None or len(payload) == 0:
        return {}
    if len(payload) > RPC_MAX_PAYLOAD_BYTES:
        raise MessageError(verb, "payload", f"{len(payload)} bytes exceed the limit of {RPC_MAX_PAYLOAD_BYTES}")
    try:
        raw = msgpack.unpackb(payload, raw=False)
    except Exception as exc:
        raise MessageError(verb, "payload", f"not msgpack ({exc.__class__.__name__})") from None
    if not isinstance(raw, dict):
        raise MessageError(verb, "payload", f"expected a map, got {type(raw).__name__}")
    extra = set(raw) - allowed
    if extra:
        raise MessageError(verb, str(sorted(map(str, extra))[0])[:MAX_TEXT], "unknown field")
    return raw


@dataclass(frozen=True)
class ConfirmRequest:
    """An operator's word to a waiting scheduler (`<ns>/<scheduler>/@rpc/confirm`): `operator` (who,
    for the log), and after a playback its outcome as the operator judged it: `erased_fraction`
    (0..1) or `inserted` (true/false)."""

    operator: str = ""
    erased_fraction: float | None = None
    inserted: bool | None = None

    def outcome(self) -> dict:
        out: dict = {}
        if self.erased_fraction is not None:
            out["operator_erased_fraction"] = self.erased_fraction
        if self.inserted is not None:
            out["operator_inserted"] = self.inserted
        return out


def decode_confirm(payload: bytes | None) -> ConfirmRequest:
    raw = _request_map("confirm", payload, {"operator", "erased_fraction", "inserted"})
    erased, inserted = raw.get("erased_fraction"), raw.get("inserted")
    if erased is not None and inserted is not None:
        raise MessageError("confirm", "inserted", "give one outcome: erased_fraction or inserted")
    return ConfirmRequest(
        operator=_str("confirm", "operator", raw.get("operator", ""), max_len=64),
        erased_fraction=None if erased is None else _number("confirm", "erased_fraction", erased, 0.0, 1.0),
        inserted=None if inserted is None else _bool("confirm", "inserted", inserted),
    )


def decode_empty_request(verb: str, payload: bytes | None) -> None:
    """`reset` and `outcome` take no arguments: an empty payload or an empty msgpack map, nothing else."""
    _request_map(verb, payload, set())


def decode_reset_scene(payload: bytes | None) -> ResetSceneRequest:
    raw = _request_map("reset_scene", payload, {"position", "rotvec", "noise_run", "tick", "session", "session_time_s", "window"})
    for name in ("position", "rotvec"):
        if name not in raw:
            raise MessageError("reset_scene", name, "missing")
    tick = raw.get("tick")
    session = raw.get("session")
    return ResetSceneRequest(
        position=_vector("reset_scene", "position", raw["position"], 3, POSITION_LIMIT_M),
        rotvec=_vector("reset_scene", "rotvec", raw["rotvec"], 3, ROTVEC_LIMIT),
        noise_run=_int("reset_scene", "noise_run", raw.get("noise_run", 0), 0, 2**32 - 1),
        tick=None if tick is None else _int("reset_scene", "tick", tick),
        session=None if session is None else _int("reset_scene", "session", session, 0, 2**32 - 1),
        session_time_s=_session_time(raw.get("session_time_s")),
        window=_int("reset_scene", "window", raw.get("window", 1), 1, MAX_LOCKSTEP_WINDOW),
    )


def _session_time(value: object) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or not 0 <= value <= 1e6:
        raise MessageError("reset_scene", "session_time_s", f"must be a number of seconds in 0..1e6, got {value!r}"[:MAX_TEXT])
    return float(value)


def decode_sync(payload: bytes | None) -> SyncRequest:
    raw = _request_map("sync", payload, {"episode", "first_tick", "end_tick"})
    if "episode" not in raw:
        raise MessageError("sync", "episode", "missing")
    first = _int("sync", "first_tick", raw.get("first_tick", 0))
    end = _int("sync", "end_tick", raw.get("end_tick", first), first, first + 1_000_000)
    return SyncRequest(episode=_int("sync", "episode", raw["episode"]), first_tick=first, end_tick=end)


def ok_reply(**fields: Any) -> bytes:
    return msgpack.packb({"ok": True, **fields}, use_bin_type=True)


def error_reply(error: str) -> bytes:
    return msgpack.packb({"ok": False, "error": error}, use_bin_type=True)
