"""The rig probed from outside, as an outsider on the lab network would: a client that knows only
docs/wire-format.md floods, forges and garbles, kills the recorder; the actors run as processes on
127.0.0.1. Each test reproduces a defect found that way."""

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np
import pinocchio as pin
import pytest
import zenoh

from actors.runtime import free_local_port, router_config, zenoh_config
from core.config import ZenohConfig
from core.io.mcap import part_paths, read_recording
from core.keys import RigKeys
from core.messages import (
    CameraFrame,
    Episode,
    FollowerState,
    FollowerSteps,
    Header,
    LeaderJoints,
    PoseCommand,
    decode,
    encode,
)
from core.recording import REJECTED_TOPIC
from core.safety import SafetyLimits
from core.sim.demos import tool_down_rotation
from core.sim.scenes import build_scene
from core.timing import STEPS_PER_TICK
from tools.adversarial.chaos import log_events, start_launch, wait_for_event
from tools.adversarial.fuzz import FAR_TICK, Fuzzer
from tools.cli.rig_configs import derive_config

ROOT = Path(__file__).resolve().parents[1]
ENV = dict(os.environ, MUJOCO_GL="egl")


def config(
    tmp_path: Path, ns: str, port: int, clock: str, actors: list[str], changes: dict | None = None, task: str = "peg-in-hole"
) -> Path:
    """sim-refine's `actors` (its pose-driven follower, its recorder) with `changes`, on this test's
    namespace, router port and clock."""
    return derive_config(
        "sim-refine",
        tmp_path / "rig.toml",
        namespace=ns,
        port=port,
        clock=clock,
        out_dir=tmp_path / "runs",
        actors=actors,
        changes={"rig.task": task, **(changes or {})},
    )


class Outsider:
    """A Zenoh client of the rig's router that knows only the wire doc."""

    def __init__(self, port: int, ns: str) -> None:
        self.keys = RigKeys(ns)
        self.session = zenoh.open(zenoh_config(ZenohConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",))))
        self.states: list[FollowerState] = []
        self._lock = threading.Lock()

        def on_state(sample: zenoh.Sample) -> None:
            try:
                s = decode(sample.payload.to_bytes())
            except ValueError:
                return
            with self._lock:  # lockstep: a tick's steps come as one follower_steps block
                self.states.extend(s.states() if isinstance(s, FollowerSteps) else [s])

        self.session.declare_subscriber(self.keys.follower_state, on_state)

    def latest(self, timeout: float = 60.0) -> FollowerState:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if self.states:
                    return self.states[-1]
            time.sleep(0.01)
        raise AssertionError("no follower state")

    def state_of_step(self, step: int, timeout: float = 20.0) -> FollowerState:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                for s in reversed(self.states):
                    if s.step == step:
                        return s
            time.sleep(0.001)
        raise AssertionError(f"no follower state of step {step}")

    def wait_alive(self, actor: str, timeout: float = 60.0) -> None:
        """Until the actor's liveliness token is seen: it declares it after its subscriptions and
        queryables, so what is sent next reaches them (a fixed sleep was too short under load)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(r.ok is not None for r in self.session.liveliness().get(self.keys.alive(actor), timeout=1.0)):
                return
            time.sleep(0.05)
        raise AssertionError(f"{actor} never came alive")

    def rpc(self, actor: str, verb: str, payload: bytes | None = None) -> tuple[bool, dict]:
        replies = list(self.session.get(self.keys.rpc(actor, verb), payload=payload, timeout=15.0))
        assert replies, f"no reply from {actor} {verb}"
        r = replies[0]
        body = (r.ok or r.err).payload.to_bytes()
        return r.ok is not None, msgpack.unpackb(body)

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def actor_process(tmp_path):
    """Start `hasten actor NAME --config CFG [ARGS]` processes; stop them at the end (SIGTERM)."""
    procs = []
    router = {}

    def start(cfg: Path, name: str, port: int, *args: str) -> subprocess.Popen:
        if port not in router:
            router[port] = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
        log = open(tmp_path / f"{name}-{len(procs)}.log", "w")  # noqa: SIM115 - the child owns it
        p = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", "actor", name, "--config", str(cfg), *args], cwd=ROOT, env=ENV, stderr=log
        )
        p.log_path = Path(log.name)
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            p.wait(timeout=30)
    for r in router.values():
        r.close()


def stopped_inputs(proc: subprocess.Popen) -> dict:
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 0
    ev = [e for e in log_events(proc.log_path) if e.get("event") == "stopped"]
    assert ev, proc.log_path.read_text()[-2000:]
    return ev[-1]["inputs"]


def pose_cmd(position, rotvec, tick: int) -> bytes:
    return encode(
        PoseCommand(position=list(position), rotvec=list(rotvec), header=Header(seq=tick, t_ns=time.time_ns(), tick=tick))
    )


# --- the follower --------------------------------------------------------------------------------


@pytest.mark.wallclock
@pytest.mark.alone  # a 50 Hz stream on the wall clock beside a flood: beside the rest, once 4 of its 200 were not taken
def test_a_flood_neither_starves_the_stream_nor_goes_uncounted(tmp_path, actor_process):
    """Once, its input ring silently overwrote commands under load and a flood from another session
    starved the 50 Hz stream; a 10 MB payload stalled the control loop while it was decoded."""
    port, ns = free_local_port(), "test/flood"
    cfg = config(tmp_path, ns, port, "realtime", ["follower"])
    follower = actor_process(cfg, "follower", port)
    legit, intruder = Outsider(port, ns), Outsider(port, ns)
    try:
        first = legit.latest()
        center = np.array(first.position)
        # BLOCK on both: nothing is lost in transit, so the follower's counts can be checked exactly.
        block = {"congestion_control": zenoh.CongestionControl.BLOCK}
        pub = legit.session.declare_publisher(legit.keys.follower_cmd_pose, **block)
        flood_pub = intruder.session.declare_publisher(intruder.keys.follower_cmd_pose, **block)
        stop, flooded = threading.Event(), [0]

        def flood() -> None:
            fuzz = Fuzzer(3)
            while not stop.is_set():
                flood_pub.put(fuzz.payload("pose_command")[1])
                flooded[0] += 1
            for _ in range(3):  # and a few 10 MB payloads
                flood_pub.put(msgpack.packb({"v": 1, "type": "pose_command", "pad": b"\0" * 10_000_000}))
                flooded[0] += 1

        thread = threading.Thread(target=flood)
        ticks = 200
        for k in range(ticks):
            if k == 20:
                thread.start()
            if k == 170:
                stop.set()
                thread.join()
            target = center + 0.005 * np.array([np.cos(k / 20) - 1, np.sin(k / 20), 0.0])
            pub.put(pose_cmd(target, first.rotvec, k))
            time.sleep(0.02)
        time.sleep(1.0)
        last = legit.latest()
        with legit._lock:
            states = list(legit.states)
    finally:
        legit.close()
        intruder.close()
    # The arm stayed in its workspace box and the tracked reference within its speed limit throughout.
    limits = SafetyLimits()
    ref = np.array([s.ref_position for s in states])
    assert np.all(ref >= limits.workspace_min) and np.all(ref <= limits.workspace_max)
    steps = np.diff(np.array([s.step for s in states]))
    moved = np.linalg.norm(np.diff(ref, axis=0), axis=1)
    assert np.all(moved <= limits.max_speed_m_s * 0.002 * np.maximum(steps, 1) + 1e-9)
    inputs = stopped_inputs(follower)
    received, accepted, rejected, dropped = inputs[f"{ns}/follower/cmd/pose"]
    assert flooded[0] > 2000
    assert received == ticks + flooded[0]  # every message that was sent arrived, and is counted
    assert accepted == ticks and dropped == 0  # every legitimate command was taken: none starved
    assert rejected == flooded[0]  # and every hostile one refused (none is a command of the stream)
    assert last.rejected == flooded[0] and last.status in ("ok", "holding")
    # It followed the stream to its end (then, stale, it holds the tool where it is).
    assert any(np.allclose(s.ref_position, target, atol=1e-9) for s in states)


@pytest.mark.wallclock
def test_commands_and_rpcs_are_checked_as_the_wire_doc_says(tmp_path, actor_process):
    port, ns = free_local_port(), "test/wire"
    cfg = config(tmp_path, ns, port, "realtime", ["follower"])
    follower = actor_process(cfg, "follower", port)
    c = Outsider(port, ns)
    try:
        first = c.latest()
        p0 = np.array(first.position)
        pub = c.session.declare_publisher(c.keys.follower_cmd_pose)
        body = msgpack.unpackb(pose_cmd(p0, first.rotvec, 0))
        pub.put(msgpack.packb({**body, "v": 1.0}))  # 1.0 == 1 in Python: once accepted
        pub.put(msgpack.packb({**body, "v": True}))
        pub.put(pose_cmd(p0, first.rotvec, 0))  # the stream starts (and stays live: no pause > 100 ms)
        jump = p0 + np.array([0.08, 0.0, 0.0])
        pub.put(pose_cmd(jump, first.rotvec, 1))  # an 80 mm jump: refused ...
        pub.put(pose_cmd(jump, first.rotvec, 2))  # ... and refused again (it was once accepted the second time)
        pub.put(pose_cmd(p0 + np.array([0.001, 0, 0]), first.rotvec, 3))  # the next good one passes
        time.sleep(0.3)
        assert c.latest().rejected == 4
        with c._lock:  # it tracked the good one (and then, the stream stale, held the tool in place)
            refs = [np.array(st.ref_position) for st in c.states]
        assert any(np.allclose(r, p0 + np.array([0.001, 0, 0]), atol=1e-9) for r in refs)
        # RPCs: msgpack replies, junk refused with the reason, nothing counted as a rejected command.
        ok, reply = c.rpc("follower", "reset", b"please")
        assert not ok and "payload" in reply["error"]
        ok, reply = c.rpc("follower", "reset")
        assert ok and reply == {"ok": True, "cleared": False}  # no stop to clear: nothing changed
        outside = msgpack.packb({"position": [0.3, 0.5, 0.9], "rotvec": list(first.rotvec)})
        ok, reply = c.rpc("follower", "reset_scene", outside)
        assert not ok and "outside the workspace box" in reply["error"]
        time.sleep(0.1)
        assert c.latest().rejected == 4
    finally:
        c.close()
    inputs = stopped_inputs(follower)
    assert inputs[f"{ns}/follower/@rpc/reset"] == [2, 1, 1, 0]
    assert inputs[f"{ns}/follower/@rpc/reset_scene"] == [1, 0, 1, 0]


@pytest.mark.wallclock
def test_reset_scene_does_not_clear_a_protective_stop(tmp_path, actor_process):
    port, ns = free_local_port(), "test/stopscene"
    safety = {"actors.follower.safety": {"force_limit_n": 3.0}}
    actor_process(config(tmp_path, ns, port, "realtime", ["follower"], safety, task="flat-erase"), "follower", port)
    c = Outsider(port, ns)
    try:
        first = c.latest()
        p0 = np.array(first.position)
        pub = c.session.declare_publisher(c.keys.follower_cmd_pose)
        for k in range(150):  # press into the board: above the 3 N limit
            pub.put(pose_cmd([p0[0], p0[1], p0[2] - 0.002 * min(k, 45)], first.rotvec, k))
            time.sleep(0.02)
        assert c.latest().status == "protective_stop"
        request = msgpack.packb({"position": list(p0), "rotvec": list(first.rotvec)})
        ok, reply = c.rpc("follower", "reset_scene", request)
        assert not ok and "protective stop" in reply["error"]
        time.sleep(0.1)
        assert c.latest().status == "protective_stop"  # still stopped: only @rpc/reset clears it
    finally:
        c.close()


def test_lockstep_results_do_not_depend_on_the_follower_s_history(tmp_path, actor_process):
    """Once, a scene reset started its inverse kinematics from the current joints (results moved
    5-14 % after a restart), and a rejected message still advanced the simulation and set the tick."""
    port, ns = free_local_port(), "test/history"
    cfg = config(tmp_path, ns, port, "lockstep", ["follower"])
    follower = actor_process(cfg, "follower", port)
    c = Outsider(port, ns)
    pub = c.session.declare_publisher(c.keys.follower_cmd_pose, congestion_control=zenoh.CongestionControl.BLOCK)
    start = build_scene("peg-in-hole").center + np.array([0.0, 0.0, 0.06])  # where the follower starts
    rotvec = pin.log3(tool_down_rotation()).tolist()
    reference = [start + np.array([0.0004 * k, -0.0002 * k, -0.0003 * k]) for k in range(40)]

    def play(first_tick: int, noise_run: int) -> np.ndarray:
        ok, reply = c.rpc(
            "follower",
            "reset_scene",
            msgpack.packb({"position": list(start), "rotvec": rotvec, "noise_run": noise_run, "tick": first_tick}),
        )
        assert ok, reply
        rows = []
        for k, p in enumerate(reference):
            tick = first_tick + k
            pub.put(pose_cmd(p, rotvec, tick))
            s = c.state_of_step(tick * STEPS_PER_TICK + STEPS_PER_TICK - 1)
            assert s.header.tick == tick and s.header.t_ns == (tick * STEPS_PER_TICK + STEPS_PER_TICK - 1) * 2_000_000
            rows.append(s.position + s.rotvec + s.wrench + s.q)
        return np.array(rows)

    try:
        c.wait_alive("follower")
        # 24 garbage messages and commands for ticks it does not expect: nothing moves, nothing is published.
        fuzz = Fuzzer(9)
        before = len(c.states)
        for k in range(24):
            pub.put(fuzz.payload("pose_command")[1] if k % 2 else pose_cmd(start, rotvec, 123456789))
        time.sleep(1.0)
        assert len(c.states) == before == 0
        first = play(0, noise_run=7)
        play(40, noise_run=3)  # something else in between ...
        elsewhere = start + np.array([0.02, 0.03, 0.01])
        c.rpc("follower", "reset_scene", msgpack.packb({"position": list(elsewhere), "rotvec": rotvec, "tick": 80}))
        for k in range(30):
            pub.put(pose_cmd(elsewhere + np.array([0.0, 0.0005 * k, 0.0]), rotvec, 80 + k))
            c.state_of_step((80 + k) * STEPS_PER_TICK + 9)
        again = play(1000, noise_run=7)
        np.testing.assert_array_equal(again, first)  # bit for bit
        follower.send_signal(signal.SIGKILL)  # ... and a new process
        follower.wait()
        actor_process(cfg, "follower", port)
        time.sleep(4.0)
        restarted = play(5000, noise_run=7)
        np.testing.assert_array_equal(restarted, first)
    finally:
        c.close()


# --- the recorder ---------------------------------------------------------------------------------


# and sim-refine's follower
RECORDER_RIG = {"supervisor.stop_timeout_s": 5.0, "actors.recorder.backoff_s": 0.2, "actors.recorder.flush_s": 1.0}


@pytest.mark.wallclock
def test_a_restarted_recorder_continues_the_session_and_never_overwrites_one(tmp_path):
    """Once, a restarted recorder opened its file from scratch: a 74 MB session became 0.22 MB."""
    port, ns = free_local_port(), "test/rec"
    cfg = config(tmp_path, ns, port, "realtime", ["recorder", "follower"], RECORDER_RIG)
    log = tmp_path / "launch.log"
    proc = start_launch(cfg, "s1", log)
    keys = RigKeys(ns)
    accepted: list[tuple[int, int]] = []  # (status time, follower states the recorder accepted), as the recorder says

    def on_status(sample: zenoh.Sample) -> None:
        st = decode(sample.payload.to_bytes())
        accepted.append((st.header.t_ns, st.inputs.get(keys.follower_state, [0, 0])[1]))

    def recorded_since(t_ns: int, n: int, timeout: float = 90.0) -> None:
        """Until a status the recorder sent after `t_ns` counts `n` accepted follower states, and a
        flush period more: fixed sleeps were too short under load (once, 3 of them before the kill)."""
        deadline = time.monotonic() + timeout
        while not any(t > t_ns and a >= n for t, a in list(accepted)):
            assert time.monotonic() < deadline and proc.poll() is None, accepted[-3:]
            time.sleep(0.1)
        time.sleep(2 * RECORDER_RIG["actors.recorder.flush_s"])

    first = wait_for_event(log, lambda e: e.get("event") == "recording")
    client = zenoh.open(zenoh_config(ZenohConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",))))
    try:
        client.declare_subscriber(keys.status("recorder"), on_status)
        recorded_since(0, 200)
        pid = wait_for_event(log, lambda e: e.get("event") == "spawned" and e.get("name") == "recorder")["pid"]
        killed_ns = time.time_ns()
        os.kill(pid, signal.SIGKILL)
        wait_for_event(log, lambda e: e.get("event") == "recording" and e.get("part") == 1)
        recorded_since(killed_ns, 200)  # the restarted recorder has subscribed and written
    finally:
        client.close()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    path = Path(first["path"])
    parts = part_paths(path)
    assert [p.name for p in parts] == ["session.mcap", "session.1.mcap"]
    rec = read_recording(path, keep_messages=True)
    assert [p["truncated"] for p in rec.parts] == [True, False]
    states = [decode(m.data) for m in rec.topic(f"{ns}/follower/state")]
    t = np.array([s.header.t_ns for s in states]) / 1e9
    seq = np.array([s.header.seq for s in states])
    assert np.all(np.diff(seq) > 0)  # one follower, both parts in order
    assert rec.parts[0]["messages"] > 100  # what was recorded before the kill is still there ...
    assert rec.parts[1]["messages"] > 100  # ... and the restarted recorder's part follows it
    assert t[-1] > t[0]
    size = path.stat().st_size
    # Another launch onto the same file: the recorder refuses, names the file, and leaves it alone.
    out = subprocess.run(
        [sys.executable, "-m", "tools.cli", "actor", "recorder", "--config", str(cfg), "--session", "s1"],
        cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert out.returncode == 3 and "never overwrites" in out.stderr and str(path) in out.stderr
    assert path.stat().st_size == size and len(part_paths(path)) == 2
    # Launched: the supervisor stops the rig at once instead of restarting the recorder.
    again = subprocess.run(
        [sys.executable, "-m", "tools.cli", "launch", str(cfg), "--session", "s1", "--quiet"],
        cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert again.returncode == 3 and "never overwrites" in again.stderr
    assert path.stat().st_size == size and len(part_paths(path)) == 2


@pytest.mark.wallclock
def test_nothing_a_process_sends_can_crash_or_corrupt_the_recorder(tmp_path, actor_process):
    """Once, one episode with t_ns = 1e30 overflowed the MCAP writer and killed the recorder."""
    port, ns = free_local_port(), "test/evil"
    cfg = config(tmp_path, ns, port, "realtime", ["recorder"])
    recorder = actor_process(cfg, "recorder", port)
    c = Outsider(port, ns)
    keys = c.keys
    try:
        block = {"congestion_control": zenoh.CongestionControl.BLOCK}
        episodes = c.session.declare_publisher(keys.episodes, **block)
        # The recorder takes all of the namespace with one subscriber: once its route is known, every
        # put below reaches it (a fixed sleep lost the first few under load).
        deadline = time.monotonic() + 60.0
        while not episodes.matching_status.matching:
            assert recorder.poll() is None and time.monotonic() < deadline, "the recorder never subscribed"
            time.sleep(0.05)
        ep = msgpack.unpackb(encode(Episode(event="start", episode=1, kind="demo", task="peg-in-hole")))
        evil = [
            msgpack.packb({**ep, "t_ns": 1e30}),
            msgpack.packb({**ep, "t_ns": 2**64 - 1}),
            msgpack.packb({**ep, "task": "x" * 100_000}),
            msgpack.packb({**ep, "episode": -1}),
        ]
        for payload in evil:
            episodes.put(payload)
        state_pub = c.session.declare_publisher(keys.follower_state, **block)
        state_pub.put(b"\0" * 10_000_000)  # 10 MB on a 500 Hz key
        frame = encode(CameraFrame(width=1, height=1, rgb=b"\0\0\0"))
        for k in range(100):  # valid frames on more keys than a rig has: channels are capped
            c.session.put(f"{ns}/follower/camera/cam{k}", frame, **block)
        c.session.put(f"{ns}/not/a/key", b"x", **block)
        fuzz = Fuzzer(11)
        fuzzed = 0
        for key, mtype in (
            (keys.leader_joints, "leader_joints"),
            (keys.follower_state, "follower_state"),
            (keys.episodes, "episode"),
        ):
            pub = c.session.declare_publisher(key, **block)
            for _ in range(700):
                pub.put(fuzz.payload(mtype)[1])
                fuzzed += 1
        genuine = [encode(LeaderJoints(q=[0.01 * k] * 6, header=Header(seq=k, t_ns=k, tick=k))) for k in range(100)]
        joints = c.session.declare_publisher(keys.leader_joints, **block)
        for payload in genuine:
            joints.put(payload)
        time.sleep(2.0)
    finally:
        c.close()
    inputs = stopped_inputs(recorder)  # it is still running, and stops cleanly
    path = next((tmp_path / "runs").glob("*/session.mcap"))
    rec = read_recording(path, keep_messages=True)
    assert not rec.truncated and len(rec.parts) == 1
    recorded = [m.data for m in rec.topic(keys.leader_joints) if decode(m.data).header.tick < FAR_TICK]
    assert recorded == genuine  # the genuine messages, byte for byte (the fuzzer's valid ones have far ticks)
    totals = np.array([v for k, v in inputs.items() if "@rpc" not in k and k != keys.status("recorder")]).sum(axis=0)
    assert totals[0] == totals[1] + totals[2] + totals[3] and totals[3] == 0
    assert totals[0] == len(evil) + 1 + 100 + 1 + fuzzed + len(genuine)
    quarantine = rec.topic(REJECTED_TOPIC)
    assert len(quarantine) == totals[2] >= len(evil) + 1 + (100 - 32) + 1
    reasons = [msgpack.unpackb(m.data)["error"] for m in quarantine]
    assert any("t_ns" in r for r in reasons) and any("exceed the limit" in r for r in reasons)
    cameras = [c for c in rec.channels.values() if "/camera/cam" in c.topic]
    assert len(cameras) == 32  # keys beyond the rig's own are capped; the rig's own are not crowded out
    assert json.loads(rec.metadata["recorder-inputs"][keys.leader_joints]) == inputs[keys.leader_joints]


@pytest.mark.wallclock
def test_every_class_of_hostile_payload_is_refused_and_counted_and_the_loop_runs_on(tmp_path, actor_process):
    """The classes `hasten bench hostile` times (deep nesting of arrays and of maps, many containers,
    huge ints, long strings, wrong types, a burst of far-away ticks), 4 KiB at most, sent by another
    process that knows only the wire doc: each message is refused on arrival, or (the burst's
    well-formed ones) dropped from the full queue, all counted; the follower's states go on through
    them, and the stream after them is followed. (A payload of many containers once stalled the 500 Hz
    loop for a full garbage collection of the follower's heap; how long the loop takes meanwhile is
    the bench's to measure.)"""
    from tools.bench.hostile import payload_classes

    port, ns = free_local_port(), "test/classes"
    cfg = config(tmp_path, ns, port, "realtime", ["follower"])
    follower = actor_process(cfg, "follower", port)
    legit = Outsider(port, ns)
    payloads = [
        p
        for name, ps in payload_classes().items()
        for k in range(1000 if name.startswith("burst") else 50)
        for p in [ps[k % len(ps)]]
    ]
    assert all(len(p) <= 4096 for p in payloads)
    (tmp_path / "payloads.msgpack").write_bytes(msgpack.packb(payloads))
    intruder = (
        "import sys, msgpack, zenoh\n"
        "from actors.runtime import zenoh_config\nfrom core.config import ZenohConfig\n"
        f"s = zenoh.open(zenoh_config(ZenohConfig(mode='client', connect=('tcp/127.0.0.1:{port}',))))\n"
        f"pub = s.declare_publisher('{ns}/follower/cmd/pose', congestion_control=zenoh.CongestionControl.BLOCK)\n"
        # Sent once the route to the follower's subscriber is known, and flushed before closing: a
        # put before that, or still queued at the close, is lost on the way (seen once: 48 of 1,300).
        "import time\nt = time.monotonic()\n"
        "while not pub.matching_status.matching and time.monotonic() - t < 10: time.sleep(0.01)\n"
        f"for p in msgpack.unpackb(open(sys.argv[1], 'rb').read()): pub.put(p)\n"
        "time.sleep(1.0)\ns.close()\n"
    )
    try:
        first = legit.latest()
        sent = subprocess.run([sys.executable, "-c", intruder, str(tmp_path / "payloads.msgpack")], cwd=ROOT, env=ENV, timeout=60)
        assert sent.returncode == 0
        time.sleep(0.5)
        mid = legit.latest().step
        pub = legit.session.declare_publisher(legit.keys.follower_cmd_pose, congestion_control=zenoh.CongestionControl.BLOCK)
        for k in range(50):
            pub.put(pose_cmd(first.position, first.rotvec, k))
            time.sleep(0.02)
        time.sleep(0.5)
        last = legit.latest()
    finally:
        legit.close()
    assert last.step > mid > first.step  # the loop ran on through them and after
    received, accepted, rejected, dropped = stopped_inputs(follower)[f"{ns}/follower/cmd/pose"]
    assert (received, accepted, rejected + dropped) == (len(payloads) + 50, 50, len(payloads))
    assert last.rejected == rejected
