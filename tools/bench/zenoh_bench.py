"""`hasten bench zenoh`: the rig's middleware measured with real processes on 127.0.0.1.

- latency: a leader-joints publisher and a subscriber in two processes, one-way time from the
  sender's wall clock in the payload to the receiver's (same machine, same clock), 500 msgs/s;
- loop period: the real follower actor (sim backend, realtime) for `duration_s`, periods from the
  sender timestamps of its 500 Hz state; a missed deadline is a period over 1.5x nominal;
- stalled recorder: the same loop while a recorder records the state, SIGSTOPped for 2 s a third of
  the way in; the steps from the stall to 0.5 s after it are reported apart;
- lockstep: the sim-teleop rig (peg-in-hole, no camera) in lockstep, simulated over wall time, with
  the recorder recording every control step (and without it);
- recorder: a publisher process at the rig's full rate (500 Hz state, 50 Hz leader joints, 50 Hz
  160x120 camera frames) into the real recorder actor; recorded over sent, and its CPU share;
- security (`bench_security`, `--security`): the cost of the lab profile, open against mtls side by
  side, each through the real host router process (`hasten router`; the loop under the supervisor):
  latency between the `leader` and `follower` identities, the follower's loop with a recorder, and
  the router's CPU share; repeats interleaved (open, mtls, open, mtls, ...), medians and mtls/open.
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from actors.runtime import free_local_port, wait_listening
from core.timing import ticks_to_s
from tools.cli.rig_configs import derive_config

ROOT = Path(__file__).resolve().parents[2]
# sim-teleop's follower without its camera, its leader restarted by the default policy
TELEOP_AS_BENCHED = ["actors.follower.camera_rate_hz", "actors.follower.camera_width", "actors.follower.camera_height"]


def _config(
    dirpath: Path, port: int, clock: str, actors: list[str], remove: tuple[str, ...] = (), changes: dict | None = None
) -> Path:
    """sim-teleop's `actors` on the peg as the rig `bench/rig`, its router on `port`; `remove` and
    `changes` as derive_config's."""
    return derive_config(
        "sim-teleop",
        dirpath / f"bench-{clock}.toml",
        namespace="bench/rig",
        port=port,
        clock=clock,
        out_dir=dirpath / "runs",
        actors=actors,
        remove=[*TELEOP_AS_BENCHED, *remove] if "follower" in actors else list(remove),
        changes={"rig.task": "peg-in-hole", **(changes or {})},
    )


def _run(args: list[str], **kw) -> subprocess.Popen:
    env = dict(os.environ, MUJOCO_GL="egl")
    return subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, env=env, **kw)


def _percentiles(values: np.ndarray, ps: tuple[float, ...]) -> dict:
    return {f"p{str(p).replace('.', '')}": round(float(np.percentile(values, p)), 1) for p in ps}


# --- helpers run as child processes -----------------------------------------------------------------
FRAME_KEY = "bench/lat/follower/camera/front"
FRAME_SIZE = (640, 480)  # larger than the rig's default camera: the stress case for the command stream
FRAME_RATE_HZ = 30.0


def _child_subscriber(port: int, n: int, out: str, frames: bool = False) -> None:
    import zenoh

    from actors.runtime import zenoh_config
    from core.config import ZenohConfig
    from core.messages import decode

    s = zenoh.open(zenoh_config(ZenohConfig(embedded_router=f"tcp/127.0.0.1:{port}")))
    sub = s.declare_subscriber("bench/lat/leader/joints", zenoh.handlers.FifoChannel(4096))
    received = [0]
    if frames:  # as the recorder or the policy: the frames come over the same link as the commands
        s.declare_subscriber(FRAME_KEY, lambda sample: received.__setitem__(0, received[0] + 1))
    print("ready", flush=True)
    lat = []
    while len(lat) < n:
        sample = sub.recv()
        now = time.time_ns()
        lat.append((now - decode(sample.payload.to_bytes()).header.t_ns) / 1000.0)
    Path(out).write_text(json.dumps(lat))
    s.close()


def _child_publisher(port: int, rate_hz: float, n: int, camera: bool) -> None:
    import zenoh

    from actors.runtime import REALTIME_QOS, RECORDED_QOS, zenoh_config
    from core.config import ZenohConfig
    from core.keys import RigKeys
    from core.messages import CameraFrame, FollowerState, Header, LeaderJoints, encode

    s = zenoh.open(zenoh_config(ZenohConfig(embedded_router=f"tcp/127.0.0.1:{port}")))
    keys = RigKeys("bench/lat" if not camera else "bench/rig")
    joints = s.declare_publisher(keys.leader_joints, **REALTIME_QOS)
    state = s.declare_publisher(keys.follower_state, **RECORDED_QOS)  # as the follower publishes it
    cam = s.declare_publisher(keys.follower_camera("front"))
    time.sleep(1.0)
    rgb = bytes(160 * 120 * 3)
    zero6, zero3 = [0.0] * 6, [0.0] * 3
    period = 1.0 / rate_hz
    start = time.perf_counter()
    sent = {"joints": 0, "state": 0, "camera": 0}
    for k in range(n):
        delay = start + k * period - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        h = Header(seq=k, t_ns=time.time_ns(), tick=k // 10)
        if not camera:
            joints.put(encode(LeaderJoints(q=zero6, header=h)))
            sent["joints"] += 1
            continue
        st = FollowerState(
            step=k,
            q=zero6,
            position=zero3,
            rotvec=zero3,
            wrench=zero6,
            ref_position=zero3,
            ref_rotvec=zero3,
            status="ok",
            rejected=0,
            header=h,
        )
        state.put(encode(st))
        sent["state"] += 1
        if k % 10 == 0:
            joints.put(encode(LeaderJoints(q=zero6, header=Header(seq=k // 10, t_ns=h.t_ns, tick=k // 10))))
            cam.put(encode(CameraFrame(width=160, height=120, rgb=rgb, header=Header(seq=k // 10, t_ns=h.t_ns, tick=k // 10))))
            sent["joints"] += 1
            sent["camera"] += 1
    time.sleep(0.5)
    print(json.dumps(sent), flush=True)
    s.close()


def _child_secure_subscriber(cfg: str, n: int, out: str, quiet_s: float = 3.0) -> None:
    """The `follower` identity of `cfg`, a client of the host router: one-way latencies of the
    leader joints, until `n` arrived or none came for `quiet_s` (a dropped one never comes)."""
    import threading

    import zenoh

    from actors.runtime import open_session
    from core.config import load_config
    from core.keys import RigKeys
    from core.messages import decode
    from core.network import Identity

    config = load_config(cfg, paths=False)
    s = open_session(config, Identity("actor", "follower"), SECURITY_HOST)
    sub = s.declare_subscriber(RigKeys(config.rig.namespace).leader_joints, zenoh.handlers.FifoChannel(4096))
    lat: list[float] = []
    last = [time.monotonic()]
    done = threading.Event()

    def receive() -> None:  # as _child_subscriber: a blocking recv, the stamp taken at once
        while len(lat) < n:
            try:
                sample = sub.recv()
            except Exception:  # the session closed: some were dropped (the stream drops under pressure)
                return
            now = time.time_ns()
            lat.append((now - decode(sample.payload.to_bytes()).header.t_ns) / 1000.0)
            last[0] = time.monotonic()
        done.set()

    threading.Thread(target=receive, daemon=True).start()
    print("ready", flush=True)
    deadline = time.monotonic() + 120
    while not done.wait(0.2):
        if (lat and time.monotonic() - last[0] > quiet_s) or time.monotonic() > deadline:
            break
    Path(out).write_text(json.dumps(lat[:n]))
    s.close()


def _child_secure_publisher(cfg: str, rate_hz: float, n: int) -> None:
    """The `leader` identity of `cfg`: `n` leader joints at `rate_hz`, QoS as the leader's."""
    from actors.runtime import REALTIME_QOS, open_session
    from core.config import load_config
    from core.keys import RigKeys
    from core.messages import Header, LeaderJoints, encode
    from core.network import Identity

    config = load_config(cfg, paths=False)
    s = open_session(config, Identity("actor", "leader"), SECURITY_HOST)
    joints = s.declare_publisher(RigKeys(config.rig.namespace).leader_joints, **REALTIME_QOS)
    time.sleep(1.0)  # the router has told this client of the subscriber
    zero6 = [0.0] * 6
    period = 1.0 / rate_hz
    print("sending", flush=True)
    start = time.perf_counter()
    for k in range(n):
        delay = start + k * period - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        joints.put(encode(LeaderJoints(q=zero6, header=Header(seq=k, t_ns=time.time_ns(), tick=k))))
    print(json.dumps({"sent": n, "wall_s": round(time.perf_counter() - start, 3)}), flush=True)
    time.sleep(0.5)
    s.close()


# --- the measurements -----------------------------------------------------------------------------------
def _child_frames(port: int, seconds: float) -> None:
    """Camera frames (FRAME_SIZE RGB, FRAME_RATE_HZ) on FRAME_KEY with the camera's QoS (actors/follower.py:
    default priority, BLOCK, not express) for `seconds`."""
    import zenoh

    from actors.runtime import zenoh_config
    from core.config import ZenohConfig
    from core.messages import CameraFrame, Header, encode

    s = zenoh.open(zenoh_config(ZenohConfig(embedded_router=f"tcp/127.0.0.1:{port}")))
    pub = s.declare_publisher(FRAME_KEY, congestion_control=zenoh.CongestionControl.BLOCK)
    w, h = FRAME_SIZE
    rgb = bytes(w * h * 3)
    print("ready", flush=True)
    start, k = time.perf_counter(), 0
    while time.perf_counter() - start < seconds:
        pub.put(encode(CameraFrame(width=w, height=h, rgb=rgb, header=Header(seq=k, t_ns=time.time_ns(), tick=k))))
        k += 1
        time.sleep(max(0.0, start + k / FRAME_RATE_HZ - time.perf_counter()))
    s.close()


def bench_latency(n: int = 1000, frames: bool = False) -> dict:
    """One-way leader-joints latency at 500 msgs/s; with `frames`, while camera frames flow to the
    same subscriber process from a third one (the command stream's priority and express against a
    large message on another key)."""
    import zenoh

    from actors.runtime import router_config

    port = free_local_port()
    router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
    cam = None
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "lat.json"
        args = ["tools.bench.zenoh_bench", "sub", str(port), str(n), str(out), "1" if frames else "0"]
        sub = _run(args, stdout=subprocess.PIPE, text=True)
        sub.stdout.readline()
        if frames:
            cam = _run(["tools.bench.zenoh_bench", "frames", str(port), str(n / 500 + 10)], stdout=subprocess.PIPE, text=True)
            cam.stdout.readline()
            time.sleep(1.0)  # frames flowing before the first command
        pub = _run(["tools.bench.zenoh_bench", "pub", str(port), "500", str(n + 20), "0"], stdout=subprocess.PIPE, text=True)
        pub.communicate(timeout=120)
        sub.wait(timeout=60)
        lat = np.array(json.loads(out.read_text()))
        if cam is not None:
            cam.kill()
            cam.wait()
    router.close()
    return _percentiles(lat, (50, 99))


def bench_follower_loop(duration_s: float, stall_recorder_s: float = 0.0) -> dict:
    """The realtime follower's state periods. With `stall_recorder_s`, a recorder records the state
    and is stopped (SIGSTOP) for that long a third of the way in: a slow subscriber must cost the
    arm nothing (late steps during the stall are counted apart)."""
    import zenoh

    from actors.runtime import router_config, zenoh_config
    from core.config import ZenohConfig
    from core.messages import decode

    port = free_local_port()
    router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
    with tempfile.TemporaryDirectory() as d:
        actors = ["follower", "leader"] + (["recorder"] if stall_recorder_s else [])
        pose_driven = {"actors.follower.source": "pose", "actors.leader.wait_for": ["follower"]}
        cfg = _config(Path(d), port, "realtime", actors, ("actors.leader.restart",), pose_driven)
        follower = _run(["tools.cli", "actor", "follower", "--config", str(cfg)], stderr=subprocess.DEVNULL)
        recorder = None
        if stall_recorder_s:
            recorder = _run(
                ["tools.cli", "actor", "recorder", "--config", str(cfg), "--session", "stall"], stderr=subprocess.DEVNULL
            )
        s = zenoh.open(zenoh_config(ZenohConfig(embedded_router=f"tcp/127.0.0.1:{port}")))
        sub = s.declare_subscriber("bench/rig/follower/state", zenoh.handlers.FifoChannel(1 << 17))
        t: list[int] = []
        _wait_first_state(sub)
        if recorder is not None:
            time.sleep(3.0)  # the recorder is up and subscribed
        start = time.monotonic()
        end = start + duration_s
        stall_at, stalled = start + duration_s / 3, None
        while time.monotonic() < end:
            if recorder is not None and stalled is None and time.monotonic() >= stall_at:
                stalled = (time.time_ns(), time.time_ns() + int(stall_recorder_s * 1e9))
                recorder.send_signal(signal.SIGSTOP)
            if recorder is not None and stalled is not None and time.time_ns() >= stalled[1] and recorder.poll() is None:
                recorder.send_signal(signal.SIGCONT)
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.001)
                continue
            t.append(decode(sample.payload.to_bytes()).header.t_ns)
        for proc in (follower, recorder):
            if proc is not None:
                proc.send_signal(signal.SIGCONT)
                proc.send_signal(signal.SIGTERM)
                proc.wait(timeout=30)
        s.close()
    router.close()
    stamps = np.array(t)
    periods, out = _period_stats(stamps)
    if stalled is not None:
        # Steps stamped from the stall until 0.5 s after it ended (the recorder's backlog drains).
        during = (stamps[1:] >= stalled[0]) & (stamps[1:] <= stalled[1] + 500_000_000)
        p = periods[during]
        out |= {
            "stall_steps": int(p.size),
            "stall_missed": int(np.sum(p > 1.5 * 2000.0)),
            "stall_max_us": round(float(p.max()), 1),
        }
        out |= {"stall_" + k: v for k, v in _percentiles(p, (50, 99, 99.9)).items()}
    return out


def _wait_first_state(sub, timeout_s: float = 60.0) -> None:
    """Until the follower is up (its first state arrives)."""
    deadline = time.monotonic() + timeout_s
    while sub.try_recv() is None:
        if time.monotonic() > deadline:
            raise RuntimeError(f"the follower published no state within {timeout_s:g} s")
        time.sleep(0.01)


def _period_stats(stamps: np.ndarray) -> tuple[np.ndarray, dict]:
    """The periods (µs) between the 500 Hz state stamps (ns), their percentiles, and the missed
    deadlines (a period over 1.5x nominal)."""
    periods = np.diff(stamps) / 1000.0
    out = _percentiles(periods, (50, 99, 99.9))
    return periods, out | {"missed": int(np.sum(periods > 1.5 * 2000.0)), "ticks": len(periods)}


def bench_lockstep(recorder: bool = True) -> float:
    """The sim-teleop rig in lockstep, simulated seconds per wall second; with the recorder
    recording every control step (the rig as refinement runs it)."""
    port = free_local_port()
    with tempfile.TemporaryDirectory() as d:
        actors = ["follower", "leader"] + (["recorder"] if recorder else [])
        cfg = _config(Path(d), port, "lockstep", actors, ("actors.leader.restart",))
        proc = _run(["tools.cli", "launch", str(cfg), "--quiet"], stderr=subprocess.PIPE, text=True)
        _, err = proc.communicate(timeout=600)
    done = [json.loads(line) for line in err.splitlines() if '"demo_done"' in line]
    if not done:
        raise RuntimeError(f"lockstep rig did not finish:\n{err[-2000:]}")
    return round(ticks_to_s(done[0]["ticks"] + done[0].get("preroll_ticks", 0)) / done[0]["wall_s"], 2)


def bench_recorder(seconds: float = 10.0) -> dict:
    from core.io.mcap import read_recording

    port = free_local_port()
    with tempfile.TemporaryDirectory() as d:
        remove = ("supervisor.exit_with", "actors.leader.restart")
        cfg = _config(Path(d), port, "realtime", ["recorder", "leader"], remove, {"actors.leader.wait_for": []})
        import zenoh

        from actors.runtime import router_config

        router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
        rec = _run(["tools.cli", "actor", "recorder", "--config", str(cfg), "--session", "b"], stderr=subprocess.PIPE, text=True)
        time.sleep(2.0)
        cpu0 = _cpu_s(rec.pid)
        t0 = time.monotonic()
        n = int(500 * seconds)
        pub = _run(["tools.bench.zenoh_bench", "pub", str(port), "500", str(n), "1"], stdout=subprocess.PIPE, text=True)
        out, _ = pub.communicate(timeout=seconds * 5 + 60)
        wall = time.monotonic() - t0
        cpu = _cpu_s(rec.pid) - cpu0
        rec.send_signal(signal.SIGTERM)
        _, rec_log = rec.communicate(timeout=30)
        router.close()
        if rec.returncode != 0:
            raise RuntimeError(f"recorder failed:\n{rec_log[-2000:]}")
        sent = json.loads(out.strip().splitlines()[-1])
        recording = read_recording(Path(d) / "runs" / "b" / "session.mcap")
        got = {c.topic.rsplit("/", 1)[-1]: c.count for c in recording.channels.values()}
        recorded = got.get("state", 0) + got.get("joints", 0) + got.get("front", 0)
    total = sum(sent.values())
    lost = {
        "state": sent["state"] - got.get("state", 0),
        "joints": sent["joints"] - got.get("joints", 0),
        "camera": sent["camera"] - got.get("front", 0),
    }
    return {
        "msgs_per_s": round(recorded / seconds, 1),
        "lost": total - recorded,
        "lost_by_stream": lost,
        "cpu_share": round(cpu / wall, 3),
    }


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# --- the cost of security: open against mtls, through the real host router -------------------------
SECURITY_HOST = "bench"
SECURITY_DURATION_S = 10.0  # per loop run; 3 repeats x 3 profiles take about 3.5 min here
SECURITY_NAMESPACE = "bench/sec"
SECURITY_FIGURES = (  # (key, label): one row of the table each
    ("latency_p50_us", "leader -> follower latency p50 (us)"),
    ("latency_p99_us", "leader -> follower latency p99 (us)"),
    ("loop_p50_us", "follower 500 Hz loop period p50 (us)"),
    ("loop_p99_us", "follower 500 Hz loop period p99 (us)"),
    ("missed_share", "periods > 3 ms (share)"),
    ("router_cpu_latency", "router CPU, 500 msgs/s pub -> sub (of a core)"),
    ("router_cpu_loop", "router CPU, follower + recorder + viewer (of a core)"),
)
LATENCY_ACTORS = ("sim-teleop", ["follower", "leader"])  # only their identities are used: the bench's two processes are them
LOOP_ACTORS = ("sim-refine", ["recorder", "follower"])  # the supervisor runs these (recorder first: sinks before producers)
IDENTITY_ACTORS = ("sim-teleop", ["recorder", "follower", "leader"])  # every identity the runs use


SECURITY_PROFILES = ("open", "mtls", "mtls-connections")  # run interleaved in this order


def _security_config(path: Path, profile: str, keys: Path, actors: tuple[str, list[str]]) -> Path:
    """One host `bench` on loopback with its router on a free port, the network profile `profile`
    (open | mtls | mtls-connections: mtls with the router auditing connections only), the `actors`
    (a deploy config and the actors of it) on it, each started on its own or by the supervisor to
    the end of the bench (no exit_with); the bench's own state subscriber is the viewer `bench`."""
    security, _, audit = profile.partition("-")
    base, names = actors
    remove = ["zenoh.embedded_router", "supervisor.exit_with"]
    if base == "sim-teleop":
        remove += [*TELEOP_AS_BENCHED, "actors.leader.restart"]
    return derive_config(
        base,
        path,
        namespace=SECURITY_NAMESPACE,
        clock="realtime",
        out_dir=path.parent / "runs",
        actors=names,
        remove=remove,
        changes={
            "rig.task": "peg-in-hole",
            "rig.profile": "ideal",
            "zenoh.security": security,
            "zenoh.keys": str(keys),
            "zenoh.viewers": [SECURITY_HOST],
            "zenoh.audit": audit or "messages",
            f"hosts.{SECURITY_HOST}": {"address": "127.0.0.1", "router_port": free_local_port()},
            **{f"actors.{a}.host": SECURITY_HOST for a in names},
            **({"actors.leader.wait_for": ["follower"]} if "leader" in names else {}),
        },
    )


def _log_events(path: Path, event: str, actor: str | None = None) -> list[dict]:
    """The JSON log events `event` (of `actor`) in a log file. Two writers can put two objects on
    one line (a process's threads, or processes sharing the file), so every object on a line counts."""
    decoder = json.JSONDecoder()
    out = []
    for line in path.read_text(errors="replace").splitlines():
        i = line.find("{")
        while i != -1:
            try:
                e, end = decoder.raw_decode(line, i)
            except json.JSONDecodeError:
                i = line.find("{", i + 1)
                continue
            i = line.find("{", end)
            if isinstance(e, dict) and e.get("event") == event and (actor is None or e.get("actor") == actor):
                out.append(e)
    return out


def _audit(log: Path) -> dict:
    """What the router's audit log says: its profile, ACL size, TLS links, refusals (a clean run
    has none)."""
    me = f"router:{SECURITY_HOST}"
    started = _log_events(log, "started", me)
    stopped = _log_events(log, "stopped", me)
    denied = _log_events(log, "denied", me)
    return {
        "security": started[0]["security"] if started else None,
        "acl_rules": started[0]["acl_rules"] if started else None,
        "denied": stopped[-1].get("denied", 0) if stopped else sum(e.get("repeats", 1) for e in denied),
        "tls_accepted": stopped[-1].get("tls_accepted", 0) if stopped else len(_log_events(log, "tls_accepted", me)),
    }


def _stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout_s: float = 30.0) -> None:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _security_latency(cfg: Path, n: int) -> dict:
    """The host router alone (`hasten router`), a `leader` publishing to a `follower`, two processes;
    the router's CPU over the sending."""
    from core.config import load_config

    port = load_config(cfg, paths=False).hosts[SECURITY_HOST].router_port
    log = cfg.with_suffix(".router.log")
    out = cfg.with_suffix(".lat.json")
    with open(log, "w") as err:
        router = _run(["tools.cli", "router", "--config", str(cfg), "--host", SECURITY_HOST], stderr=err)
        sub = pub = None
        try:
            wait_listening(port, router, "hasten router", timeout_s=30.0)
            sub = _run(["tools.bench.zenoh_bench", "ssub", str(cfg), str(n), str(out)], stdout=subprocess.PIPE, text=True)
            if sub.stdout.readline().strip() != "ready":
                raise RuntimeError(f"the latency subscriber did not start (see {log})")
            pub = _run(["tools.bench.zenoh_bench", "spub", str(cfg), "500", str(n + 20)], stdout=subprocess.PIPE, text=True)
            if pub.stdout.readline().strip() != "sending":
                raise RuntimeError(f"the latency publisher did not start (see {log})")
            cpu0, t0 = _cpu_s(router.pid), time.monotonic()
            pub.stdout.readline()  # sent
            cpu, wall = _cpu_s(router.pid) - cpu0, time.monotonic() - t0
            pub.wait(timeout=30)
            sub.wait(timeout=60)
        finally:
            for proc in (pub, sub, router):
                if proc is not None:
                    _stop(proc)
    lat = np.array(json.loads(out.read_text()))
    if lat.size < n // 2:
        raise RuntimeError(f"{cfg}: the follower identity received {lat.size} of {n} leader joints (see {log})")
    return _percentiles(lat, (50, 99)) | {"received": int(lat.size), "router_cpu": cpu / wall, "audit": _audit(log)}


def _security_loop(cfg: Path, duration_s: float) -> dict:
    """The supervisor with the host router, the recorder and the realtime follower; the follower's
    state periods as the viewer `bench` receives them, the router's CPU over that time."""
    import zenoh

    from actors.runtime import open_session
    from core.config import load_config
    from core.keys import RigKeys
    from core.messages import decode
    from core.network import Identity

    config = load_config(cfg, paths=False)
    port = config.hosts[SECURITY_HOST].router_port
    log = cfg.with_suffix(".launch.log")
    with open(log, "w") as err:
        launch = ["tools.cli", "launch", str(cfg), "--host", SECURITY_HOST, "--session", "s", "--quiet"]
        sup = _run(launch, stdout=subprocess.DEVNULL, stderr=err)
        session = None
        try:
            wait_listening(port, sup, "the supervisor", timeout_s=30.0)
            spawned = [e for e in _log_events(log, "spawned", "supervisor") if e.get("name") == "router"]
            if not spawned:
                raise RuntimeError(f"the supervisor's log names no router process ({log})")
            router_pid = spawned[0]["pid"]
            session = open_session(config, Identity("viewer", SECURITY_HOST), SECURITY_HOST)
            keys = RigKeys(config.rig.namespace)
            sub = session.declare_subscriber(keys.follower_state, zenoh.handlers.FifoChannel(1 << 17))
            _wait_first_state(sub)
            deadline = time.monotonic() + 30  # the recorder records before we measure
            while not any(r.ok is not None for r in session.liveliness().get(keys.alive("recorder"), timeout=1.0)):
                if time.monotonic() > deadline or sup.poll() is not None:
                    raise RuntimeError(f"the recorder did not come up (see {log})")
            while sub.try_recv() is not None:  # what queued meanwhile: not this window's
                pass
            t: list[int] = []
            cpu0, t0 = _cpu_s(router_pid), time.monotonic()
            end = t0 + duration_s
            while time.monotonic() < end:
                sample = sub.try_recv()
                if sample is None:
                    time.sleep(0.001)
                    continue
                t.append(decode(sample.payload.to_bytes()).header.t_ns)
            cpu, wall = _cpu_s(router_pid) - cpu0, time.monotonic() - t0
        finally:
            if session is not None:
                session.close()
            _stop(sup, signal.SIGINT, timeout_s=60)
    _, out = _period_stats(np.array(t))
    from core.io.mcap import read_recording

    recording = cfg.parent / "runs" / "s" / "session.mcap"
    if not recording.exists():
        raise RuntimeError(f"the recorder wrote no {recording} (see {log})")
    got = {c.topic: c.count for c in read_recording(recording).channels.values()}
    recorded = got.get(RigKeys(config.rig.namespace).follower_state, 0)
    return out | {"router_cpu": cpu / wall, "audit": _audit(log), "recorded_states": recorded}


def _median(values: list[float]) -> float:
    return float(statistics.median(values))


def bench_security(duration_s: float = SECURITY_DURATION_S, repeats: int = 3, latency_msgs: int = 1000) -> dict:
    """The cost of the mtls profile (TLS, the ACL, the router's audit log) against the open one, on
    this machine over loopback, both through the real router process of a one-host config: latency
    between the `leader` and `follower` identities (500 msgs/s, `latency_msgs`), the realtime
    follower's loop with a recorder under the supervisor (`duration_s`), the router's CPU share.
    Repeats run interleaved (open, mtls, mtls auditing connections only), so the noise falls on all alike; the
    figures are the medians over `repeats`, with mtls/open."""
    from core.config import load_config
    from tools.lab.keys import init as keys_init

    profiles = SECURITY_PROFILES
    runs: dict[str, list[dict]] = {p: [] for p in profiles}
    with tempfile.TemporaryDirectory(prefix="hasten-bench-sec-") as d:
        root = Path(d)
        keys = root / "keys"
        # One CA for every run: the identities (and the router's loopback address) are the same.
        ident_cfg = _security_config(root / "identities.toml", "mtls", keys, IDENTITY_ACTORS)
        keys_init(load_config(ident_cfg, paths=False), keys)
        for rep in range(repeats):
            for profile in profiles:
                run_dir = root / f"{rep}-{profile}"
                run_dir.mkdir()
                lat_cfg = _security_config(run_dir / "latency.toml", profile, keys, LATENCY_ACTORS)
                loop_cfg = _security_config(run_dir / "loop.toml", profile, keys, LOOP_ACTORS)
                print(f"bench security: repeat {rep + 1}/{repeats}, {profile}", file=sys.stderr, flush=True)
                lat = _security_latency(lat_cfg, latency_msgs)
                loop = _security_loop(loop_cfg, duration_s)
                for part, links in ((lat, 2), (loop, 3)):  # mtls: every client came over TLS, none was refused
                    audit = part["audit"]
                    secure = profile.startswith("mtls")
                    tls_short = secure and audit["tls_accepted"] < links
                    if audit["security"] != profile.partition("-")[0] or audit["denied"] or tls_short:
                        raise RuntimeError(f"{profile} run {rep + 1}: the router reported {audit} (see {run_dir})")
                runs[profile].append(
                    {
                        "latency_p50_us": lat["p50"],
                        "latency_p99_us": lat["p99"],
                        "latency_received": lat["received"],
                        "loop_p50_us": loop["p50"],
                        "loop_p99_us": loop["p99"],
                        "loop_p999_us": loop["p999"],
                        "missed": loop["missed"],
                        "ticks": loop["ticks"],
                        "missed_share": loop["missed"] / max(loop["ticks"], 1),
                        "router_cpu_latency": lat["router_cpu"],
                        "router_cpu_loop": loop["router_cpu"],
                        "acl_rules": loop["audit"]["acl_rules"],
                        "tls_links": lat["audit"]["tls_accepted"] + loop["audit"]["tls_accepted"],
                        "recorded_states": loop["recorded_states"],
                    }
                )
    medians = {p: {k: _median([r[k] for r in runs[p]]) for k, _ in SECURITY_FIGURES} for p in profiles}
    ratios = {
        p: {k: (round(medians[p][k] / medians["open"][k], 3) if medians["open"][k] else None) for k, _ in SECURITY_FIGURES}
        for p in profiles[1:]
    }
    return {
        "duration_s": duration_s,
        "repeats": repeats,
        "latency_msgs": latency_msgs,
        **medians,
        "ratio": ratios["mtls"],  # mtls / open
        "ratio_connections_audit": ratios["mtls-connections"],  # mtls auditing connections only / open
        "runs": runs,
    }


def security_table(result: dict) -> str:
    """The comparison as a markdown table: medians per profile, and each over open."""
    n = result["repeats"]
    lines = [
        f"| measure (median of {n}) | open | mtls | mtls, audit = connections | mtls/open | connections/open |",
        "|---|---|---|---|---|---|",
    ]
    for key, label in SECURITY_FIGURES:
        values = [result[p][key] for p in SECURITY_PROFILES]
        if key == "missed_share":
            cells = [f"{100 * v:.2f} %" for v in values]
        elif key.startswith("router_cpu"):
            cells = [f"{100 * v:.1f} %" for v in values]
        else:
            cells = [f"{v:,.0f}" for v in values]
        ratios = [result["ratio"][key], result["ratio_connections_audit"][key]]
        cells += ["—" if r is None else f"{r:.2f}" for r in ratios]
        lines.append(f"| {label} | {' | '.join(cells)} |")
    return "\n".join(lines) + "\n"


def bench_latency_frames(repeats: int = 3) -> dict:
    """Command latency without and with camera frames on another key, interleaved; medians and each run."""
    pairs = [(bench_latency(), bench_latency(frames=True)) for _ in range(repeats)]
    latencies = [a for a, _ in pairs]
    with_frames = [b for _, b in pairs]
    return {
        "latency_us": {k: statistics.median(x[k] for x in latencies) for k in ("p50", "p99")},
        "latency_with_frames_us": {k: statistics.median(x[k] for x in with_frames) for k in ("p50", "p99")},
        "runs": pairs,
        "frames": f"{FRAME_SIZE[0]}x{FRAME_SIZE[1]} RGB at {FRAME_RATE_HZ:g} Hz",
    }


def bench_zenoh(duration_s: float = 60.0, repeats: int = 3) -> dict:
    latency = bench_latency_frames(repeats)
    loop = bench_follower_loop(duration_s)
    stall = bench_follower_loop(min(duration_s, 20.0), stall_recorder_s=2.0)
    runs = max(1, repeats // 2)
    lockstep = statistics.median(bench_lockstep(recorder=True) for _ in range(runs))
    lockstep_bare = statistics.median(bench_lockstep(recorder=False) for _ in range(runs))
    recorder = bench_recorder()
    security = bench_security(min(duration_s, SECURITY_DURATION_S), repeats)
    return {
        "latency_us": latency["latency_us"],
        "latency_with_frames_us": latency["latency_with_frames_us"],
        "frames": latency["frames"],
        "loop_period_us": {k: loop[k] for k in ("p50", "p99", "p999")},
        "missed_deadlines": loop["missed"],
        "loop_ticks": loop["ticks"],
        "stalled_recorder": {k: v for k, v in stall.items() if k.startswith("stall_")}
        | {"loop_period_us": {k: stall[k] for k in ("p50", "p99", "p999")}},
        "lockstep_realtime_factor": lockstep,
        "lockstep_realtime_factor_unrecorded": lockstep_bare,
        "recorder_msgs_per_s": recorder["msgs_per_s"],
        "recorder_lost": recorder["lost"],
        "recorder_cpu_share": recorder["cpu_share"],
        "security": security,
    }


if __name__ == "__main__":
    role = sys.argv[1]
    if role == "sub":
        _child_subscriber(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5] == "1")
    elif role == "frames":
        _child_frames(int(sys.argv[2]), float(sys.argv[3]))
    elif role == "pub":
        _child_publisher(int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), sys.argv[5] == "1")
    elif role == "ssub":
        _child_secure_subscriber(sys.argv[2], int(sys.argv[3]), sys.argv[4])
    elif role == "spub":
        _child_secure_publisher(sys.argv[2], float(sys.argv[3]), int(sys.argv[4]))
