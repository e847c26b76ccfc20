"""`hasten bench hostile`: what hostile bytes cost the realtime follower's 500 Hz loop, measured from
outside with a client that knows only the wire doc (a realtime sim follower, open profile).

Stalls: for each payload class (all <= 4 KiB) the client puts `rate` messages a second for
`seconds` on the follower's command key; the loop's period is read off the follower's own states
(consecutive steps' `t_ns`, its wall clock). Each class's longest period beside idle's (nothing
sent) in the same run, interleaved over `repeats`; the excess over idle is what the payloads cost.

Flood: a legitimate 50 Hz stream of pose commands (the tool held where it is, ticks counting up)
while another session floods the same key with malformed messages as fast as it can (about 10,000 a
second asked): the share of the stream's ticks the follower followed (its states' `status` "ok", not
"holding") and its command counts (every hostile message refused, the stream's accepted).
"""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import msgpack
import numpy as np

from core.timing import CONTROL_PERIOD_NS

ROOT = Path(__file__).resolve().parents[2]
NS = "bench/hostile"


def payload_classes() -> dict[str, list[bytes]]:
    """Each class: payloads of at most 4 KiB that the follower must refuse."""
    pose = {"v": 1, "type": "pose_command", "seq": 1, "t_ns": 1, "tick": 1}
    long_text = "x" * 3900
    return {
        "deep nesting (4,000 arrays)": [b"\x91" * 4000 + b"\xc0"],
        "deep nesting (1,300 maps)": [b"\x81\xa1k" * 1300 + b"\xc0"],
        "many containers (1,000 empty arrays)": [b"\xdc\x03\xe8" + b"\x90" * 1000],
        "huge ints": [msgpack.packb({**pose, "position": [2**64 - 1] * 3, "rotvec": [-(2**63)] * 3, "seq": 2**64 - 1})],
        "long strings": [msgpack.packb({**pose, "type": long_text}), msgpack.packb({**pose, long_text[:3800]: 1})],
        "wrong types": [
            msgpack.packb({**pose, "position": "abc", "rotvec": [0, 0, 0]}),
            msgpack.packb({**pose, "position": [None, {}, []], "rotvec": [0.0] * 3}),
            msgpack.packb([pose]),
            b"\xc1" * 100,
        ],
        "burst (1,000 at once)": [msgpack.packb({**pose, "position": [0.4, 0.0, 0.3], "rotvec": [3.0, 0, 0], "tick": 10**9})],
    }


class Rig:
    """A realtime sim follower process with the rig's router in this process, and a client session."""

    def __init__(self, out: Path) -> None:
        import zenoh

        from actors.runtime import free_local_port, router_config, zenoh_config
        from core.config import ZenohConfig
        from core.keys import RigKeys
        from core.messages import FollowerState, FollowerSteps, decode
        from tools.cli.rig_configs import derive_config

        port = free_local_port()
        cfg = derive_config(
            "sim-refine", out / "rig.toml", namespace=NS, port=port, clock="realtime", out_dir=out, actors=["follower"]
        )
        self.router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
        self.log = out / "follower.log"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", "actor", "follower", "--config", str(cfg)],
            cwd=ROOT,
            env={**os.environ, "MUJOCO_GL": "egl"},
            stderr=self.log.open("w"),
        )
        self.keys = RigKeys(NS)
        self.states: list[tuple[int, int, str, float]] = []  # step, t_ns, status, position x
        self.last: FollowerState | None = None
        self._lock = threading.Lock()

        def on_state(sample) -> None:
            try:
                msg = decode(sample.payload.to_bytes())
            except ValueError:
                return
            states = msg.states() if isinstance(msg, FollowerSteps) else [msg]
            with self._lock:
                for s in states:
                    self.states.append((s.step, s.header.t_ns, s.status, s.position[0]))
                self.last = states[-1]

        def client():
            return zenoh.open(zenoh_config(ZenohConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",))))

        self.session = client()
        self.session.declare_subscriber(self.keys.follower_state, on_state)
        self.intruder = client()
        deadline = time.monotonic() + 60
        while self.last is None:
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the follower did not start: {self.log.read_text()[-2000:]}")
            time.sleep(0.05)

    def window(self, t0_ns: int, t1_ns: int) -> list[tuple[int, int, str, float]]:
        with self._lock:
            return [s for s in self.states if t0_ns <= s[1] <= t1_ns]

    def close(self) -> dict:
        self.session.close()
        self.intruder.close()
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=30)
        self.router.close()
        import json

        stopped = [json.loads(x) for x in self.log.read_text().splitlines() if '"event": "stopped"' in x]
        return stopped[-1]["inputs"] if stopped else {}


def longest_period_ms(states: list[tuple[int, int, str, float]]) -> float:
    """The longest time between two consecutive steps' states (a step lost in transit: its gap shared)."""
    if len(states) < 2:
        return float("nan")
    steps = np.array([s[0] for s in states])
    t = np.array([s[1] for s in states], dtype=np.int64)
    gap = np.diff(t) / np.maximum(np.diff(steps), 1)
    return float(gap.max()) / 1e6


def _stalls(rig: Rig, classes: dict[str, list[bytes]], seconds: float, rate: float, repeats: int) -> dict:
    import zenoh

    pub = rig.intruder.declare_publisher(rig.keys.follower_cmd_pose, congestion_control=zenoh.CongestionControl.BLOCK)
    runs: dict[str, list[float]] = {"idle": [], **{name: [] for name in classes}}
    sent: dict[str, int] = dict.fromkeys(runs, 0)
    for _ in range(repeats):
        for name in runs:
            t0 = time.time_ns()
            end = time.monotonic() + seconds
            k = 0
            while time.monotonic() < end:
                if name != "idle":
                    payloads = classes[name]
                    n = 1000 if name.startswith("burst") else 1
                    for _ in range(n):
                        pub.put(payloads[k % len(payloads)])
                        k += 1
                    time.sleep(max(0.0, 1.0 / rate) if n == 1 else 0.5)
                else:
                    time.sleep(0.05)
            time.sleep(0.2)  # the states of the window's end have arrived
            runs[name].append(longest_period_ms(rig.window(t0, time.time_ns())))
            sent[name] += k
    idle = max(runs["idle"])
    return {
        name: {
            "longest_period_ms": [round(v, 2) for v in vals],
            "max_ms": round(max(vals), 2),
            "excess_over_idle_ms": round(max(vals) - idle, 2),
            "sent": sent[name],
        }
        for name, vals in runs.items()
    }


def _flood(rig: Rig, seconds: float) -> dict:
    import zenoh

    from core.messages import Header, PoseCommand, encode
    from tools.adversarial.fuzz import Fuzzer

    legit = rig.session.declare_publisher(rig.keys.follower_cmd_pose, **_command_qos())
    flood = rig.intruder.declare_publisher(rig.keys.follower_cmd_pose, congestion_control=zenoh.CongestionControl.DROP)
    stop, flooded = threading.Event(), [0]

    def flooding() -> None:
        fuzz = Fuzzer(7)
        bad = [fuzz.payload("pose_command")[1] for _ in range(2000)]
        period, k = 1e-4, 0  # 10,000 a second asked
        next_t = time.perf_counter()
        while not stop.is_set():
            flood.put(bad[k % len(bad)])
            k += 1
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        flooded[0] = k

    first = rig.last
    hold = (list(first.position), list(first.rotvec))
    thread = threading.Thread(target=flooding, daemon=True)
    ticks = int(seconds * 50)
    t0 = time.time_ns()
    t_flood = None
    for k in range(ticks):
        if k == 25:
            thread.start()
            t_flood = time.time_ns()
        legit.put(encode(PoseCommand(position=hold[0], rotvec=hold[1], header=Header(seq=k, t_ns=time.time_ns(), tick=k))))
        time.sleep(0.02)
    t1 = time.time_ns()
    stop.set()
    thread.join()
    flood_s = (t1 - t_flood) / 1e9
    window = rig.window(t_flood + 200_000_000, t1)  # from 0.2 s into the flood: the stream well under way
    ok = sum(s[2] == "ok" for s in window)
    return {
        "stream_ticks": ticks,
        "flood_msgs": flooded[0],
        "flood_rate_per_s": round(flooded[0] / flood_s),
        "followed_share": round(ok / len(window), 4) if window else None,
        "states_in_window": len(window),
        "seconds": round((t1 - t0) / 1e9, 1),
    }


def _command_qos() -> dict:
    from actors.runtime import REALTIME_QOS

    return dict(REALTIME_QOS)


def bench_hostile(seconds: float = 2.0, rate: float = 200.0, repeats: int = 3, flood_s: float = 6.0) -> dict:
    with tempfile.TemporaryDirectory(prefix="hasten-bench-hostile-") as tmp:
        rig = Rig(Path(tmp))
        try:
            time.sleep(1.0)
            stalls = _stalls(rig, payload_classes(), seconds, rate, repeats)
            flood = _flood(rig, flood_s)
        finally:
            inputs = rig.close()
    key = f"{NS}/follower/cmd/pose"
    counts = inputs.get(key)
    return {
        "period_ms": CONTROL_PERIOD_NS / 1e6,
        "seconds": seconds,
        "rate_per_s": rate,
        "repeats": repeats,
        "stalls": stalls,
        "flood": flood,
        "command_counts": dict(zip(("received", "accepted", "rejected", "dropped"), counts, strict=True)) if counts else None,
        "worst_excess_ms": max(v["excess_over_idle_ms"] for k, v in stalls.items() if k != "idle"),
        "median_idle_ms": statistics.median(stalls["idle"]["longest_period_ms"]),
    }


def hostile_table(res: dict) -> str:
    lines = [
        f"| payload on the command key ({res['rate_per_s']:g}/s for {res['seconds']:g} s, {res['repeats']} repeats) "
        "| longest loop period, ms (each repeat) | excess over idle, ms |",
        "|---|---|---|",
    ]
    for name, v in res["stalls"].items():
        lines.append(f"| {name} | {' / '.join(f'{x:.2f}' for x in v['longest_period_ms'])} | {v['excess_over_idle_ms']:.2f} |")
    f = res["flood"]
    lines += [
        "",
        f"flood: {f['flood_msgs']} malformed messages at {f['flood_rate_per_s']}/s beside the 50 Hz stream of"
        f" {f['stream_ticks']} ticks: the follower followed {100 * f['followed_share']:.1f} % of its states in the flood;"
        f" commands {res['command_counts']}",
    ]
    return "\n".join(lines) + "\n"


def results_file(res: dict, command: str) -> dict:
    from tools.bench.provenance import provenance

    rows = [
        [name, " / ".join(f"{x:.2f}" for x in v["longest_period_ms"]), v["excess_over_idle_ms"]]
        for name, v in res["stalls"].items()
    ]
    f = res["flood"]
    return {
        **provenance(command),
        "tables": {
            "stalls": {
                "columns": [
                    f"payload on the command key ({res['rate_per_s']:g}/s for {res['seconds']:g} s; {res['repeats']} repeats)",
                    "longest loop period, ms (each repeat)",
                    "excess over idle, ms",
                ],
                "rows": rows,
            },
            "flood": {
                "columns": ["flood beside the 50 Hz stream", "value"],
                "rows": [
                    ["malformed messages sent (rate)", f"{f['flood_msgs']} ({f['flood_rate_per_s']}/s)"],
                    ["stream ticks sent", f["stream_ticks"]],
                    ["follower states following the stream in the flood", f"{100 * f['followed_share']:.1f} %"],
                    [
                        "command key: received / accepted / rejected / dropped",
                        " / ".join(map(str, res["command_counts"].values())),
                    ],
                ],
            },
        },
        "result": res,
    }
