"""The refinement scheduler: a recorded demonstration refined with playback, IRLC and I2RLC by
driving the follower over Zenoh.

It loads the demo episode from a session MCAP (reference = FK of the leader's joints, measured =
the follower's TCP at the end of each tick), then runs core/refine.py's comparison with an
`execute` that, for each playback: resets the scene through the follower's `@rpc/reset_scene`
(fresh ink, peg back, arm at the reference's first pose), marks an episode for the recorder,
streams the reference tick by tick (lockstep: each tick waits for the follower's last state of
it), and stops that playback at a protective stop. Every execution is checkpointed, so a
restarted scheduler resumes with the same results. Writes results.json and table.md.
"""

from __future__ import annotations

import json
import queue
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from actors.runtime import Actor
from core.config import SchedulerParams
from core.messages import Episode, FollowerState, Header, LeaderJoints, PoseCommand, decode, encode, ends_tick, is_end_of_tick
from core.refine import (
    CheckpointedExecute,
    Demonstration,
    RefinementConfig,
    compare_methods,
    load_reference,
    results_table_md,
    save_references,
)
from core.robot import Kinematics
from core.rollouts import RolloutNoise, noisy_reference
from core.se3 import PoseTrajectory
from core.sim.playback import Execution
from core.sim.scenes import build_scene
from tools.inspect_mcap import read_recording

TICK_TIMEOUT_S = 10.0


def newest_session(out_dir: str, task: str, exclude: str = "") -> Path:
    """The newest session under out_dir holding a finished demonstration of `task` (other than
    `exclude`, the session being recorded now)."""
    found = sorted((p for p in Path(out_dir).glob("*/session.mcap") if p.parent.name != exclude), key=lambda p: p.stat().st_mtime)
    for path in reversed(found):
        if any(e["kind"] == "demo" and e["task"] == task and e["end_ns"] is not None for e in read_recording(path).episodes):
            return path
    raise FileNotFoundError(
        f"no session with a {task} demonstration under {out_dir}/: record one first (hasten launch deploy/sim-teleop.toml)"
    )


def load_demonstration(path: Path, episode: int, kin: Kinematics) -> tuple[Demonstration, dict]:
    """The demo episode of a session: leader joints -> reference poses, follower end-of-tick TCP -> measured."""
    rec = read_recording(path, keep_messages=True)
    demos = [e for e in rec.episodes if e["kind"] == "demo" and e["end_ns"] is not None]
    if episode >= len(demos):
        raise ValueError(f"{path}: no finished demo episode {episode} (found {len(demos)})")
    ep = demos[episode]
    joints = next((c.topic for c in rec.channels.values() if c.topic.endswith("/leader/joints")), None)
    states = next((c.topic for c in rec.channels.values() if c.topic.endswith("/follower/state")), None)
    if joints is None or states is None:
        raise ValueError(f"{path}: needs leader/joints and follower/state channels")
    lead = [decode(m.data) for m in rec.topic(joints)]
    lead = [m for m in lead if isinstance(m, LeaderJoints) and ep["start_ns"] <= m.header.t_ns < ep["end_ns"]]
    ends: dict[int, FollowerState] = {}
    for m in rec.topic(states):
        s = decode(m.data)
        if isinstance(s, FollowerState) and ends_tick(s.step):
            ends[s.header.tick] = s
    ticks = [m.header.tick for m in lead if m.header.tick in ends]
    if len(ticks) < 10:
        raise ValueError(f"{path}: only {len(ticks)} ticks with both leader joints and follower state")
    poses = [kin.fk(np.array(m.q)) for m in lead if m.header.tick in ends]
    ref = PoseTrajectory(np.array([p.translation for p in poses]), np.array([p.rotation for p in poses]))
    meas = PoseTrajectory(
        np.array([ends[t].position for t in ticks]), np.array([pin.exp3(np.array(ends[t].rotvec)) for t in ticks])
    )
    return Demonstration(reference=ref, measured=meas), ep


class SchedulerActor(Actor):
    kind = "scheduler"

    def run(self) -> int:
        params: SchedulerParams = self.config.actors[self.name].params
        rig = self.config.rig
        if rig.clock != "lockstep":
            self.log("warning", note="realtime refinement streams references at 50 Hz on the wall clock")
        if params.mode == "rollouts":
            if params.references:
                references = Path(params.references)
            else:
                session = self._session(params)
                references = session.parent / rig.task / "references.npz"
            reference, speed = load_reference(references, params.method, params.rollout_speed)
            out = Path(params.out) if params.out else references.parent
            out.mkdir(parents=True, exist_ok=True)
            self.log("rollouts", references=str(references), method=params.method, speed=speed, count=params.rollouts)
            self._connect(params)
            return self._rollouts(params, reference, speed, out)
        session = self._session(params)
        out = Path(params.out) if params.out else session.parent / rig.task
        out.mkdir(parents=True, exist_ok=True)
        scene = build_scene(rig.task, rig.offset)
        kin = Kinematics(scene.tcp_offset)
        demo, ep = load_demonstration(session, params.episode, kin)
        if ep["task"] != rig.task:
            raise ValueError(f"{session}: the demonstration is of {ep['task']!r}, the rig is set for {rig.task!r}")
        self.log("demonstration", session=str(session), ticks=len(demo.reference), out=str(out))
        self._connect(params)
        return self._refine(params, demo, out)

    def _session(self, params: SchedulerParams) -> Path:
        rig = self.config.rig
        return Path(params.session) if params.session else newest_session(rig.out_dir, rig.task, exclude=self.session_id)

    def _connect(self, params: SchedulerParams) -> None:
        rig = self.config.rig
        self.wait_alive(params.wait_for, params.start_timeout_s)
        self.states = self.subscribe_queue(self.keys.follower_state, maxsize=1 << 14, keep=is_end_of_tick)
        self.cmd_pub = self.publisher(self.keys.follower_cmd_pose, realtime=rig.clock != "lockstep")
        self.episode_pub = self.publisher(self.keys.episodes, realtime=False)
        time.sleep(0.3)
        self.tick = 0
        self.episodes = 0
        self.episode_kind = "playback"
        self.label = {"method": "", "speed": 1, "iteration": 0}
        self.lockstep = rig.clock == "lockstep"

    def _rollouts(self, params: SchedulerParams, reference: PoseTrajectory, speed: int, out: Path) -> int:
        """`rollouts` noisy executions of the refined reference, each a recorded episode of kind rollout."""
        rig = self.config.rig
        noise = RolloutNoise(params.noise_m, params.noise_rad, params.noise_cutoff_hz, params.start_noise_m, params.fade_fraction)
        rng = np.random.default_rng(params.seed)
        self.episode_kind = "rollout"
        summary = []
        for k in range(params.rollouts):
            noisy = noisy_reference(reference, noise, rng)
            self.label.update(method=params.method, speed=speed, iteration=k + 1)
            ex = self._execute(noisy)
            row = {
                "rollout": k + 1,
                **(ex.outcome or {}),
                "protective_stop": ex.protective_stop,
                "peak_force_n": round(ex.peak_force_n, 3),
            }
            summary.append(row)
            self.log("rollout", **row)
            bar = "#" * int(30 * (k + 1) / params.rollouts)
            print(
                f"\r[{rig.task}] rollouts {bar:<30} {k + 1:>3}/{params.rollouts}",
                end="" if k + 1 < params.rollouts else "\n",
                flush=True,
            )
        (out / "rollouts.json").write_text(
            json.dumps({"task": rig.task, "method": params.method, "speed": speed, "rollouts": summary}, indent=1)
        )
        return 0

    def _refine(self, params: SchedulerParams, demo: Demonstration, out: Path) -> int:
        rig = self.config.rig
        bound = (params.max_deviation_m, params.max_deviation_rad) if params.max_deviation_m > 0 else None
        config = RefinementConfig(
            speeds=list(params.speeds), iterations=params.iterations, gain=params.gain, bound=bound, methods=params.methods
        )
        execute = CheckpointedExecute(self._execute, out / "checkpoint.npz")
        execute.label = lambda method, speed, iteration: self.label.update(method=method, speed=speed, iteration=iteration)
        finals: dict = {}
        speeds = list(params.speeds)
        stages = range(2, max(speeds) + 1)
        per_method = {
            "playback": len(speeds),
            "i2rlc": params.iterations * len(stages),
            "irlc": sum(params.iterations * (n - 1) for n in speeds),
        }
        total = sum(per_method[m] for m in params.methods)
        done = [0]

        def progress(it) -> None:
            finals[(it.method, it.speed)] = it  # the last one seen per method and speed is the final
            done[0] += 1
            self.log("iteration", **it.summary())
            bar = "#" * int(30 * done[0] / total)
            print(
                f"\r[{rig.task}] {bar:<30} {done[0]:>4}/{total}  {it.method:>8} {it.speed:>2}x"
                f" it {it.iteration:<2} DTW {it.dtw_mm:6.3f} mm",
                end="" if done[0] < total else "\n",
                file=sys.stdout,
                flush=True,
            )

        results = compare_methods(execute, demo, config, rig.task, progress=progress)
        from tools.plots import write_plots

        plots = write_plots(results, demo.measured, finals, out)
        save_references(out / "references.npz", {key: it.reference for key, it in finals.items()})
        (out / "results.json").write_text(json.dumps(results, indent=1))
        table = results_table_md(results)
        (out / "table.md").write_text(table)
        self.log("done", out=str(out), replayed_from_checkpoint=execute.replayed, plots=[p.name for p in plots])
        print(table, flush=True)
        return 0

    def _execute(self, reference: PoseTrajectory) -> Execution:
        if self.stopping.is_set():
            raise InterruptedError("stopping")
        first = reference.pose(0)
        # the sensor noise of this reference, as in-process
        self.reset_sim_scene(first.translation, first.rotation, noise_run=reference.noise_run())
        while True:  # states from before the reset are not this playback's
            try:
                self.states.get_nowait()
            except queue.Empty:
                break
        ep_id = self.episodes
        self.episodes += 1
        start = Episode(
            event="start",
            episode=ep_id,
            kind=self.episode_kind,
            task=self.config.rig.task,
            header=Header(t_ns=self._t_ns()),
            **self.label,
        )
        self.episode_pub.put(encode(start))
        n = len(reference)
        meas_p, meas_r, forces = np.empty((n, 3)), np.empty((n, 3, 3)), np.zeros((n, 3))
        stop_at = None
        period = 1.0 / reference.rate_hz
        t0 = time.perf_counter()
        for k in range(n):
            tick = self.tick
            self.tick += 1
            rv = pin.log3(reference.rotations[k])
            self.cmd_pub.put(
                encode(
                    PoseCommand(
                        position=reference.positions[k].tolist(),
                        rotvec=rv.tolist(),
                        header=Header(seq=tick, t_ns=tick * 20_000_000 if self.lockstep else time.time_ns(), tick=tick),
                    )
                )
            )
            if not self.lockstep:
                delay = t0 + (k + 1) * period - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            state = self._state_of(tick)
            meas_p[k], meas_r[k] = state.position, pin.exp3(np.array(state.rotvec))
            forces[k] = state.wrench[:3]
            if state.status == "protective_stop":
                stop_at = k
                break
        if stop_at is not None:
            meas_p, meas_r, forces = meas_p[: stop_at + 1], meas_r[: stop_at + 1], forces[: stop_at + 1]
        end = Episode(
            event="end",
            episode=ep_id,
            kind=self.episode_kind,
            task=self.config.rig.task,
            header=Header(t_ns=self._t_ns()),
            **self.label,
        )
        self.episode_pub.put(encode(end))
        peak = float(np.linalg.norm(forces, axis=1).max()) if len(forces) else 0.0
        outcome = self.sim_outcome()
        return Execution(PoseTrajectory(meas_p, meas_r, reference.rate_hz), forces, peak, stop_at is not None, stop_at, outcome)

    def _t_ns(self) -> int:
        return self.tick * 20_000_000 if self.lockstep else time.time_ns()

    def _state_of(self, tick: int) -> FollowerState:
        deadline = time.monotonic() + TICK_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.stopping.is_set():
                raise InterruptedError("stopping")
            try:
                payload = self.states.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                s = decode(payload)
            except ValueError as exc:
                self.reject(self.keys.follower_state, exc)
                continue
            if isinstance(s, FollowerState) and s.header.tick >= tick:
                return s
        raise TimeoutError(f"no follower state for tick {tick} within {TICK_TIMEOUT_S} s")
