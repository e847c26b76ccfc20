"""`hasten study robustness`: the rig under hostile traffic and kill -9, measured.

fuzz  A realtime teleoperation (simulated operator -> leader -> follower, recorder on) while a
      fuzzer sends random and mutated messages on every input key of every actor and bad requests
      to every RPC, in alternating quiet and flood windows: messages tried per kind; per actor and
      key received / accepted / rejected / dropped; crashes and restarts; the follower's 500 Hz
      loop period and its holding time in quiet and flood windows side by side; whether the
      leader's stream was followed (every joint command it sent accepted).
      Then a lockstep refinement under fuzz against an undisturbed one: identical results.json?
kills Lockstep refinements and rollouts with the scheduler, the follower and the recorder each
      killed at seeded random moments: runs with results (and datasets) identical to the
      undisturbed run, kills that hit a playback, episodes aborted and re-run; and a realtime rig
      whose recorder is killed repeatedly: seconds of recording lost per kill.
"""

from __future__ import annotations

import json
import os
import random
import signal
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import zenoh

from actors.runtime import free_local_port, zenoh_config
from core.config import ZenohConfig
from core.io.mcap import read_recording
from core.messages import FollowerState
from core.recording import decoded
from tools.adversarial.chaos import (
    ROLLOUT_KILLS,
    ChaosRig,
    episode_report,
    final_counts,
    log_events,
    playback_span_s,
    random_kills,
    start_launch,
    wait_for_event,
)
from tools.adversarial.fuzz import Fuzzer
from tools.cli.dataset import build_dataset
from tools.cli.rig_configs import derive_config

TYPES = {
    "leader/joints": "leader_joints",
    "leader/feedback": "leader_feedback",
    "follower/cmd/pose": "pose_command",
    "follower/state": "follower_state",
    "follower/camera/front": "camera_frame",
    "episodes": "episode",
    "intruder/status": "actor_status",
}
RPCS = ["follower/@rpc/reset", "follower/@rpc/reset_scene", "follower/@rpc/outcome", "recorder/@rpc/sync"]


class FuzzSender:
    """Sends fuzzed payloads to a rig's keys from its own session, in windows, counting per kind."""

    def __init__(self, port: int, ns: str, seed: int) -> None:
        self.session = zenoh.open(zenoh_config(ZenohConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",))))
        self.ns = ns
        self.fuzz = Fuzzer(seed)
        self.rng = random.Random(seed)
        block = {"congestion_control": zenoh.CongestionControl.BLOCK}
        self.pubs = {k: self.session.declare_publisher(f"{ns}/{k}", **block) for k in TYPES}
        self.kinds: Counter[str] = Counter()
        self.per_key: Counter[str] = Counter()
        self.windows: list[tuple[float, float]] = []  # wall-clock (start, end) of each flood

    def flood(self, seconds: float, rate_hz: float, until=lambda: False) -> None:
        """Fuzz for `seconds` at `rate_hz`, or until `until()` (checked every 50 ms) says stop."""
        start = time.time()
        next_t = time.monotonic()
        end = next_t + seconds
        check = next_t
        while time.monotonic() < end:
            if time.monotonic() >= check:
                if until():
                    break
                check = time.monotonic() + 0.05
            if self.rng.random() < 0.01:
                verb = self.rng.choice(RPCS)
                list(self.session.get(f"{self.ns}/{verb}", payload=self.fuzz.rpc_payload(), timeout=2.0))
                self.kinds["rpc"] += 1
                self.per_key[verb] += 1
            else:
                key = self.rng.choice(list(TYPES))
                kind, payload = self.fuzz.payload(TYPES[key])
                self.pubs[key].put(payload)
                self.kinds[kind] += 1
                self.per_key[key] += 1
            next_t += 1.0 / rate_hz
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        self.windows.append((start, time.time()))

    def close(self) -> None:
        self.session.close()


def _percentiles(x: np.ndarray) -> dict:
    if len(x) == 0:
        return {}
    return {
        "p50_us": round(float(np.median(x)) * 1e6),
        "p99_us": round(float(np.percentile(x, 99)) * 1e6),
        "max_ms": round(float(x.max()) * 1e3, 1),
    }


def _fuzz_session(messages: int, seed: int, flood_rate_hz: float) -> dict:
    """One realtime teleoperation under alternating 2 s quiet / 3 s flood windows."""
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        port, ns = free_local_port(), "bench/fuzz"
        cfg = derive_config(  # sim-teleop without its camera
            "sim-teleop",
            d / "rig.toml",
            namespace=ns,
            port=port,
            clock="realtime",
            out_dir=d / "runs",
            remove=["actors.follower.camera_rate_hz", "actors.follower.camera_width", "actors.follower.camera_height"],
            changes={"rig.task": "flat-erase"},
        )
        log = d / "log.jsonl"
        proc = start_launch(cfg, "fuzz", log)
        wait_for_event(log, lambda e: e.get("actor") == "leader" and e.get("event") == "waiting_for", timeout=120)
        time.sleep(3.0)
        sender = FuzzSender(port, ns, seed)
        quiet: list[tuple[float, float]] = []

        def ending() -> bool:  # the demonstration is over: the rig is about to stop
            return proc.poll() is not None or any(e.get("event") == "demo_done" for e in log_events(log))

        try:
            while not ending() and sum(sender.kinds.values()) < messages:
                q0 = time.time()
                time.sleep(2.0)
                quiet.append((q0, time.time()))
                sender.flood(3.0, flood_rate_hz, until=ending)
        finally:
            sender.close()
        proc.wait(timeout=600)
        ev = log_events(log)
        rec = read_recording(d / "runs" / "fuzz" / "session.mcap", keep_messages=True)
        states = [s for s in decoded(rec.topic(f"{ns}/follower/state"), FollowerState) if s.header.tick < 2**40]
        t = np.array([s.header.t_ns for s in states]) / 1e9
        status = np.array([s.status for s in states])

        def within(windows):
            mask = np.zeros(len(t) - 1, bool)
            for a, b in windows:
                mask |= (t[1:] >= a) & (t[1:] < b)
            return mask

        flood_m, quiet_m = within(sender.windows), within(quiet)
        demo = next(e for e in ev if e.get("event") == "demo_done")
        return {
            "kinds": sender.kinds,
            "per_key": sender.per_key,
            "counts": final_counts(log),
            "crashes": sum(1 for e in ev if e.get("event") == "crashed"),
            "restarts": sum(1 for e in ev if e.get("event") == "restarting"),
            "leader_ticks": demo["ticks"] + demo["preroll_ticks"],
            "dt_quiet": np.diff(t)[quiet_m],
            "dt_flood": np.diff(t)[flood_m],
            "holding_quiet": status[1:][quiet_m] == "holding",
            "holding_flood": status[1:][flood_m] == "holding",
            "flood_s": sum(b - a for a, b in sender.windows),
            "leader_exit": proc.returncode,
        }


def bench_fuzz_realtime(messages: int, seed: int, flood_rate_hz: float) -> dict:
    """Realtime teleoperations under fuzz until `messages` were sent; counts summed over them."""
    sessions = []
    while sum(sum(s["kinds"].values()) for s in sessions) < messages:
        left = messages - sum(sum(s["kinds"].values()) for s in sessions)
        sessions.append(_fuzz_session(left, seed + len(sessions), flood_rate_hz))
    kinds, per_key = Counter(), Counter()
    counts: dict[str, dict[str, np.ndarray]] = {}
    for s in sessions:
        kinds.update(s["kinds"])
        per_key.update(s["per_key"])
        for actor, inputs in s["counts"].items():
            for key, c in inputs.items():
                short = key.split("bench/fuzz/", 1)[-1]
                counts.setdefault(actor, {}).setdefault(short, np.zeros(4, int))
                counts[actor][short] += np.array(c)
    cat = lambda name: np.concatenate([s[name] for s in sessions])  # noqa: E731
    return {
        "sessions": len(sessions),
        "sent": sum(kinds.values()),
        "flood_rate_hz": round(sum(kinds.values()) / sum(s["flood_s"] for s in sessions)),
        "kinds": dict(kinds),
        "per_key_sent": dict(per_key),
        "counts": {a: {k: v.tolist() for k, v in c.items()} for a, c in counts.items()},
        "crashes": sum(s["crashes"] for s in sessions),
        "restarts": sum(s["restarts"] for s in sessions),
        "leader_ticks_sent": sum(s["leader_ticks"] for s in sessions),
        "loop_quiet": _percentiles(cat("dt_quiet")),
        "loop_flood": _percentiles(cat("dt_flood")),
        "holding_quiet": round(float(cat("holding_quiet").mean()), 4),
        "holding_flood": round(float(cat("holding_flood").mean()), 4),
        "leader_exits": [s["leader_exit"] for s in sessions],
    }


def bench_fuzz_lockstep(seed: int, rate_hz: float) -> dict:
    """A lockstep refinement under fuzz on every key, and the same undisturbed: results identical?"""
    with tempfile.TemporaryDirectory() as tmp:
        rig = ChaosRig(Path(tmp), "bench/lsfuzz", free_local_port(), speeds=(2, 3, 4), iterations=2)
        rig.record_demo()
        base = rig.run(rig.refine_config("base"), "base")
        executions = sum(1 for e in log_events(base["log"]) if e.get("event") == "iteration")
        holder: dict = {}
        runner = threading.Thread(target=lambda: holder.update(run=rig.run(rig.refine_config("fuzz"), "fuzz")))
        runner.start()
        log = rig.root / "fuzz.log"
        while not (log.exists() and any(e.get("event") == "iteration" for e in log_events(log))):
            time.sleep(0.05)
        sender = FuzzSender(rig.port, rig.namespace, seed)

        def ending() -> bool:  # the last playback is done: the rig is about to stop
            return not runner.is_alive() or sum(e.get("event") == "iteration" for e in log_events(log)) >= executions

        try:
            while not ending():
                sender.flood(1.0, rate_hz, until=ending)
        finally:
            sender.close()
        runner.join()
        fuzzed = holder["run"]
        same = json.loads((fuzzed["out"] / "results.json").read_text()) == json.loads((base["out"] / "results.json").read_text())
        ev = log_events(fuzzed["log"])
        return {
            "sent": sum(sender.kinds.values()),
            "results_identical": same,
            "crashes": sum(1 for e in ev if e.get("event") == "crashed"),
            "restarts": sum(1 for e in ev if e.get("event") == "restarting"),
            "counts": final_counts(fuzzed["log"]),
            "wall_s": {"undisturbed": round(base["report"].wall_s, 1), "fuzzed": round(fuzzed["report"].wall_s, 1)},
        }


def bench_kills(seeds: int, rollout_seeds: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        rig = ChaosRig(Path(tmp), "bench/kills", free_local_port())
        rig.record_demo()
        base = rig.run(rig.refine_config("base"), "base")
        results = json.loads((base["out"] / "results.json").read_text())
        runs = []
        for seed in range(seeds):
            name = f"k{seed}"
            kills = random_kills(1000 + seed, 0.8 * playback_span_s(base["log"]))
            r = rig.run(rig.refine_config(name), name, kills)
            same = r["report"].returncode == 0 and json.loads((r["out"] / "results.json").read_text()) == results
            lost = [e for e in log_events(r["log"]) if e.get("event") == "playback_lost"]
            runs.append({"kills": kills, "identical": same, "episodes": episode_report(r["mcap"]), "playbacks_lost": len(lost)})
        references = base["out"] / "references.npz"
        rbase = rig.run(rig.rollouts_config("rbase", references), "rbase")
        ds = build_dataset([rbase["mcap"]])
        rollouts = []
        for seed in range(rollout_seeds):
            name = f"rk{seed}"
            kills = random_kills(2000 + seed, 0.8 * playback_span_s(rbase["log"]), ROLLOUT_KILLS)
            r = rig.run(rig.rollouts_config(name, references), name, kills)
            other = build_dataset([r["mcap"]])
            same = all(
                np.array_equal(getattr(a, f), getattr(b, f))
                for a, b in zip(ds.episodes, other.episodes, strict=True)
                for f in ("image", "pose", "wrench", "action")
            ) and len(ds.episodes) == len(other.episodes)
            rollouts.append({"kills": kills, "identical_dataset": same, "episodes": episode_report(r["mcap"])})
        return {"refine": runs, "rollouts": rollouts, "undisturbed_wall_s": round(base["report"].wall_s, 1)}


def bench_recorder_kills_realtime(kills: int) -> dict:
    """A realtime rig (follower at 500 Hz, recorder) whose recorder is killed every few seconds:
    seconds of follower state missing from the recording around each kill."""
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        port, ns = free_local_port(), "bench/reckill"
        cfg = derive_config(  # sim-refine's recorder, restarted at once and often, and its follower
            "sim-refine",
            d / "rig.toml",
            namespace=ns,
            port=port,
            clock="realtime",
            out_dir=d / "runs",
            actors=["recorder", "follower"],
            changes={"rig.task": "peg-in-hole", "actors.recorder.backoff_s": 0.2, "actors.recorder.max_restarts": 20},
        )
        log = d / "log.jsonl"
        proc = start_launch(cfg, "rk", log)
        killed_at = []
        try:
            time.sleep(8.0)
            for _ in range(kills):
                pids = [e["pid"] for e in log_events(log) if e.get("event") == "spawned" and e.get("name") == "recorder"]
                killed_at.append(time.time())
                os.kill(pids[-1], signal.SIGKILL)
                time.sleep(4.0)
        finally:
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=60)
        rec = read_recording(d / "runs" / "rk" / "session.mcap", keep_messages=True)
        t = np.array([s.header.t_ns for s in decoded(rec.topic(f"{ns}/follower/state"), FollowerState)]) / 1e9
        gaps = []
        for k in killed_at:
            before, after = t[t < k], t[t >= k]
            gaps.append({"lost_before_kill_s": round(k - before.max(), 3), "gap_s": round(after.min() - before.max(), 3)})
        return {"kills": gaps, "parts": len(rec.parts)}


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="hasten study robustness")
    ap.add_argument("--messages", type=int, default=100_000, help="fuzzed messages in the realtime run")
    ap.add_argument("--rate", type=float, default=8000.0, help="flood rate asked for, messages/s")
    ap.add_argument("--seeds", type=int, default=6, help="refinements killed at random moments")
    ap.add_argument("--rollout-seeds", type=int, default=2)
    ap.add_argument("--recorder-kills", type=int, default=5)
    ap.add_argument("--only", choices=("fuzz", "kills"), default=None)
    ap.add_argument("--json", type=Path, help="write the results here as well")
    args = ap.parse_args(argv)
    out: dict = {}
    if args.only in (None, "fuzz"):
        out["fuzz_realtime"] = bench_fuzz_realtime(args.messages, seed=1, flood_rate_hz=args.rate)
        print(json.dumps(out["fuzz_realtime"], indent=1), flush=True)
        out["fuzz_lockstep"] = bench_fuzz_lockstep(seed=2, rate_hz=1500.0)
        print(json.dumps(out["fuzz_lockstep"], indent=1), flush=True)
    if args.only in (None, "kills"):
        out["kills"] = bench_kills(args.seeds, args.rollout_seeds)
        print(json.dumps(out["kills"], indent=1), flush=True)
        out["recorder_kills_realtime"] = bench_recorder_kills_realtime(args.recorder_kills)
        print(json.dumps(out["recorder_kills_realtime"], indent=1), flush=True)
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
