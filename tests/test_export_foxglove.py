"""`hasten export foxglove`: a session MCAP as Foxglove schemas, read back with the schemas' own
protobuf descriptors (the ones the exported MCAP embeds)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from core.messages import (
    CameraFrame,
    Episode,
    FollowerSteps,
    Header,
    LeaderJoints,
    PoseCommand,
    encode,
)
from core.recording import REJECTED_TOPIC
from core.robot import HOME_Q, Kinematics
from tools.exports.foxglove import ExportError, export_foxglove

pytest.importorskip("google.protobuf", reason="decoding the export needs protobuf (pip install protobuf)")
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
NS = "hasten/rig1"
RECEIVE_DELAY_NS = 3_000_000  # the recorder's log_time (receive) runs behind the sender's t_ns
T0 = 1_000_000_000
TICK_NS = 20_000_000
STEPS = 10


def _steps(tick: int, rng: np.random.Generator, status: list[str], rejected: int) -> FollowerSteps:
    n = len(status)
    q = (HOME_Q + rng.uniform(-0.1, 0.1, (n, 6))).tolist()
    return FollowerSteps(
        first_step=tick * STEPS,
        q=q,
        position=rng.uniform(-0.5, 0.5, (n, 3)).tolist(),
        rotvec=rng.uniform(-1, 1, (n, 3)).tolist(),
        wrench=rng.uniform(-20, 20, (n, 6)).tolist(),
        ref_position=rng.uniform(-0.5, 0.5, (n, 3)).tolist(),
        ref_rotvec=rng.uniform(-1, 1, (n, 3)).tolist(),
        status=status,
        rejected=rejected,
        header=Header(seq=tick, t_ns=T0 + tick * TICK_NS, tick=tick),
    )


def write_session(path: Path, ticks: int = 6) -> dict:
    """A lockstep session the way the recorder writes it: follower_steps blocks, camera frames,
    pose commands, leader joints, episodes (one aborted) and one quarantined message."""
    rng = np.random.default_rng(7)
    src: dict = {"states": [], "frames": [], "episodes": [], "poses": [], "leader": []}
    with open(path, "wb") as stream:
        w = Writer(stream, chunk_size=4096, compression=CompressionType.ZSTD)
        w.start()
        w.add_metadata("session", {"id": "t1", "launch": "x"})
        cid = {}

        def put(topic: str, msg, seq: int = 0) -> None:
            if topic not in cid:
                cid[topic] = w.register_channel(topic=topic, message_encoding="application/msgpack", schema_id=0)
            t = msg.header.t_ns
            w.add_message(cid[topic], log_time=t + RECEIVE_DELAY_NS, publish_time=t, sequence=seq, data=encode(msg))

        def episode(event: str, number: int, tick: int) -> None:
            ep = Episode(
                event=event, episode=number, kind="demo", task="peg-in-hole", header=Header(t_ns=T0 + tick * TICK_NS, tick=tick)
            )
            put(f"{NS}/episodes", ep)
            src["episodes"].append(ep)

        episode("start", 0, 0)
        for tick in range(ticks):
            t = T0 + tick * TICK_NS
            status = ["ok"] * STEPS if tick < ticks - 1 else ["ok"] * 5 + ["protective_stop"] * 5
            block = _steps(tick, rng, status, rejected=0 if tick < 2 else 3)
            put(f"{NS}/follower/state", block, tick)
            src["states"].extend(block.states())
            cmd = PoseCommand(position=[0.1, 0.2, 0.3], rotvec=[0.0, 0.0, 0.5], header=Header(seq=tick, t_ns=t, tick=tick))
            put(f"{NS}/follower/cmd/pose", cmd, tick)
            src["poses"].append(cmd)
            lead = LeaderJoints(q=list(HOME_Q), header=Header(seq=tick, t_ns=t, tick=tick))
            put(f"{NS}/leader/joints", lead, tick)
            src["leader"].append(lead)
            if tick % 2 == 0:
                rgb = rng.integers(0, 256, 6 * 8 * 3, dtype=np.uint8).tobytes()
                frame = CameraFrame(width=8, height=6, rgb=rgb, header=Header(seq=tick // 2, t_ns=t + 1, tick=tick))
                put(f"{NS}/follower/camera/front", frame, tick // 2)
                src["frames"].append(frame)
            if tick == 2:
                rej = w.register_channel(topic=REJECTED_TOPIC, message_encoding="application/msgpack", schema_id=0)
                record = msgpack.packb(
                    {"key": f"{NS}/follower/cmd/pose", "error": "pose_command.position: missing", "size": 9, "head": b""}
                )
                w.add_message(rej, log_time=t + RECEIVE_DELAY_NS + 1, publish_time=t + RECEIVE_DELAY_NS + 1, data=record)
                src["rejected_at"] = t
        episode("end", 0, ticks)
        episode("start", 1, ticks)
        episode("abort", 1, ticks)
        w.finish()
    return src


def read_back(path: Path) -> dict[str, list]:
    """topic -> [(log_time, publish_time, decoded protobuf message, schema name)]."""
    out: dict[str, list] = {}
    classes = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            assert schema.encoding == "protobuf" and channel.message_encoding == "protobuf"
            if schema.id not in classes:
                pool = descriptor_pool.DescriptorPool()
                for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                    pool.Add(fd)
                classes[schema.id] = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            msg = classes[schema.id].FromString(message.data)
            out.setdefault(channel.topic, []).append((message.log_time, message.publish_time, msg, schema.name))
    return out


def t_of(stamp) -> int:
    return stamp.seconds * 1_000_000_000 + stamp.nanos


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    d = tmp_path_factory.mktemp("fox")
    src = write_session(d / "session.mcap")
    report = export_foxglove(d / "session.mcap", d / "session.foxglove.mcap")
    return src, report, read_back(d / "session.foxglove.mcap")


def test_channels_schemas_and_counts(exported):
    src, report, out = exported
    n = len(src["states"])
    want = {
        f"/{NS}/follower/camera/front": ("foxglove.RawImage", len(src["frames"])),
        f"/{NS}/follower/tf": ("foxglove.FrameTransforms", n),
        f"/{NS}/follower/tcp": ("foxglove.PoseInFrame", n),
        f"/{NS}/follower/reference": ("foxglove.PoseInFrame", n),
        f"/{NS}/follower/joints": ("foxglove.JointStates", n),
        f"/{NS}/follower/force": ("foxglove.Vector3", n),
        f"/{NS}/follower/torque": ("foxglove.Vector3", n),
        f"/{NS}/follower/wrench": ("foxglove.SceneUpdate", n),
        f"/{NS}/follower/log": ("foxglove.Log", 3),  # ok, rejected 3, protective_stop
        f"/{NS}/follower/cmd/pose": ("foxglove.PoseInFrame", len(src["poses"])),
        f"/{NS}/leader/joints": ("foxglove.JointStates", len(src["leader"])),
        f"/{NS}/episodes": ("foxglove.Log", len(src["episodes"])),
        f"/{NS}/recorder/rejected": ("foxglove.Log", 1),
    }
    got = {topic: (msgs[0][3], len(msgs)) for topic, msgs in out.items()}
    assert got == want
    assert {c["topic"]: (c["schema"], c["messages"]) for c in report["channels"]} == want
    assert report["messages"] == sum(c for _, c in want.values())


def test_times_are_the_senders(exported):
    src, _, out = exported
    tf = out[f"/{NS}/follower/tf"]
    assert [lt for lt, _, _, _ in tf] == [s.header.t_ns for s in src["states"]]  # +2 ms per step of a block
    assert all(pt == lt for lt, pt, _, _ in tf)
    assert [t_of(m.transforms[0].timestamp) for _, _, m, _ in tf] == [s.header.t_ns for s in src["states"]]
    images = out[f"/{NS}/follower/camera/front"]
    assert [lt for lt, _, _, _ in images] == [f.header.t_ns for f in src["frames"]]
    assert [t_of(m.timestamp) for _, _, m, _ in images] == [f.header.t_ns for f in src["frames"]]
    # quarantined: at the sender time of the last message received before it
    (rejected,) = out[f"/{NS}/recorder/rejected"]
    assert rejected[0] == src["rejected_at"] + 1  # the camera frame of that tick came in last
    assert "pose_command.position: missing" in rejected[2].message


def test_pixels_poses_joints_and_wrench(exported):
    src, _, out = exported
    for (_, _, img, _), frame in zip(out[f"/{NS}/follower/camera/front"], src["frames"], strict=True):
        assert (img.width, img.height, img.encoding, img.step) == (8, 6, "rgb8", 24)
        assert img.data == frame.rgb and img.frame_id == "camera_front"
    kin = Kinematics()
    for (_, _, m, _), s in zip(out[f"/{NS}/follower/tf"], src["states"], strict=True):
        by_child = {t.child_frame_id: t for t in m.transforms}
        tcp, ref = by_child["tcp"], by_child["reference"]
        assert tcp.parent_frame_id == "base"
        assert [tcp.translation.x, tcp.translation.y, tcp.translation.z] == s.position
        assert [ref.translation.x, ref.translation.y, ref.translation.z] == s.ref_position
        # the link chain composes to the FK flange
        chain = ["shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link", "flange"]
        assert [by_child[c].parent_frame_id for c in chain] == ["base", *chain[:-1]]
        pose = np.eye(4)
        for c in chain:
            t = by_child[c]
            x, y, z, w = t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w
            rot = np.array(
                [
                    [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                    [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                    [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
                ]
            )
            step = np.eye(4)
            step[:3, :3], step[:3, 3] = rot, [t.translation.x, t.translation.y, t.translation.z]
            pose = pose @ step
        assert np.allclose(pose[:3, 3], kin.fk(np.asarray(s.q), "flange").translation, atol=1e-9)
    s = src["states"][0]
    _, _, pin_frame, _ = out[f"/{NS}/follower/tcp"][0]
    assert pin_frame.frame_id == "base" and pin_frame.pose.position.x == s.position[0]
    _, _, joints, _ = out[f"/{NS}/follower/joints"][0]
    assert [j.position for j in joints.joints] == s.q and joints.joints[0].name == "shoulder_pan_joint"
    _, _, force, _ = out[f"/{NS}/follower/force"][0]
    _, _, torque, _ = out[f"/{NS}/follower/torque"][0]
    assert [force.x, force.y, force.z, torque.x, torque.y, torque.z] == s.wrench
    _, _, scene, _ = out[f"/{NS}/follower/wrench"][0]
    (arrow,) = scene.entities[0].arrows
    assert arrow.pose.position.x == s.position[0]
    assert arrow.shaft_length + arrow.head_length == pytest.approx(0.01 * np.linalg.norm(s.wrench[:3]))
    q = arrow.pose.orientation  # +x rotated by the arrow's orientation points along the force
    x_axis = [1 - 2 * (q.y**2 + q.z**2), 2 * (q.x * q.y + q.z * q.w), 2 * (q.x * q.z - q.y * q.w)]
    assert np.allclose(x_axis, np.asarray(s.wrench[:3]) / np.linalg.norm(s.wrench[:3]))


def test_episodes_and_status_logs(exported):
    src, _, out = exported
    episodes = out[f"/{NS}/episodes"]
    assert [lt for lt, _, _, _ in episodes] == [e.header.t_ns for e in src["episodes"]]
    texts = [m.message for _, _, m, _ in episodes]
    assert texts[0].startswith("episode 0 start: demo peg-in-hole") and texts[1].startswith("episode 0 end")
    levels = [m.level for _, _, m, _ in episodes]
    info, warning, error = 2, 3, 4  # foxglove.Log.Level
    assert levels == [info, info, info, warning]  # the abort warns
    status = [(m.level, m.message) for _, _, m, _ in out[f"/{NS}/follower/log"]]
    assert status[0] == (info, "follower ok at step 0")
    assert status[1][0] == warning and "rejected 3 command(s)" in status[1][1]
    assert status[2][0] == error and status[2][1].startswith("follower protective_stop (was ok)")


def test_cli_json_and_errors(tmp_path):
    write_session(tmp_path / "session.mcap", ticks=2)
    run = [sys.executable, "-m", "tools.cli", "export", "foxglove"]
    r = subprocess.run([*run, str(tmp_path / "session.mcap"), "--json"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["output"] == str(tmp_path / "session.foxglove.mcap") and report["namespace"] == NS
    assert (tmp_path / "session.foxglove.mcap").exists()
    # exists: refused without --force
    r = subprocess.run([*run, str(tmp_path / "session.mcap")], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "session.foxglove.mcap: exists (--force" in r.stderr
    # not an MCAP
    bad = tmp_path / "notes.mcap"
    bad.write_text("not a recording")
    r = subprocess.run([*run, str(bad), "--out", str(tmp_path / "o.mcap")], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and f"{bad}: not an MCAP file" in r.stderr
    assert not (tmp_path / "o.mcap").exists()


def test_a_recording_without_follower_state_is_refused(tmp_path):
    path = tmp_path / "leader-only.mcap"
    with open(path, "wb") as stream:
        w = Writer(stream)
        w.start()
        c = w.register_channel(topic=f"{NS}/leader/joints", message_encoding="application/msgpack", schema_id=0)
        w.add_message(c, log_time=1, publish_time=1, data=encode(LeaderJoints(q=[0.0] * 6, header=Header(t_ns=1))))
        w.finish()
    with pytest.raises(ExportError, match=rf"{path}: no follower state .*{NS}/leader/joints"):
        export_foxglove(path, tmp_path / "out.mcap")
    assert not (tmp_path / "out.mcap").exists() and not (tmp_path / "out.mcap.partial").exists()
