"""`hasten export foxglove SESSION.mcap`: a recording as an MCAP that Foxglove shows natively.

The recorder writes schemaless msgpack (docs/wire-format.md), which Foxglove cannot decode into
panels. This writes a new MCAP of Foxglove's well-known protobuf schemas, through the foxglove-sdk
(`foxglove.open_mcap` and its typed channels: the schemas are the SDK's own, none written here).

Channels: the rig's namespace with a leading slash, the source key's path where one message maps to
one message (`hasten/rig1/follower/camera/front` -> `/hasten/rig1/follower/camera/front`), and
derived streams beside their source (`/hasten/rig1/follower/tf`, `.../tcp`, `.../wrench`). So a
Foxglove user finds each stream where `hasten inspect` lists it, two rigs' exports never collide, and
nothing claims the global `/tf` of a ROS graph.

Channel (schema; how many):
- `/<ns>/follower/camera/<name>`: foxglove.RawImage, rgb8, frame `camera_<name>`; one per frame.
- `/<ns>/follower/tf`: foxglove.FrameTransforms, one per follower step: base -> tcp and
  base -> reference (the recorded poses), and the arm's links base -> shoulder_link -> ... ->
  wrist_3_link -> flange (the UR5e's FK of the recorded q, core/robot.py).
- `/<ns>/follower/tcp`, `/<ns>/follower/reference`: foxglove.PoseInFrame (frame base); per step.
- `/<ns>/follower/joints`: foxglove.JointStates (position, rad); per step.
- `/<ns>/follower/force`, `/<ns>/follower/torque`: foxglove.Vector3 (N, Nm; base axes, moment
  about the TCP); per step. Foxglove has no wrench schema.
- `/<ns>/follower/wrench`: foxglove.SceneUpdate, an arrow from the TCP along the force, 1 cm per N;
  per step.
- `/<ns>/follower/log`: foxglove.Log: each status change (ok info, holding warning, a stopped
  status error) and each rise of the rejected-commands count (warning).
- `/<ns>/follower/cmd/pose`: foxglove.PoseInFrame (frame base); one per pose command.
- `/<ns>/leader/joints`: foxglove.JointStates; one per leader message.
- `/<ns>/episodes`: foxglove.Log: start and end (info), abort (warning); one per episode message.
- `/<ns>/recorder/rejected`: foxglove.Log (warning): what the recorder quarantined and why.

Times: every exported message's log time (and its schema `timestamp`) is the sender's time, the
`t_ns` of the source message's header, which the recorder stores as the MCAP `publish_time` (its
`log_time` is the receive time). A lockstep block's steps get their own `t_ns` (+2 ms each), and the
3-D panel's transform lookups need the stamps and the playback clock to be one clock: the sender's
(wall clock in realtime, simulated time in lockstep recordings, which Foxglove shows as dates near
1970). The recorder's quarantine records have no sender time: each gets the sender time of the last
message the recorder received before it. Actor status is not exported (its `t_ns` is the wall clock
in every mode).
"""

from __future__ import annotations

import argparse
import heapq
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import msgpack
import numpy as np

from core.io.mcap import MCAP_MAGIC, read_recording
from core.messages import STOPPED_STATUS, CameraFrame, Episode, FollowerState, LeaderJoints, PoseCommand
from core.recording import REJECTED_TOPIC, decoded
from tools.cli.common import print_json

BASE_FRAME = "base"
TCP_FRAME = "tcp"
REFERENCE_FRAME = "reference"
LINK_FRAMES = ("shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link", "flange")
ARROW_M_PER_N = 0.01  # the wrench arrow: 1 cm per newton of force


class ExportError(ValueError):
    """A recording that cannot be exported; the message names the file."""


def default_output(src: Path) -> Path:
    """`session.mcap` -> `session.foxglove.mcap` beside it."""
    return src.with_name(f"{src.stem}.foxglove{src.suffix or '.mcap'}")


def _ts(t_ns: int):
    import foxglove.messages as fm

    return fm.Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def _quats(rotvecs: list[list[float]]) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    if not rotvecs:
        return np.zeros((0, 4))
    return Rotation.from_rotvec(np.asarray(rotvecs, dtype=float)).as_quat()  # x, y, z, w


def _arrow_quat(f: np.ndarray) -> tuple[float, float, float, float]:
    """The rotation taking +x onto the direction of f (identity for a zero force)."""
    n = float(np.linalg.norm(f))
    if n < 1e-9:
        return 0.0, 0.0, 0.0, 1.0
    v = f / n
    w = 1.0 + v[0]
    if w < 1e-9:  # opposite to +x: half a turn about z
        return 0.0, 0.0, 1.0, 0.0
    q = np.array([0.0, -v[2], v[1], w])
    q /= np.linalg.norm(q)
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


class _Channels:
    """The output channels, created on first use in a context of their own (a second export in the
    same process never shares channels with the first)."""

    def __init__(self, context) -> None:
        self.context = context
        self.channels: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.schemas: dict[str, str] = {}

    def declare(self, topic: str, schema: str):
        """The channel of `topic` with schema `schema` (a foxglove.messages class name), made if new."""
        ch = self.channels.get(topic)
        if ch is None:
            import foxglove.channels as fc

            ch = self.channels[topic] = getattr(fc, f"{schema}Channel")(topic, context=self.context)
            self.counts[topic] = 0
            self.schemas[topic] = f"foxglove.{schema}"
        return ch

    def log(self, topic: str, msg, t_ns: int) -> None:
        ch = self.channels.get(topic) or self.declare(topic, type(msg).__name__)
        ch.log(msg, log_time=t_ns)
        self.counts[topic] += 1


def _pose(fm, position, quat):
    return fm.Pose(
        position=fm.Vector3(x=position[0], y=position[1], z=position[2]),
        orientation=fm.Quaternion(x=quat[0], y=quat[1], z=quat[2], w=quat[3]),
    )


def _transform(fm, t, parent: str, child: str, translation, quat):
    return fm.FrameTransform(
        timestamp=t,
        parent_frame_id=parent,
        child_frame_id=child,
        translation=fm.Vector3(x=float(translation[0]), y=float(translation[1]), z=float(translation[2])),
        rotation=fm.Quaternion(x=float(quat[0]), y=float(quat[1]), z=float(quat[2]), w=float(quat[3])),
    )


class FollowerConverter:
    """A follower's states, one at a time, as Foxglove messages (the export's and `hasten view`'s
    conversion): `streams` gives the per-step ones (transforms, poses, joints, force, torque, wrench
    arrow), `logs` the status changes and rejected-count rises, which depend on the states before
    (so `logs` must see every state, in order, where `streams` may skip some)."""

    def __init__(self, ns: str) -> None:
        from core.robot import Kinematics

        kin = Kinematics()
        self.model, self.data = kin.model, kin.data
        self.link_ids = [self.model.getFrameId(name) for name in LINK_FRAMES]
        self.prefix = f"/{ns}/follower"
        self.last_status: str | None = None
        self.last_rejected = 0

    def streams(self, s: FollowerState, tcp_quat=None, ref_quat=None) -> list[tuple[int, str, object]]:
        """The per-step messages of `s`; the quaternions of its poses may be given (computed in bulk)."""
        import foxglove.messages as fm
        import pinocchio as pin

        from core.robot import JOINT_NAMES

        tcp_quat = _quats([s.rotvec])[0] if tcp_quat is None else tcp_quat
        ref_quat = _quats([s.ref_rotvec])[0] if ref_quat is None else ref_quat
        model, data, prefix = self.model, self.data, self.prefix
        t_ns = s.header.t_ns
        t = _ts(t_ns)
        pin.forwardKinematics(model, data, np.asarray(s.q, dtype=float))
        pin.updateFramePlacements(model, data)
        transforms = [
            _transform(fm, t, BASE_FRAME, TCP_FRAME, s.position, tcp_quat),
            _transform(fm, t, BASE_FRAME, REFERENCE_FRAME, s.ref_position, ref_quat),
        ]
        parent, parent_pose = BASE_FRAME, pin.SE3.Identity()
        for name, fid in zip(LINK_FRAMES, self.link_ids, strict=True):
            pose = data.oMf[fid]
            rel = parent_pose.actInv(pose)
            transforms.append(_transform(fm, t, parent, name, rel.translation, pin.Quaternion(rel.rotation).coeffs()))
            parent, parent_pose = name, pose.copy()
        out = [
            (t_ns, f"{prefix}/tf", fm.FrameTransforms(transforms=transforms)),
            (t_ns, f"{prefix}/tcp", fm.PoseInFrame(timestamp=t, frame_id=BASE_FRAME, pose=_pose(fm, s.position, tcp_quat))),
            (
                t_ns,
                f"{prefix}/reference",
                fm.PoseInFrame(timestamp=t, frame_id=BASE_FRAME, pose=_pose(fm, s.ref_position, ref_quat)),
            ),
        ]
        joints = [fm.JointState(name=n, position=q) for n, q in zip(JOINT_NAMES, s.q, strict=True)]
        out.append((t_ns, f"{prefix}/joints", fm.JointStates(timestamp=t, joints=joints)))
        f, tau = s.wrench[:3], s.wrench[3:]
        out.append((t_ns, f"{prefix}/force", fm.Vector3(x=f[0], y=f[1], z=f[2])))
        out.append((t_ns, f"{prefix}/torque", fm.Vector3(x=tau[0], y=tau[1], z=tau[2])))
        length = ARROW_M_PER_N * float(np.linalg.norm(f))
        head = min(0.02, length)
        arrow = fm.ArrowPrimitive(
            pose=_pose(fm, s.position, _arrow_quat(np.asarray(f, dtype=float))),
            shaft_length=length - head,
            shaft_diameter=0.005,
            head_length=head,
            head_diameter=0.012,
            color=fm.Color(r=1.0, g=0.2, b=0.1, a=1.0),
        )
        entity = fm.SceneEntity(timestamp=t, frame_id=BASE_FRAME, id="force", arrows=[arrow])
        out.append((t_ns, f"{prefix}/wrench", fm.SceneUpdate(entities=[entity])))
        return out

    def logs(self, s: FollowerState) -> list[tuple[int, str, object]]:
        """A Log for a status change and one for a rise of the rejected count (none, one or both)."""
        import foxglove.messages as fm

        t_ns = s.header.t_ns
        t = _ts(t_ns)
        out = []
        last_status = self.last_status
        if s.status != last_status:
            if s.status == "ok":
                level = fm.LogLevel.Info
            elif s.status in STOPPED_STATUS:
                level = fm.LogLevel.Error
            else:
                level = fm.LogLevel.Warning
            text = f"follower {s.status}" + (f" (was {last_status})" if last_status else "") + f" at step {s.step}"
            out.append((t_ns, f"{self.prefix}/log", fm.Log(timestamp=t, level=level, message=text, name="follower")))
            self.last_status = s.status
        if s.rejected > self.last_rejected:
            text = f"follower rejected {s.rejected - self.last_rejected} command(s) ({s.rejected} so far) by step {s.step}"
            out.append(
                (t_ns, f"{self.prefix}/log", fm.Log(timestamp=t, level=fm.LogLevel.Warning, message=text, name="follower"))
            )
        self.last_rejected = max(self.last_rejected, s.rejected)
        return out


def _follower_events(ns: str, states: list[FollowerState]) -> Iterator[tuple[int, str, object]]:
    conv = FollowerConverter(ns)
    tcp_q = _quats([s.rotvec for s in states])
    ref_q = _quats([s.ref_rotvec for s in states])
    for i, s in enumerate(states):
        yield from conv.streams(s, tcp_q[i], ref_q[i])
        yield from conv.logs(s)


def camera_image(topic: str, c: CameraFrame) -> tuple[int, str, object]:
    """A camera frame on data key `topic` as a RawImage (rgb8) on `/<topic>`, frame `camera_<name>`."""
    import foxglove.messages as fm

    name = topic.rsplit("/", 1)[-1]
    t_ns = c.header.t_ns
    image = fm.RawImage(
        timestamp=_ts(t_ns),
        frame_id=f"camera_{name}",
        width=c.width,
        height=c.height,
        encoding="rgb8",
        step=c.width * 3,
        data=c.rgb,
    )
    return t_ns, f"/{topic}", image


def episode_log(topic: str, e: Episode) -> tuple[int, str, object]:
    """An episode marker as a Log on `/<topic>`: start and end info, abort warning."""
    import foxglove.messages as fm

    t_ns = e.header.t_ns
    level = fm.LogLevel.Warning if e.event == "abort" else fm.LogLevel.Info
    text = f"episode {e.episode} {e.event}: {e.kind} {e.task} speed {e.speed}"
    text += (f" {e.method}" if e.method else "") + (f" iteration {e.iteration}" if e.iteration else "")
    text += f" (tick {e.header.tick})"
    return t_ns, f"/{topic}", fm.Log(timestamp=_ts(t_ns), level=level, message=text, name="episodes")


def pose_in_frame(topic: str, c: PoseCommand, quat=None) -> tuple[int, str, object]:
    """A pose command as a PoseInFrame (frame base) on `/<topic>`."""
    import foxglove.messages as fm

    q = _quats([c.rotvec])[0] if quat is None else quat
    t_ns = c.header.t_ns
    return t_ns, f"/{topic}", fm.PoseInFrame(timestamp=_ts(t_ns), frame_id=BASE_FRAME, pose=_pose(fm, c.position, q))


def joint_states(topic: str, m: LeaderJoints) -> tuple[int, str, object]:
    """The leader's joints as JointStates on `/<topic>`."""
    import foxglove.messages as fm

    from core.robot import JOINT_NAMES

    t_ns = m.header.t_ns
    joints = [fm.JointState(name=n, position=q) for n, q in zip(JOINT_NAMES, m.q, strict=True)]
    return t_ns, f"/{topic}", fm.JointStates(timestamp=_ts(t_ns), joints=joints)


def _camera_events(topic: str, frames: list[CameraFrame]) -> Iterator[tuple[int, str, object]]:
    for c in frames:
        yield camera_image(topic, c)


def _episode_events(topic: str, episodes: list[Episode]) -> Iterator[tuple[int, str, object]]:
    for e in episodes:
        yield episode_log(topic, e)


def _pose_events(topic: str, commands: list[PoseCommand]) -> Iterator[tuple[int, str, object]]:
    quats = _quats([c.rotvec for c in commands])
    for c, q in zip(commands, quats, strict=True):
        yield pose_in_frame(topic, c, q)


def _leader_events(topic: str, msgs: list[LeaderJoints]) -> Iterator[tuple[int, str, object]]:
    for m in msgs:
        yield joint_states(topic, m)


def _rejected_events(ns: str, records: list, clock: list[tuple[int, int]]) -> Iterator[tuple[int, str, object]]:
    """Quarantine records, each at the sender time of the last message received before it."""
    import bisect

    import foxglove.messages as fm

    receive_times = [lt for lt, _ in clock]
    out = []
    for r in records:
        i = bisect.bisect_right(receive_times, r.log_time) - 1
        t_ns = clock[i][1] if i >= 0 else (clock[0][1] if clock else r.log_time)
        try:
            body = msgpack.unpackb(r.data, raw=False)
            text = f"recorder rejected {body.get('size', '?')} bytes on {body.get('key', '?')}: {body.get('error', '?')}"
        except Exception:  # a record this version cannot read: say so rather than stop
            text = f"recorder rejected a message ({len(r.data)}-byte record)"
        out.append(
            (
                t_ns,
                f"/{ns}/recorder/rejected",
                fm.Log(timestamp=_ts(t_ns), level=fm.LogLevel.Warning, message=text, name="recorder"),
            )
        )
    out.sort(key=lambda e: e[0])
    yield from out


def _by_time(msgs: list) -> list:
    """Decoded messages in sender-time order (stable: as recorded where times tie)."""
    return sorted(msgs, key=lambda m: m.header.t_ns)


def export_foxglove(src: str | Path, dst: str | Path, overwrite: bool = False) -> dict:
    """Write the recording at `src` (all its parts) as Foxglove-schema MCAP at `dst`; a report back."""
    import foxglove

    src, dst = Path(src), Path(dst)
    if not src.exists():
        raise FileNotFoundError(f"{src}: no such file")
    with open(src, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise ExportError(f"{src}: not an MCAP file (no MCAP magic at its start)")
    if dst.resolve() == src.resolve():
        raise ExportError(f"{dst}: the output would overwrite the input")
    if dst.exists() and not overwrite:
        raise ExportError(f"{dst}: exists (--force to overwrite)")
    rec = read_recording(src, keep_messages=True)
    topics = sorted(st.topic for st in rec.channels.values())
    state_topics = [t for t in topics if t.endswith("/follower/state")]
    states = _by_time(decoded(rec.topic(state_topics[0]), FollowerState)) if state_topics else []
    if not states:
        listed = ", ".join(topics) if topics else "no channels"
        raise ExportError(f"{src}: no follower state to export (a '<namespace>/follower/state' channel; it has {listed})")
    ns = state_topics[0][: -len("/follower/state")]
    streams = [_follower_events(ns, states)]
    clock = []  # (receive time, sender time) of every data message, by receive time
    for topic in topics:
        msgs = rec.topic(topic)
        if topic != REJECTED_TOPIC:
            clock.extend((m.log_time, m.publish_time) for m in msgs)
        if topic.startswith(f"{ns}/follower/camera/"):
            streams.append(_camera_events(topic, _by_time(decoded(msgs, CameraFrame))))
        elif topic == f"{ns}/episodes":
            streams.append(_episode_events(topic, _by_time(decoded(msgs, Episode))))
        elif topic == f"{ns}/follower/cmd/pose":
            streams.append(_pose_events(topic, _by_time(decoded(msgs, PoseCommand))))
        elif topic == f"{ns}/leader/joints":
            streams.append(_leader_events(topic, _by_time(decoded(msgs, LeaderJoints))))
    clock.sort()
    rejected = rec.topic(REJECTED_TOPIC)
    if rejected:
        streams.append(_rejected_events(ns, rejected, clock))

    partial = dst.with_name(dst.name + ".partial")
    context = foxglove.Context()
    writer = foxglove.open_mcap(partial, allow_overwrite=True, context=context)
    channels = _Channels(context)
    first_ns = last_ns = None
    try:
        # Each stream comes in its own time order (its sources sorted by t_ns); merged, the file is in time order.
        for t_ns, topic, msg in heapq.merge(*streams, key=lambda e: e[0]):
            channels.log(topic, msg, t_ns)
            first_ns = t_ns if first_ns is None else first_ns
            last_ns = t_ns
        writer.close()
        os.replace(partial, dst)
    except BaseException:
        writer.close()
        partial.unlink(missing_ok=True)
        raise
    return {
        "input": str(src),
        "output": str(dst),
        "namespace": ns,
        "parts": len(rec.parts),
        "truncated": rec.truncated,
        "messages": sum(channels.counts.values()),
        "start_ns": first_ns,
        "end_ns": last_ns,
        "channels": [
            {"topic": topic, "schema": channels.schemas[topic], "messages": channels.counts[topic]}
            for topic in sorted(channels.counts)
        ],
    }


def add_parser(subparsers, json_help: str) -> argparse.ArgumentParser:
    """`foxglove` on the `hasten export` group's subparsers."""
    p = subparsers.add_parser(
        "foxglove",
        help="a session MCAP as Foxglove schemas (images, transforms, poses, joints, wrench, logs)",
        description=__doc__.split("\n\n", 1)[0],
    )
    p.add_argument("file", help="the session MCAP (runs/<id>/session.mcap; later parts session.N.mcap are read too)")
    p.add_argument("-o", "--out", help="where to write (default: FILE with .foxglove.mcap, e.g. session.foxglove.mcap)")
    p.add_argument("--force", action="store_true", help="overwrite OUT if it exists (never the input)")
    p.add_argument("--json", action="store_true", help=json_help)
    p.set_defaults(func=cmd_export_foxglove)
    return p


def cmd_export_foxglove(args: argparse.Namespace) -> int:
    src = Path(args.file)
    dst = Path(args.out) if args.out else default_output(src)
    report = export_foxglove(src, dst, overwrite=args.force)
    if args.json:
        print_json(report)
        return 0
    print(f"{src} -> {dst}: {report['messages']} messages, namespace {report['namespace']}", file=sys.stdout)
    width = max(len(c["topic"]) for c in report["channels"])
    for c in report["channels"]:
        print(f"  {c['topic']:<{width}}  {c['schema']:<24} {c['messages']:>8}")
    return 0
