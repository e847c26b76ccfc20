"""The refinement scheduler: a recorded demonstration refined with playback, IRLC and I2RLC by
driving the follower over Zenoh.

It loads the demo episode from a session MCAP (reference = FK of the leader's joints, measured =
the follower's TCP at the end of each tick), then runs core.refine's comparison with an
`execute` that, for each playback: resets the scene through the follower's `@rpc/reset_scene`
(fresh ink, peg back, arm at the reference's first pose), marks an episode for the recorder,
streams the reference tick by tick (lockstep: each tick waits for the follower's last state of
it), and stops that playback at a protective stop. Every execution is checkpointed, so a
restarted scheduler resumes with the same results. Writes results.json and table.md.

Killed at any moment, it gives the same results: its run journal (actors/journal.py) keeps the tick
and episode counters and the episode in progress, so a restarted scheduler continues the clock,
aborts the episode it left unfinished and runs it again. A playback during which the follower or
the recorder went away (liveliness), or that the recorder did not record completely (`@rpc/sync`
after each episode), is aborted and run again as well: the scene reset makes it the same run.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pinocchio as pin
import zenoh

from actors.journal import RunJournal
from actors.refine_files import CheckpointedExecute, load_reference, write_refinement
from actors.runtime import Actor, RpcError, StartupRefused, follower_tcp
from core.config import SchedulerParams
from core.follower import Execution
from core.io.mcap import read_recording
from core.messages import (
    STOPPED_STATUS,
    Episode,
    FollowerState,
    FollowerSteps,
    Header,
    LeaderJoints,
    PoseCommand,
    encode,
    end_of_tick_state,
)
from core.recording import decoded
from core.refine import (
    Demonstration,
    Playback,
    RefinementConfig,
    SessionClock,
    compare_methods,
    i2rlc_stages,
    matched_irlc_iterations,
    task_bound,
)
from core.robot import Kinematics
from core.rollouts import RolloutNoise, noisy_reference, rollout_playback
from core.se3 import PoseTrajectory
from core.timing import STEPS_PER_TICK, ends_tick, tick_t_ns

TICK_TIMEOUT_S = 10.0
MAX_ATTEMPTS = 5  # runs of one playback that lost the follower or the recorder, before giving up
SYNC_TRIES = 10  # the recorder's answer may trail the last messages by a moment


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


def refinement_config(params: SchedulerParams, task: str) -> RefinementConfig:
    """The scheduler's refinement settings for `task` as core.refine takes them."""
    if params.max_deviation_m <= 0:
        bound = None
    elif params.bound_shape == "task":
        bound = task_bound(task, normal_m=params.max_normal_deviation_m, max_rad=params.max_deviation_rad)
    else:
        bound = (params.max_deviation_m, params.max_deviation_rad)
    return RefinementConfig(
        speeds=list(params.speeds),
        iterations=params.iterations,
        gain=params.gain,
        bound=bound,
        methods=params.methods,
        heldout=params.heldout,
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
    lead = [m for m in decoded(rec.topic(joints), LeaderJoints) if ep["start_ns"] <= m.header.t_ns < ep["end_ns"]]
    ends: dict[int, FollowerState] = {}
    for s in decoded(rec.topic(states), FollowerState):
        if ends_tick(s.step):
            ends[s.header.tick] = s
    ticks = [m.header.tick for m in lead if m.header.tick in ends]
    if len(ticks) < 10:
        raise ValueError(f"{path}: only {len(ticks)} ticks with both leader joints and follower state")
    poses = [kin.fk(np.array(m.q)) for m in lead if m.header.tick in ends]
    ref = PoseTrajectory(np.array([p.translation for p in poses]), np.array([p.rotation for p in poses]))
    meas = PoseTrajectory(
        np.array([ends[t].position for t in ticks]), np.array([pin.exp3(np.array(ends[t].rotvec)) for t in ticks])
    )
    forces = np.array([ends[t].wrench[:3] for t in ticks], float)  # where it touched: the task bound's contact
    return Demonstration(reference=ref, measured=meas, forces=forces), ep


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
            self._connect(params, out / "rollouts-journal.json")
            return self._rollouts(params, reference, speed, out)
        session = self._session(params)
        out = Path(params.out) if params.out else session.parent / rig.task
        out.mkdir(parents=True, exist_ok=True)
        kin = Kinematics(follower_tcp(self.config))  # the follower's tool: the joints it was sent give its poses
        demo, ep = load_demonstration(session, params.episode, kin)
        if ep["task"] != rig.task:
            raise ValueError(f"{session}: the demonstration is of {ep['task']!r}, the rig is set for {rig.task!r}")
        self.log("demonstration", session=str(session), ticks=len(demo.reference), out=str(out))
        self._connect(params, out / "refine-journal.json")
        return self._refine(params, demo, out)

    def _session(self, params: SchedulerParams) -> Path:
        rig = self.config.rig
        return Path(params.session) if params.session else newest_session(rig.out_dir, rig.task, exclude=self.session_id)

    def _connect(self, params: SchedulerParams, journal: Path) -> None:
        rig = self.config.rig
        self.params = params
        self.lockstep = rig.clock == "lockstep"
        recorders = [a.name for a in self.config.actors.values() if a.kind == "recorder"]
        self.recorder = recorders[0] if recorders else None
        follower = self.config.actors.get("follower")
        fp = follower.params if follower is not None and follower.kind == "follower" else None
        self.camera_key = self.keys.follower_camera(fp.camera) if fp is not None else None
        self.camera_every = int(round(fp.rate_hz / fp.camera_rate_hz)) if fp is not None and fp.camera_rate_hz > 0 else 0
        self.watched = ("follower",) + ((self.recorder,) if self.recorder else ())
        self._alive: Counter[str] = Counter()  # appearances of each actor's liveliness token
        self._present: set[str] = set()
        self._alive_lock = threading.Lock()
        self.session.liveliness().declare_subscriber(self.keys.alive_all, self._on_alive, history=True)
        self.wait_alive(params.wait_for, params.start_timeout_s)
        # One state per tick is needed: the end-of-tick one (the others are validated and skipped).
        self.states = self.inbox(
            self.keys.follower_state,
            (FollowerState, FollowerSteps),
            capacity=1 << 14,
            keep=lambda m: end_of_tick_state(m) is not None,
        )
        self.cmd_pub = self.publisher(self.keys.follower_cmd_pose, realtime=not self.lockstep)
        self.episode_pub = self.publisher(self.keys.episodes, realtime=False)
        time.sleep(0.3)
        self.journal = RunJournal(journal, self.launch_id)
        self.episode_kind = "playback"
        self.done_keys: set[str] = set()

    # --- the rig's actors -------------------------------------------------------------------------
    def _on_alive(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._alive_lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive[name] += 1
                self._present.add(name)
            else:
                self._present.discard(name)

    def _rig_state(self) -> tuple:
        """Which watched actors are up, and how often each has appeared: a change is a loss."""
        with self._alive_lock:
            return tuple((name, self._alive[name], name in self._present) for name in self.watched)

    def _check_rig(self, since: tuple) -> None:
        now = self._rig_state()
        if now != since:
            lost = [a for (a, n0, up0), (_, n1, up1) in zip(since, now, strict=True) if (n0, up0) != (n1, up1)]
            raise ActorLost(", ".join(lost))

    def _recover(self, playback: Playback) -> None:
        """After a loss: wait until the rig is back, then abort the episode left unfinished."""
        self.wait_alive(self.watched, self.params.start_timeout_s)
        time.sleep(0.3)  # the restarted actors' subscriptions reach this session's routes
        self._abort_open(playback)

    def _abort_open(self, playback: Playback | None = None) -> None:
        """Abort the journal's open episode, the playback of `playback` (None: one a restarted
        producer left, unnamed), and make sure the recorder has the abort on disk."""
        ep = self.journal.open
        if ep is None:
            return
        abort = Episode(
            event="abort",
            episode=ep.episode,
            kind=self.episode_kind,
            task=self.config.rig.task,
            header=Header(t_ns=self._t_ns(ep.first_tick), tick=ep.first_tick),
            **_episode_label(playback),
        )
        self.episode_pub.put(encode(abort))
        if self.recorder is not None:
            self._sync(ep.episode, ep.first_tick, ep.first_tick, lambda r: r["aborted"])
        self.log("episode_aborted", episode=ep.episode)
        self.journal.finish()

    def _sync(self, episode: int, first_tick: int, end_tick: int, complete) -> dict:
        """The recorder's account of an episode, asked until `complete(reply)` (it may trail the
        last messages by a moment); raises ActorLost if it never is."""
        reply = {}
        for _ in range(SYNC_TRIES):
            try:
                request = {"episode": episode, "first_tick": first_tick, "end_tick": end_tick}
                reply = self.call(self.recorder, "sync", request, timeout_s=10.0)
            except RpcError as exc:
                if "recording has stopped" in str(exc):  # disk full: running the episode again cannot help
                    raise StartupRefused(f"{self.recorder}: {exc}; free space, then run again") from None
                raise ActorLost(f"{self.recorder} ({exc})") from None
            if complete(reply):
                return reply
            time.sleep(0.05)
        raise ActorLost(f"{self.recorder} (recorded {reply.get('counts')} of episode {episode})")

    def _expected_counts(self, first: int, ticks: int) -> dict[str, int]:
        """What a complete recording of ticks first .. first+ticks-1 holds, per key."""
        want = {self.keys.follower_cmd_pose: ticks, self.keys.follower_state: ticks}
        if self.camera_every:
            steps = range(first * STEPS_PER_TICK, (first + ticks) * STEPS_PER_TICK)
            want[self.camera_key] = sum(1 for s in steps if (s + 1) % self.camera_every == 0)
        return want

    # --- the two modes --------------------------------------------------------------------------------
    def _rollouts(self, params: SchedulerParams, reference: PoseTrajectory, speed: int, out: Path) -> int:
        """`rollouts` noisy executions of the refined reference, each a recorded episode of kind rollout;
        a restarted scheduler skips the rollouts it finished (the same draws, from the seed)."""
        rig = self.config.rig
        noise = RolloutNoise(params.noise_m, params.noise_rad, params.noise_cutoff_hz, params.start_noise_m, params.fade_fraction)
        clock = SessionClock(rig.rig_profile().ft.reset_duration_s)
        rng = np.random.default_rng(params.seed)
        self.episode_kind = "rollout"
        self.done_keys = {f"rollout-{k}" for k in self.journal.rows}
        self._resume()
        for k in range(params.rollouts):
            noisy = noisy_reference(reference, noise, rng)  # drawn in order whether or not it runs again
            playback = rollout_playback(clock, params.method, speed, k + 1, noisy)  # likewise
            if str(k) not in self.journal.rows:
                ex = self._execute(noisy, playback, key=f"rollout-{k}")
                row = {
                    "rollout": k + 1,
                    **(ex.outcome or {}),
                    "protective_stop": ex.protective_stop,
                    "peak_force_n": round(ex.peak_force_n, 3),
                }
                self.journal.finish(str(k), row)
                self.log("rollout", **row)
            bar = "#" * int(30 * (k + 1) / params.rollouts)
            print(
                f"\r[{rig.task}] rollouts {bar:<30} {k + 1:>3}/{params.rollouts}",
                end="" if k + 1 < params.rollouts else "\n",
                flush=True,
            )
        summary = [self.journal.rows[str(k)] for k in range(params.rollouts)]
        (out / "rollouts.json").write_text(
            json.dumps({"task": rig.task, "method": params.method, "speed": speed, "rollouts": summary}, indent=1)
        )
        return 0

    def _refine(self, params: SchedulerParams, demo: Demonstration, out: Path) -> int:
        rig = self.config.rig
        config = refinement_config(params, rig.task)
        # The journal's open episode is closed by the checkpoint: an execution that is in it is complete.
        execute = CheckpointedExecute(
            lambda ref, playback: self._execute(ref, playback, key=CheckpointedExecute.key(ref, playback)),
            out / "checkpoint.npz",
        )
        self.done_keys = set(execute.cache)
        self._resume()
        speeds = config.speeds
        lead = config.lead_schedule
        per_method = {
            "playback": len(speeds),
            "i2rlc": params.iterations * len(i2rlc_stages(speeds)),
            "irlc": sum(matched_irlc_iterations(n, params.iterations, speeds) for n in speeds),
            "lirlc": lead.playbacks,
        }
        finals = {"playback": len(speeds), "i2rlc": len(speeds), "irlc": len(speeds), "lirlc": len(lead.speeds)}
        total = sum(per_method[m] + config.heldout * (finals[m] + 1) for m in params.methods)  # + held-out replays
        done = [0]

        def progress(it) -> None:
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

        clock = SessionClock(rig.rig_profile().ft.reset_duration_s)
        result = compare_methods(execute, demo, config, rig.task, progress=progress, clock=clock)
        files = write_refinement(result, out)
        self.log("done", out=str(out), replayed_from_checkpoint=execute.replayed, files=[p.name for p in files])
        print(result.table_md, flush=True)
        return 0

    def _resume(self) -> None:
        """A restarted scheduler: the episode it left open is aborted, unless it completed (its
        execution is checkpointed, or its rollout row saved) and only its closing was lost."""
        open_ep = self.journal.open
        if self.journal.resumed:
            open_fields = vars(open_ep) if open_ep else None
            self.log("resumed", next_tick=self.journal.next_tick, next_episode=self.journal.next_episode, open=open_fields)
        if open_ep is not None and open_ep.key in self.done_keys:
            self.journal.finish()
        elif open_ep is not None:
            for attempt in range(1, MAX_ATTEMPTS + 1):
                try:
                    self._abort_open()
                    return
                except ActorLost as exc:  # the recorder went away too while this one restarted
                    self.log("resume_lost", lost=str(exc), attempt=attempt)
                    self.wait_alive(self.watched, self.params.start_timeout_s)
                    time.sleep(0.3)
            raise RuntimeError(f"could not abort the open episode: the recorder was lost {MAX_ATTEMPTS} times in a row")

    # --- one playback ---------------------------------------------------------------------------------
    def _execute(self, reference: PoseTrajectory, playback: Playback, key: str) -> Execution:
        """Play `reference` as one episode, `playback` naming it; a run that lost the follower or the
        recorder is aborted and run again (the scene reset makes it the same run). The journal's
        episode stays open until its result is saved (a checkpoint, a rollout row): `_resume`
        decides by that."""
        for attempt in range(1, MAX_ATTEMPTS + 1):
            try:
                return self._play(reference, playback, key)
            except ActorLost as exc:
                self.log("playback_lost", lost=str(exc), attempt=attempt, episode=vars(self.journal.open))
                self._recover(playback)
        raise RuntimeError(f"a playback lost the follower or the recorder {MAX_ATTEMPTS} times in a row")

    def _play(self, reference: PoseTrajectory, playback: Playback, key: str) -> Execution:
        if self.stopping.is_set():
            raise InterruptedError("stopping")
        n = len(reference)
        rig_state = self._rig_state()
        ep = self.journal.begin(n, key)  # on disk before the episode starts
        first = reference.pose(0)
        # the sensor noise of this reference, as in-process; the follower steps from tick ep.first_tick
        try:
            self.reset_sim_scene(
                first.translation,
                first.rotation,
                noise_run=reference.noise_run(playback.replay),
                tick=ep.first_tick,
                session=playback.session,
                session_time_s=playback.session_time_s,
            )
        except RpcError as exc:
            if "no reply" not in str(exc):
                raise  # the follower refused the reset: running it again would not help
            raise ActorLost(f"follower ({exc})") from None
        self._check_rig(rig_state)
        self.states.accept(len(self.states.take_all()))  # states from before the reset are not this playback's
        header = Header(t_ns=self._t_ns(ep.first_tick), tick=ep.first_tick)
        task = self.config.rig.task
        label = _episode_label(playback)
        start = Episode(event="start", episode=ep.episode, kind=self.episode_kind, task=task, header=header, **label)
        self.episode_pub.put(encode(start))
        states: list[FollowerState] = []
        period = 1.0 / reference.rate_hz
        t0 = time.perf_counter()
        sent = 0
        for k in range(n):
            tick = ep.first_tick + k
            rv = pin.log3(reference.rotations[k])
            self.cmd_pub.put(
                encode(
                    PoseCommand(
                        position=reference.positions[k].tolist(),
                        rotvec=rv.tolist(),
                        header=Header(seq=tick, t_ns=self._t_ns(tick), tick=tick),
                    )
                )
            )
            sent += 1
            if not self.lockstep:
                delay = t0 + (k + 1) * period - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            state = self._state_of(tick, rig_state)
            states.append(state)
            if state.status in STOPPED_STATUS:
                break
        end_tick = ep.first_tick + sent
        end = Episode(
            event="end",
            episode=ep.episode,
            kind=self.episode_kind,
            task=self.config.rig.task,
            header=Header(t_ns=self._t_ns(end_tick), tick=end_tick),
            **label,
        )
        self.episode_pub.put(encode(end))
        outcome = self.sim_outcome()
        if self.recorder is not None and self.lockstep:
            want = self._expected_counts(ep.first_tick, sent)
            complete = lambda r: r["started"] and r["ended"] and all(r["counts"].get(k, 0) >= v for k, v in want.items())  # noqa: E731
            self._sync(ep.episode, ep.first_tick, end_tick, complete)
        self._check_rig(rig_state)
        return Execution.from_tick_states(states, reference.rate_hz, outcome)

    def _t_ns(self, tick: int) -> int:
        return tick_t_ns(tick) if self.lockstep else time.time_ns()

    def _state_of(self, tick: int, rig_state: tuple) -> FollowerState:
        """The follower's end-of-tick state of `tick` (lockstep: exactly that tick; realtime: that
        one or a later one). Older states, and valid states of other ticks, are skipped."""
        deadline = time.monotonic() + TICK_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.stopping.is_set():
                raise InterruptedError("stopping")
            msg = self.states.get(timeout=0.1)
            if msg is None:
                self._check_rig(rig_state)
                continue
            self.states.accept()
            s = end_of_tick_state(msg)
            if s.header.tick == tick or (not self.lockstep and s.header.tick > tick):
                return s
        self._check_rig(rig_state)
        raise TimeoutError(f"no follower state for tick {tick} within {TICK_TIMEOUT_S} s")


def _episode_label(playback: Playback | None) -> dict:
    """An episode marker's label of `playback` (None: unnamed, an episode a restart left open)."""
    if playback is None:
        return {"method": "", "speed": 1, "iteration": 0}
    return {"method": playback.method, "speed": playback.speed, "iteration": playback.iteration}


class ActorLost(RuntimeError):
    """The follower or the recorder went away (or restarted) during a playback, or the recorder
    did not record it completely."""
