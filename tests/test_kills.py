"""Kill -9 at random moments, and hostile traffic on every key, during lockstep refinement and
rollouts: the results, the recording's episodes and the dataset come out as in an undisturbed run.

One demonstration is recorded for the module; a baseline refinement and baseline rollouts run
undisturbed; then the same runs with the scheduler, the follower and the recorder each killed once
at a seeded random moment (mid-playback included), and once with a fuzzer on every input key.
"""

import json
import random
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from actors.runtime import free_local_port, zenoh_config
from core.config import ZenohConfig
from core.keys import RigKeys
from core.recording import read_recording
from tools.chaos import episode_report, launch_with_kills, log_events
from tools.dataset import build_dataset
from tools.fuzz import FAR_TICK, Fuzzer

NAMESPACE = "test/kills"
ACTORS = ("scheduler", "follower", "recorder")


def rig_toml(d: Path, port: int, exit_with: str) -> str:
    return f"""
[rig]
namespace = "{NAMESPACE}"
clock = "lockstep"
task = "peg-in-hole"
out_dir = "{d / "runs"}"

[zenoh]
embedded_router = "tcp/127.0.0.1:{port}"

[supervisor]
exit_with = "{exit_with}"

[actors.recorder]
kind = "recorder"
backoff_s = 0.2
"""


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    d = tmp_path_factory.mktemp("kills")
    port = free_local_port()
    teleop = d / "teleop.toml"
    teleop.write_text(
        rig_toml(d, port, "leader")
        + '[actors.follower]\nkind = "follower"\n'
        + '[actors.leader]\nkind = "leader"\nwait_for = ["follower", "recorder"]\nrestart = "never"\n'
    )
    run = launch_with_kills(teleop, "demo", [], log=d / "teleop.log")
    assert run.returncode == 0, (d / "teleop.log").read_text()[-3000:]
    return {"dir": d, "port": port, "demo": d / "runs" / "demo" / "session.mcap"}


def refine_config(rig: dict, name: str) -> Path:
    d = rig["dir"]
    path = d / f"{name}.toml"
    path.write_text(
        rig_toml(d, rig["port"], "scheduler")
        + '[actors.follower]\nkind = "follower"\nsource = "pose"\nbackoff_s = 0.2\n'
        + f'[actors.scheduler]\nkind = "scheduler"\nsession = "{rig["demo"]}"\nout = "{d / name}"\n'
        + 'speeds = [2, 3]\niterations = 2\nwait_for = ["follower", "recorder"]\nbackoff_s = 0.2\n'
    )
    return path


def rollouts_config(rig: dict, name: str, references: Path) -> Path:
    d = rig["dir"]
    path = d / f"{name}.toml"
    path.write_text(
        rig_toml(d, rig["port"], "scheduler")
        + '[actors.follower]\nkind = "follower"\nsource = "pose"\nbackoff_s = 0.2\n'
        + "camera_rate_hz = 50.0\ncamera_width = 32\ncamera_height = 32\n"
        + f'[actors.scheduler]\nkind = "scheduler"\nmode = "rollouts"\nreferences = "{references}"\nout = "{d / name}"\n'
        + 'rollouts = 3\nstart_noise_m = 0.01\nwait_for = ["follower", "recorder"]\nbackoff_s = 0.2\n'
    )
    return path


def run(rig: dict, config: Path, name: str, kills=(), during=None) -> dict:
    log = rig["dir"] / f"{name}.log"
    report = launch_with_kills(config, name, list(kills), log=log)
    assert report.returncode == 0, log.read_text()[-4000:]
    return {"report": report, "mcap": rig["dir"] / "runs" / name / "session.mcap", "out": rig["dir"] / name, "log": log}


def random_kills(seed: int, span_s: float) -> list[tuple[str, float]]:
    """Each of the three actors killed once, at a random moment of the run, in a random order."""
    rng = random.Random(seed)
    return [(actor, round(rng.uniform(0.2, span_s), 2)) for actor in ACTORS]


@pytest.fixture(scope="module")
def baseline(rig):
    refine = run(rig, refine_config(rig, "base"), "base")
    rollouts = run(rig, rollouts_config(rig, "rbase", refine["out"] / "references.npz"), "rbase")
    return {"refine": refine, "rollouts": rollouts}


def assert_whole(mcap: Path, killed: bool) -> dict:
    rep = episode_report(mcap)
    assert rep["unfinished"] == 0 and rep["overlapping"] == 0, rep
    return rep


@pytest.mark.parametrize("seed", [11, 12])
def test_refinement_killed_at_random_moments_gives_the_same_results(rig, baseline, seed):
    base = baseline["refine"]
    kills = random_kills(seed, 0.8 * base["report"].wall_s)
    killed = run(rig, refine_config(rig, f"kill{seed}"), f"kill{seed}", kills)
    assert len(killed["report"].kills) == 3, killed["report"].kills
    assert json.loads((killed["out"] / "results.json").read_text()) == json.loads((base["out"] / "results.json").read_text())
    rep = assert_whole(killed["mcap"], killed=True)
    # The same executions were recorded, each once, in the same order (aborted runs set aside).
    ref_eps = [(e["method"], e["speed"], e["iteration"]) for e in read_recording(base["mcap"]).episodes]
    got_eps = [(e["method"], e["speed"], e["iteration"]) for e in read_recording(killed["mcap"]).episodes]
    assert got_eps == ref_eps and rep["aborted"] <= 3
    restarts = [e for e in log_events(killed["log"]) if e.get("event") == "spawned" and e.get("restarts")]
    assert sorted(e["name"] for e in restarts) == sorted(ACTORS)


def test_rollouts_killed_at_random_moments_give_the_same_dataset(rig, baseline):
    base = baseline["rollouts"]
    kills = random_kills(21, 0.8 * base["report"].wall_s)
    references = baseline["refine"]["out"] / "references.npz"
    killed = run(rig, rollouts_config(rig, "rkill", references), "rkill", kills)
    assert len(killed["report"].kills) == 3
    assert_whole(killed["mcap"], killed=True)
    a, b = build_dataset([base["mcap"]]), build_dataset([killed["mcap"]])
    assert len(a.episodes) == len(b.episodes) == 3
    for ea, eb in zip(a.episodes, b.episodes, strict=True):
        for name in ("image", "pose", "wrench", "action"):
            np.testing.assert_array_equal(getattr(ea, name), getattr(eb, name))
    assert json.loads((killed["out"] / "rollouts.json").read_text()) == json.loads((base["out"] / "rollouts.json").read_text())


# --- hostile traffic during a refinement -------------------------------------------------------


KEYS = RigKeys(NAMESPACE)
FUZZED = {  # every input key of every actor, with the type it carries
    KEYS.follower_cmd_pose: "pose_command",
    KEYS.leader_joints: "leader_joints",
    KEYS.leader_feedback: "leader_feedback",
    KEYS.follower_state: "follower_state",
    KEYS.follower_camera("front"): "camera_frame",
    KEYS.episodes: "episode",
    KEYS.status("scheduler"): "actor_status",
}
RPCS = [KEYS.rpc("follower", v) for v in ("reset", "reset_scene", "outcome")] + [KEYS.rpc("recorder", "sync")]


def fuzz_rig(port: int, stop: threading.Event, sent: dict, seed: int, rate_hz: float) -> None:
    session = zenoh.open(zenoh_config(ZenohConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",))))
    fuzz = Fuzzer(seed)
    try:
        pubs = {k: session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK) for k in FUZZED}
        keys = sorted(FUZZED)
        rng = random.Random(seed)
        while not stop.is_set():
            if rng.random() < 0.05:  # an RPC with a bad request
                key = rng.choice(RPCS)
                list(session.get(key, payload=fuzz.rpc_payload(), timeout=2.0))
                sent[key] = sent.get(key, 0) + 1
            else:
                key = rng.choice(keys)
                burst = 20 if rng.random() < 0.05 else 1
                for _ in range(burst):
                    pubs[key].put(fuzz.payload(FUZZED[key])[1])
                sent[key] = sent.get(key, 0) + burst
            time.sleep(1.0 / rate_hz)
    finally:
        session.close()


def final_counts(log: Path) -> dict[str, dict[str, list[int]]]:
    """Each actor's input accounting at exit (its `stopped` log line; also its last actor_status)."""
    return {e["actor"]: e["inputs"] for e in log_events(log) if e.get("event") == "stopped" and e.get("actor") in ACTORS}


def test_a_refinement_under_fuzz_on_every_key_gives_the_same_results(rig, baseline):
    stop, sent = threading.Event(), {}
    fuzzer = threading.Thread(target=fuzz_rig, args=(rig["port"], stop, sent, 5, 150.0), daemon=True)
    config = refine_config(rig, "fuzz")
    log = rig["dir"] / "fuzz.log"
    executions = sum(1 for e in log_events(baseline["refine"]["log"]) if e.get("event") == "iteration")
    holder = {}
    runner = threading.Thread(target=lambda: holder.update(run=run(rig, config, "fuzz")))
    runner.start()
    # Hostile traffic from the first playback to the last (then the rig stops, and the counts of
    # every receiver must cover the same messages).
    deadline = time.monotonic() + 300
    while not any(e.get("event") == "iteration" for e in (log_events(log) if log.exists() else [])):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    fuzzer.start()
    while sum(e.get("event") == "iteration" for e in log_events(log)) < executions and runner.is_alive():
        time.sleep(0.05)
    stop.set()
    fuzzer.join(timeout=30)
    runner.join(timeout=600)
    fuzzed = holder["run"]
    assert sum(sent.values()) > 2000, sent
    base = baseline["refine"]
    assert json.loads((fuzzed["out"] / "results.json").read_text()) == json.loads((base["out"] / "results.json").read_text())
    assert not [e for e in log_events(log) if e.get("event") in ("crashed", "restarting")]
    # Every message accounted for, by every actor, on every input key and RPC.
    counts, base_counts = final_counts(log), final_counts(base["log"])
    assert set(counts) == set(ACTORS)
    for actor, inputs in counts.items():
        for key, (received, accepted, rejected, dropped) in inputs.items():
            assert received == accepted + rejected + dropped, (actor, key, inputs[key])
    cmd = KEYS.follower_cmd_pose
    follower, recorder, before = counts["follower"], counts["recorder"], base_counts["follower"]
    # Two independent receivers of the command key agree on how many messages it carried; the
    # follower accepted exactly the scheduler's commands it accepted undisturbed, and refused
    # everything else (no fuzzed message is a command for a tick it expects).
    assert follower[cmd][0] == recorder[cmd][0] == before[cmd][0] + sent[cmd]
    assert follower[cmd][1] == before[cmd][1] and follower[cmd][2] == before[cmd][2] + sent[cmd]
    assert follower[KEYS.rpc("follower", "reset_scene")][2] == sent.get(KEYS.rpc("follower", "reset_scene"), 0)
    # The recording: the genuine episodes whole and as in the baseline; the fuzzer's valid forgeries
    # (episode ids from 2**40) are recorded as what they are; what failed validation is quarantined.
    rec = read_recording(fuzzed["mcap"])
    genuine = [e for e in rec.episodes if e["episode"] < FAR_TICK]
    assert [(e["method"], e["speed"], e["iteration"]) for e in genuine] == [
        (e["method"], e["speed"], e["iteration"]) for e in read_recording(base["mcap"]).episodes
    ]
    assert all(e["end_ns"] is not None for e in genuine)
    quarantined = next(c for c in rec.channels.values() if c.topic == "_rejected").count
    assert quarantined == sum(c[2] for k, c in recorder.items() if "@rpc" not in k)
