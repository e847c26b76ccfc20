"""Kill actors of a running rig at chosen moments, and check what the recording kept.

`launch_with_kills(config, session, kills)` runs `hasten launch CONFIG` as a process and SIGKILLs
the named actors at the given seconds after the scheduler's first playback started (the pids come
from the supervisor's `spawned` log lines, so a restarted actor is found again); the supervisor
restarts them by their restart policy. `episode_report(mcap)` says whether the recording's
episodes are whole: none unfinished, none overlapping, how many were aborted and run again.
`ChaosRig` writes the small lockstep rig (peg-in-hole, recorder + follower + scheduler) they run.
Used by the kill and fuzz tests and by `hasten study robustness`.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from core.io.mcap import read_recording

ROOT = Path(__file__).resolve().parents[2]


@dataclass
class RunReport:
    returncode: int
    wall_s: float
    log: Path
    kills: list[dict] = field(default_factory=list)  # actor, at_s (after the first playback), pid

    def events(self) -> list[dict]:
        return log_events(self.log)


def log_events(log: Path) -> list[dict]:
    out = []
    for line in log.read_text().splitlines():
        if line.startswith("{") and line.endswith("}"):
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return out


def wait_for_event(log: Path, pred, timeout: float = 60.0) -> dict:
    """The first JSON log line of `log` for which pred(line) holds, waiting up to `timeout` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for e in log_events(log):
            if pred(e):
                return e
        time.sleep(0.05)
    raise AssertionError(f"event not seen in {timeout} s; log:\n{log.read_text()[-3000:]}")


def start_launch(config: Path, session: str, log: Path, *extra: str) -> subprocess.Popen:
    """`hasten launch CONFIG --session SESSION --quiet EXTRA...` as a process, its stderr (the
    actors' JSON log lines) into `log`."""
    env = dict(os.environ, MUJOCO_GL="egl")
    cmd = [sys.executable, "-m", "tools.cli", "launch", str(config), "--session", session, "--quiet", *extra]
    with open(log, "w") as err:
        return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=err)


def _pid(log: Path, actor: str) -> int | None:
    """The pid of the actor's newest process, from the supervisor's log."""
    pids = [e["pid"] for e in log_events(log) if e.get("event") == "spawned" and e.get("name") == actor]
    return pids[-1] if pids else None


PRODUCERS = ("scheduler", "rollouts")  # the refinement's and the rollouts' actors (their names in the deploy configs)
ROLLOUT_KILLS = ("rollouts", "follower", "recorder")  # what `random_kills` kills in a rollouts run


def _started(log: Path) -> bool:
    """The producer has begun its first playback (its first episode is in the journal)."""
    return any(e.get("actor") in PRODUCERS and e.get("event") in ("iteration", "rollout") for e in log_events(log)) or any(
        e.get("actor") == "follower" and e.get("event") == "scene_reset" for e in log_events(log)
    )


def launch_with_kills(
    config: Path, session: str, kills: list[tuple[str, float]], *extra: str, log: Path, timeout_s: float = 600
) -> RunReport:
    """`hasten launch CONFIG --session SESSION --quiet EXTRA...`, killing (actor, seconds) as told."""
    t0 = time.monotonic()
    proc = start_launch(config, session, log, *extra)
    report = RunReport(returncode=-1, wall_s=0.0, log=log)
    try:
        pending = sorted(kills, key=lambda k: k[1])
        started_at = None
        while proc.poll() is None:
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"{config}: the rig did not finish within {timeout_s} s; log {log}")
            if started_at is None and _started(log):
                started_at = time.monotonic()
            if started_at is not None and pending and time.monotonic() - started_at >= pending[0][1]:
                actor, at = pending.pop(0)
                pid = _pid(log, actor)
                if pid is not None:
                    try:
                        os.kill(pid, signal.SIGKILL)
                        report.kills.append({"actor": actor, "at_s": at, "pid": pid})
                    except ProcessLookupError:
                        report.kills.append({"actor": actor, "at_s": at, "pid": pid, "missed": True})
            time.sleep(0.01)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait()
    report.returncode = proc.returncode
    report.wall_s = time.monotonic() - t0
    return report


class ChaosRig:
    """A lockstep peg-in-hole rig in `root`: one recorded demonstration, then refinements and
    rollouts of it, each its own launch and session (every actor restarted on failure). On the
    `ideal` plant by default: what is measured is the messaging's robustness, on runs that all
    finish (the rig profile's sensor bias puts protective stops into short refinements)."""

    def __init__(
        self,
        root: Path,
        namespace: str,
        port: int,
        speeds: tuple[int, ...] = (2, 3),
        iterations: int = 2,
        rollouts: int = 3,
        profile: str = "ideal",
    ) -> None:
        self.root, self.namespace, self.port = Path(root), namespace, port
        self.profile = profile
        self.speeds, self.iterations, self.rollouts = speeds, iterations, rollouts
        self.demo = self.root / "runs" / "demo" / "session.mcap"

    def _config(
        self,
        base: str,
        name: str,
        quick: tuple[str, ...] = ("recorder", "follower", "scheduler"),
        actors: tuple[str, ...] | None = None,
        remove: tuple[str, ...] = (),
        changes: dict | None = None,
    ) -> Path:
        """deploy/<base>.toml on this rig's profile, namespace, router and folder, in lockstep, on the
        peg; only the `actors` named (None: all); the `quick` ones restarted 0.2 s after a failure."""
        from tools.cli.rig_configs import derive_config

        quick = {f"actors.{a}.backoff_s": 0.2 for a in quick}
        return derive_config(
            base,
            self.root / f"{name}.toml",
            namespace=self.namespace,
            port=self.port,
            clock="lockstep",
            out_dir=self.root / "runs",
            actors=actors,
            remove=remove,
            changes={"rig.profile": self.profile, "rig.task": "peg-in-hole", **quick, **(changes or {})},
        )

    def record_demo(self) -> Path:
        # sim-teleop without its camera (the refinement reads none)
        config = self._config(
            "sim-teleop",
            "teleop",
            quick=("recorder",),
            remove=("actors.follower.camera_rate_hz", "actors.follower.camera_width", "actors.follower.camera_height"),
        )
        run = self.run(config, "demo")
        if run["report"].returncode != 0:
            raise RuntimeError(f"the demonstration failed; log {run['log']}")
        return self.demo

    def refine_config(self, name: str) -> Path:
        s = "actors.scheduler."
        return self._config(
            "sim-refine",
            name,
            changes={
                f"{s}session": str(self.demo),
                f"{s}out": str(self.root / name),
                f"{s}speeds": list(self.speeds),
                f"{s}iterations": self.iterations,
                f"{s}heldout": 0,
            },
        )

    def rollouts_config(self, name: str, references: Path) -> Path:
        # sim-rollouts without its dataset writer (the tests build the dataset from the recording), small frames
        s = "actors.rollouts."
        return self._config(
            "sim-rollouts",
            name,
            quick=ROLLOUT_KILLS,
            actors=("recorder", "follower", "rollouts"),
            changes={
                "actors.follower.camera_width": 32,
                "actors.follower.camera_height": 32,
                f"{s}references": str(references),
                f"{s}out": str(self.root / name),
                f"{s}count": self.rollouts,
                f"{s}start_noise_m": 0.01,
            },
        )

    def run(self, config: Path, name: str, kills: list[tuple[str, float]] = ()) -> dict:
        """One launch; its report, recording, output folder and log."""
        log = self.root / f"{name}.log"
        report = launch_with_kills(config, name, list(kills), log=log)
        return {"report": report, "mcap": self.root / "runs" / name / "session.mcap", "out": self.root / name, "log": log}


def playback_span_s(log: Path) -> float:
    """How long a finished run's playbacks lasted: from the first scene reset (where kills are timed
    from, `launch_with_kills`) to the scheduler's last log line. A run's wall time also holds its start-up,
    which made kills drawn over it land after the end."""
    events = log_events(log)
    start = next((e["t"] for e in events if e.get("actor") == "follower" and e.get("event") == "scene_reset"), None)
    ends = [e["t"] for e in events if e.get("actor") in PRODUCERS and "t" in e]  # its last line: it finished
    end = ends[-1] if ends else None
    if start is None or end is None or end <= start:
        raise ValueError(f"{log}: no scene reset and producer end to time the playbacks by")
    return end - start


def random_kills(
    seed: int, span_s: float, actors: tuple[str, ...] = ("scheduler", "follower", "recorder")
) -> list[tuple[str, float]]:
    """Each actor killed once, at a random moment within the first `span_s` s of the run's playbacks."""
    rng = random.Random(seed)
    return [(actor, round(rng.uniform(0.2, span_s), 2)) for actor in actors]


def final_counts(log: Path) -> dict[str, dict[str, list[int]]]:
    """Each actor's input accounting at exit (its `stopped` log line; also its last actor_status)."""
    return {e["actor"]: e["inputs"] for e in log_events(log) if e.get("event") == "stopped" and "inputs" in e}


def episode_report(mcap: Path) -> dict:
    """Whole episodes: unfinished ones, overlapping windows (ticks), aborted ones, parts."""
    rec = read_recording(mcap)
    eps = rec.episodes
    spans = sorted((e["start_tick"], e["end_tick"]) for e in eps if e["end_tick"] is not None)
    return {
        "episodes": len(eps),
        "unfinished": sum(1 for e in eps if e["end_ns"] is None),
        "overlapping": sum(1 for (_, a1), (b0, _) in zip(spans, spans[1:], strict=False) if b0 < a1),
        "aborted": len(rec.aborted),
        "parts": len(rec.parts),
        "kinds": sorted({e["kind"] for e in eps}),
    }
