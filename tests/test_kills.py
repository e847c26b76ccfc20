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
from core.io.mcap import read_recording
from core.keys import RigKeys
from tools.adversarial.chaos import (
    ROLLOUT_KILLS,
    ChaosRig,
    episode_report,
    final_counts,
    log_events,
    playback_span_s,
    random_kills,
)
from tools.adversarial.fuzz import FAR_TICK, Fuzzer
from tools.cli.dataset import build_dataset

NAMESPACE = "test/kills"
ACTORS = ("scheduler", "follower", "recorder")


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    rig = ChaosRig(tmp_path_factory.mktemp("kills"), NAMESPACE, free_local_port())
    rig.record_demo()
    return rig


def run(rig: ChaosRig, config: Path, name: str, kills=()) -> dict:
    result = rig.run(config, name, list(kills))
    assert result["report"].returncode == 0, result["log"].read_text()[-4000:]
    return result


@pytest.fixture(scope="module")
def baseline(rig):
    refine = run(rig, rig.refine_config("base"), "base")
    rollouts = run(rig, rig.rollouts_config("rbase", refine["out"] / "references.npz"), "rbase")
    return {"refine": refine, "rollouts": rollouts}


def assert_whole(mcap: Path, killed: bool) -> dict:
    rep = episode_report(mcap)
    assert rep["unfinished"] == 0 and rep["overlapping"] == 0, rep
    return rep


@pytest.mark.parametrize("seed", [11, 12])
def test_refinement_killed_at_random_moments_gives_the_same_results(rig, baseline, seed):
    base = baseline["refine"]
    kills = random_kills(seed, 0.8 * playback_span_s(base["log"]))
    killed = run(rig, rig.refine_config(f"kill{seed}"), f"kill{seed}", kills)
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
    kills = random_kills(21, 0.8 * playback_span_s(base["log"]), ROLLOUT_KILLS)
    references = baseline["refine"]["out"] / "references.npz"
    killed = run(rig, rig.rollouts_config("rkill", references), "rkill", kills)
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
        next_t = time.monotonic()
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
            next_t += 1.0 / rate_hz  # paced, catching up after a slow moment
            time.sleep(max(0.0, next_t - time.monotonic()))
    finally:
        session.close()


def test_a_refinement_under_fuzz_on_every_key_gives_the_same_results(rig, baseline):
    stop, sent = threading.Event(), {}
    rate = 4000 / (0.7 * baseline["refine"]["report"].wall_s)  # a few thousand over the refinement
    fuzzer = threading.Thread(target=fuzz_rig, args=(rig.port, stop, sent, 5, rate), daemon=True)
    config = rig.refine_config("fuzz")
    log = rig.root / "fuzz.log"
    executions = sum(1 for e in log_events(baseline["refine"]["log"]) if e.get("event") == "iteration")
    holder = {}
    runner = threading.Thread(target=lambda: holder.update(run=run(rig, config, "fuzz")))
    runner.start()
    # Hostile traffic from the first playback until the last one starts: the fuzzer has stopped and
    # everything it sent has arrived before the rig stops (stopping with the last playback raced the
    # follower's shutdown, which then missed messages the recorder still counted).
    deadline = time.monotonic() + 300
    while not any(e.get("event") == "iteration" for e in (log_events(log) if log.exists() else [])):
        assert time.monotonic() < deadline
        time.sleep(0.05)
    fuzzer.start()
    while sum(e.get("event") == "iteration" for e in log_events(log)) < executions - 1 and runner.is_alive():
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
