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
  160x120 camera frames) into the real recorder actor; recorded over sent, and its CPU share.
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

from actors.runtime import free_local_port
from core.timing import ticks_to_s

ROOT = Path(__file__).resolve().parents[2]


def _config(dirpath: Path, port: int, clock: str, actors: str, task: str = "peg-in-hole") -> Path:
    path = dirpath / f"bench-{clock}.toml"
    path.write_text(
        f'[rig]\nnamespace = "bench/rig"\nclock = "{clock}"\ntask = "{task}"\nout_dir = "{dirpath / "runs"}"\n'
        f'[zenoh]\nembedded_router = "tcp/127.0.0.1:{port}"\n[supervisor]\nexit_with = "leader"\n{actors}'
    )
    return path


def _run(args: list[str], **kw) -> subprocess.Popen:
    env = dict(os.environ, MUJOCO_GL="egl")
    return subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, env=env, **kw)


def _percentiles(values: np.ndarray, ps: tuple[float, ...]) -> dict:
    return {f"p{str(p).replace('.', '')}": round(float(np.percentile(values, p)), 1) for p in ps}


# --- helpers run as child processes -----------------------------------------------------------------
def _child_subscriber(port: int, n: int, out: str) -> None:
    import zenoh

    from actors.runtime import zenoh_config
    from core.config import ZenohConfig
    from core.messages import decode

    s = zenoh.open(zenoh_config(ZenohConfig(embedded_router=f"tcp/127.0.0.1:{port}")))
    sub = s.declare_subscriber("bench/lat/leader/joints", zenoh.handlers.FifoChannel(4096))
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


# --- the measurements -----------------------------------------------------------------------------------
def bench_latency(n: int = 1000) -> dict:
    import zenoh

    from actors.runtime import router_config

    port = free_local_port()
    router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "lat.json"
        sub = _run(["tools.bench.zenoh_bench", "sub", str(port), str(n), str(out)], stdout=subprocess.PIPE, text=True)
        sub.stdout.readline()
        pub = _run(["tools.bench.zenoh_bench", "pub", str(port), "500", str(n + 20), "0"], stdout=subprocess.PIPE, text=True)
        pub.communicate(timeout=120)
        sub.wait(timeout=60)
        lat = np.array(json.loads(out.read_text()))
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
        actors = '[actors.follower]\nkind = "follower"\nsource = "pose"\n[actors.leader]\nkind = "leader"\n'
        if stall_recorder_s:
            actors += '[actors.recorder]\nkind = "recorder"\n'
        cfg = _config(Path(d), port, "realtime", actors)
        follower = _run(["tools.cli", "actor", "follower", "--config", str(cfg)], stderr=subprocess.DEVNULL)
        recorder = None
        if stall_recorder_s:
            recorder = _run(
                ["tools.cli", "actor", "recorder", "--config", str(cfg), "--session", "stall"], stderr=subprocess.DEVNULL
            )
        s = zenoh.open(zenoh_config(ZenohConfig(embedded_router=f"tcp/127.0.0.1:{port}")))
        sub = s.declare_subscriber("bench/rig/follower/state", zenoh.handlers.FifoChannel(1 << 17))
        t: list[int] = []
        first = time.monotonic() + 60
        while sub.try_recv() is None:  # until the follower is up
            if time.monotonic() > first:
                raise RuntimeError("the follower published no state within 60 s")
            time.sleep(0.01)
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
    periods = np.diff(stamps) / 1000.0
    out = _percentiles(periods, (50, 99, 99.9))
    out |= {"missed": int(np.sum(periods > 1.5 * 2000.0)), "ticks": len(periods)}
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


def bench_lockstep(recorder: bool = True) -> float:
    """The sim-teleop rig in lockstep, simulated seconds per wall second; with the recorder
    recording every control step (the rig as refinement runs it)."""
    port = free_local_port()
    with tempfile.TemporaryDirectory() as d:
        actors = '[actors.follower]\nkind = "follower"\n[actors.leader]\nkind = "leader"\nwait_for = ["follower"]\n'
        if recorder:
            actors = actors.replace('wait_for = ["follower"]', 'wait_for = ["follower", "recorder"]')
            actors += '[actors.recorder]\nkind = "recorder"\n'
        cfg = _config(Path(d), port, "lockstep", actors)
        proc = _run(["tools.cli", "launch", str(cfg), "--quiet"], stderr=subprocess.PIPE, text=True)
        _, err = proc.communicate(timeout=600)
    done = [json.loads(line) for line in err.splitlines() if '"demo_done"' in line]
    if not done:
        raise RuntimeError(f"lockstep rig did not finish:\n{err[-2000:]}")
    return round(ticks_to_s(done[0]["ticks"] + done[0].get("preroll_ticks", 0)) / done[0]["wall_s"], 2)


def bench_recorder(seconds: float = 10.0) -> dict:
    from core.recording import read_recording

    port = free_local_port()
    with tempfile.TemporaryDirectory() as d:
        cfg = _config(
            Path(d), port, "realtime", '[actors.recorder]\nkind = "recorder"\n[actors.leader]\nkind = "leader"\nwait_for = []\n'
        )
        cfg.write_text(cfg.read_text().replace('exit_with = "leader"\n', ""))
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


def bench_zenoh(duration_s: float = 60.0, repeats: int = 3) -> dict:
    latencies = [bench_latency() for _ in range(repeats)]
    loop = bench_follower_loop(duration_s)
    stall = bench_follower_loop(min(duration_s, 20.0), stall_recorder_s=2.0)
    runs = max(1, repeats // 2)
    lockstep = statistics.median(bench_lockstep(recorder=True) for _ in range(runs))
    lockstep_bare = statistics.median(bench_lockstep(recorder=False) for _ in range(runs))
    recorder = bench_recorder()
    return {
        "latency_us": {k: statistics.median(x[k] for x in latencies) for k in ("p50", "p99")},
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
    }


if __name__ == "__main__":
    role = sys.argv[1]
    if role == "sub":
        _child_subscriber(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])
    elif role == "pub":
        _child_publisher(int(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), sys.argv[5] == "1")
