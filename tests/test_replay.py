"""`hasten replay` end to end, as processes on 127.0.0.1: a recorder actor records a session, the
replay republishes it into another recorder actor, and the two recordings hold the same messages
on the same topics in the same order, byte for byte, except what a replay never sends (the keys a
follower obeys without --commands, actor status, the recorder's quarantine). No timing asserts."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from actors.runtime import free_local_port, router_config, zenoh_config
from core.config import ZenohConfig
from core.keys import RigKeys
from core.messages import (
    ActorStatus,
    CameraFrame,
    Episode,
    FollowerState,
    FollowerSteps,
    Header,
    LeaderFeedback,
    LeaderJoints,
    PoseCommand,
    decode,
    encode,
)
from core.recording import REJECTED_TOPIC
from tools.cli.rig_configs import derive_config

pytestmark = pytest.mark.wallclock  # realtime rigs / emulators / namespaces: see conftest.py

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, MUJOCO_GL="egl")
NS = "test/replay"


def rig_config(tmp_path: Path, port: int, backend: str = "sim", name: str = "rig.toml") -> Path:
    """sim-teleop's recorder and follower (no camera), clients of the router at `port`; the follower
    on `backend` (ur_rtde: a controller at 127.0.0.1)."""
    follower = {"actors.follower.backend": backend}
    if backend == "ur_rtde":
        follower["actors.follower.robot_ip"] = "127.0.0.1"
    return derive_config(
        "sim-teleop",
        tmp_path / name,
        namespace=NS,
        clock="realtime",
        out_dir=tmp_path / "runs",
        actors=["recorder", "follower"],
        remove=[
            "zenoh.embedded_router",
            "actors.follower.camera_rate_hz",
            "actors.follower.camera_width",
            "actors.follower.camera_height",
        ],
        changes={"rig.task": "peg-in-hole", "zenoh.mode": "client", "zenoh.connect": [f"tcp/127.0.0.1:{port}"], **follower},
    )


def ordered(path: Path) -> list[tuple[str, bytes]]:
    """(topic, payload) of every message of one MCAP file, in file order."""
    topics, out = {}, []
    with open(path, "rb") as f:
        for r in StreamReader(f, skip_magic=False).records:
            if isinstance(r, Channel):
                topics[r.id] = r.topic
            elif isinstance(r, Message):
                out.append((topics[r.channel_id], r.data))
    return out


def is_status(topic: str) -> bool:
    return RigKeys(NS).message_type(topic) == "actor_status"


@pytest.fixture
def rig(tmp_path):
    """A router on a free port, recorder actors started on demand, a client session."""
    port = free_local_port()
    router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
    client = zenoh.open(zenoh_config(ZenohConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",))))
    cfg = rig_config(tmp_path, port)
    procs = []
    statuses: list[ActorStatus] = []

    def on_status(sample: zenoh.Sample) -> None:
        msg = decode(sample.payload.to_bytes())
        if isinstance(msg, ActorStatus):
            statuses.append(msg)

    client.declare_subscriber(RigKeys(NS).status("recorder"), on_status)

    class Rig:
        config = cfg
        session = client
        keys = RigKeys(NS)

        @staticmethod
        def recorder(session: str) -> subprocess.Popen:
            log = open(tmp_path / f"recorder-{session}.log", "w")  # noqa: SIM115 - the child owns it
            p = subprocess.Popen(
                [sys.executable, "-m", "tools.cli", "actor", "recorder", "--config", str(cfg), "--session", session],
                cwd=ROOT,
                env=ENV,
                stderr=log,
            )
            procs.append(p)
            alive = RigKeys(NS).alive("recorder")
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:  # its liveliness token: subscribed, ready
                if list(client.liveliness().get(alive, timeout=1.0)):
                    return p
                assert p.poll() is None, (tmp_path / f"recorder-{session}.log").read_text()[-2000:]
                time.sleep(0.1)
            raise AssertionError("the recorder never became ready")

        @staticmethod
        def wait_accepted(expected: dict[str, int], timeout: float = 20.0) -> None:
            """Until the recorder's status says it accepted `expected` messages per key."""
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                if statuses:
                    got = statuses[-1].inputs
                    if all(got.get(k, [0, 0])[1] >= n for k, n in expected.items()):
                        return
                time.sleep(0.1)
            raise AssertionError(f"the recorder accepted {statuses[-1].inputs if statuses else None}, expected {expected}")

        @staticmethod
        def stop(p: subprocess.Popen, session: str) -> Path:
            statuses.clear()
            p.send_signal(signal.SIGTERM)
            assert p.wait(timeout=30) == 0
            return tmp_path / "runs" / session / "session.mcap"

    yield Rig
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=30)
    client.close()
    router.close()


def state(step: int) -> FollowerState:
    z = [0.0] * 3
    return FollowerState(
        step=step,
        q=[0.001 * (step % 1000)] * 6,
        position=[0.4, 0.0, 0.3],
        rotvec=z,
        wrench=[0.0] * 6,
        ref_position=[0.4, 0.0, 0.3],
        ref_rotvec=z,
        status="ok",
        rejected=0,
        header=Header(seq=step, t_ns=time.time_ns(), tick=step // 10),
    )


def episode(event: str, n: int) -> bytes:
    return encode(Episode(event=event, episode=n, kind="demo", task="peg-in-hole", header=Header(t_ns=time.time_ns())))


def publish_session(rig) -> list[tuple[str, bytes]]:
    """A small session of every kind of key (and one message the recorder refuses), sent in one
    order from one session: what the source recorder should write, in that order."""
    k = rig.keys
    block = dict(congestion_control=zenoh.CongestionControl.BLOCK)
    sent: list[tuple[str, bytes]] = []

    def put(key: str, data: bytes) -> None:
        rig.session.put(key, data, encoding=zenoh.Encoding("application/msgpack"), **block)
        sent.append((key, data))

    put(k.leader_joints, encode(LeaderJoints(q=[0.5] * 6, header=Header(seq=0, t_ns=time.time_ns()))))  # before ep 1
    for n in (1, 2):
        put(k.episodes, episode("start", n))
        for i in range(40):
            step = n * 1000 + i
            t = time.time_ns()
            put(k.leader_joints, encode(LeaderJoints(q=[0.001 * step] * 6, header=Header(seq=step, t_ns=t, tick=step))))
            put(
                k.follower_cmd_pose,
                encode(
                    PoseCommand(position=[0.4, 0.0, 0.3 + 1e-4 * i], rotvec=[0.0] * 3, header=Header(seq=step, t_ns=t, tick=step))
                ),
            )
            put(k.follower_state, encode(state(step)))
            if i % 10 == 0:
                s = state(step)
                block_msg = FollowerSteps(
                    first_step=step,
                    q=[s.q] * 2,
                    position=[s.position] * 2,
                    rotvec=[s.rotvec] * 2,
                    wrench=[s.wrench] * 2,
                    ref_position=[s.ref_position] * 2,
                    ref_rotvec=[s.ref_rotvec] * 2,
                    status=["ok"] * 2,
                    rejected=0,
                    header=Header(seq=step, t_ns=t, tick=step),
                )
                put(k.follower_state, encode(block_msg))
                put(
                    k.follower_camera("front"),
                    encode(CameraFrame(width=2, height=1, rgb=bytes([i, n, 7] * 2), header=Header(seq=step, t_ns=t, tick=step))),
                )
                put(
                    k.leader_feedback,
                    encode(LeaderFeedback(torque=[0.0] * 6, wrench=[float(i)] * 6, header=Header(seq=step, t_ns=t, tick=step))),
                )
            if i == 20:
                rig.session.put(k.follower_state, b"\x93garbage", **block)  # refused: the recorder's quarantine
            time.sleep(0.002)
        put(k.episodes, episode("end", n))
    put(k.leader_joints, encode(LeaderJoints(q=[0.6] * 6, header=Header(seq=9, t_ns=time.time_ns()))))  # after ep 2
    return sent


def hasten_replay(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tools.cli", "replay", *args], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60
    )


def test_replay_republishes_a_recording_byte_for_byte_but_never_the_commands(rig, tmp_path):
    k = rig.keys
    commands = {k.leader_joints, k.follower_cmd_pose}  # this follower obeys the leader
    # 1. record a session
    src_rec = rig.recorder("src")
    published = publish_session(rig)
    per_key: dict[str, int] = {}
    for key, _ in published:
        per_key[key] = per_key.get(key, 0) + 1
    rig.wait_accepted(per_key)
    src = rig.stop(src_rec, "src")
    source = ordered(src)
    data = [(t, d) for t, d in source if t != REJECTED_TOPIC and not is_status(t)]
    assert data == published  # the source recording is what was sent, in order
    assert any(t == REJECTED_TOPIC for t, _ in source) and any(is_status(t) for t, _ in source)

    # 2. the whole recording, as fast as possible, into another recorder: no commands
    dst_rec = rig.recorder("replay1")
    run = hasten_replay(str(src), "--config", str(rig.config), "--as-fast-as-possible", "--json")
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads(run.stdout)  # exactly one JSON object on stdout
    expected = [(t, d) for t, d in data if t not in commands]
    want = {}
    for key, _ in expected:
        want[key] = want.get(key, 0) + 1
    assert report["sent"] == want and report["sent_total"] == len(expected)
    assert {key: e["count"] for key, e in report["skipped"].items() if key in commands} == {
        key: sum(1 for t, _ in data if t == key) for key in commands
    }
    assert all(report["skipped"][key]["reason"].startswith("command") for key in commands)
    assert report["skipped"][REJECTED_TOPIC]["count"] == 2  # the quarantine: never replayed
    assert all(is_status(key) for key in report["skipped"] if key not in commands | {REJECTED_TOPIC})
    assert report["lateness"] is None and report["unmatched_keys"] == []
    rig.wait_accepted(want)
    dst = rig.stop(dst_rec, "replay1")
    replayed = [(t, d) for t, d in ordered(dst) if not is_status(t)]
    assert replayed == expected  # same topics, same order, same bytes; nothing else

    # 3. one episode, commands included (the follower is simulated), at 4x
    dst_rec = rig.recorder("replay2")
    run = hasten_replay(str(src), "--config", str(rig.config), "--episode", "2", "--speed", "4", "--commands", "--json")
    assert run.returncode == 0, run.stderr[-3000:]
    report = json.loads(run.stdout)
    starts = [i for i, (t, d) in enumerate(data) if t == k.episodes and decode(d).event == "start"]
    ends = [i for i, (t, d) in enumerate(data) if t == k.episodes and decode(d).event == "end"]
    episode2 = data[starts[1] : ends[1] + 1]
    assert report["sent_total"] == len(episode2) and report["lateness"] is not None
    assert set(report["skipped"]) <= {REJECTED_TOPIC} | {t for t, _ in source if is_status(t)}
    assert report["outside_episode"] > 0
    rig.wait_accepted({key: sum(1 for t, _ in episode2 if t == key) for key in report["sent"]})
    dst = rig.stop(dst_rec, "replay2")
    assert [(t, d) for t, d in ordered(dst) if not is_status(t)] == episode2

    # 4. --commands with a real arm in the config: refused, naming the backend; nothing sent
    real = rig_config(tmp_path, 1, backend="ur_rtde", name="real.toml")
    run = hasten_replay(str(src), "--config", str(real), "--commands", "--json")
    assert run.returncode == 2 and "ur_rtde" in run.stderr and "never drives a real arm" in run.stderr
    assert run.stdout == ""
    # an episode that does not exist: refused, naming the ones there are
    run = hasten_replay(str(src), "--config", str(rig.config), "--episode", "7")
    assert run.returncode == 2 and "no episode 7" in run.stderr and "1, 2" in run.stderr


def test_the_lab_profile_is_refused_and_its_real_arm_never_commanded():
    """deploy/lab.toml: mtls, a UR follower. The ACL lets no operator or viewer publish data keys,
    and a replay does not borrow an actor's identity: refused, without widening the ACL."""
    from core.config import load_config
    from core.network import Identity, permissions
    from tools.cli.replay import check_commands, check_network, command_keys

    lab = load_config(ROOT / "deploy" / "lab.toml", paths=False)
    with pytest.raises(ValueError, match="mtls"):
        check_network(lab)
    with pytest.raises(ValueError, match="'ur_rtde'"):
        check_commands(lab)
    k = RigKeys(lab.rig.namespace)
    assert command_keys(lab) == {k.follower_cmd_pose, k.leader_joints}
    for ident in [Identity("operator", n) for n in lab.zenoh.operators] + [Identity("viewer", n) for n in lab.zenoh.viewers]:
        assert all(("ingress", "put") not in grants for grants, _ in permissions(lab, ident))
