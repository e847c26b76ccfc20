"""What the two reference producers of the rig share, the refinement (actors/scheduler.py) and the
rollouts (actors/rollouts.py): playing a reference on the follower as one recorded episode.

For each playback: the scene reset through the follower's `@rpc/reset_scene` (fresh ink, peg back,
arm at the reference's first pose; the playback's sensor session, noise realisation and session
time, as its `core.refine.Playback` names them), an episode marked for the recorder, the reference
streamed, and a stop at a protective stop. Lockstep: the reference is known before the playback
starts, so the producer keeps up to the window the follower granted in flight (credit: the command of
tick k+W goes out once the state of tick k is in) and reads the states in order; the follower steps
the same commands in the same order whatever the window, so the results are those of a window of 1.
At a protective stop the playback ends at that tick: the commands already in flight are refused by
the follower, not executed, and lie outside the episode (its end marker is one past the stopped tick).

Killed at any moment, a producer gives the same results: its run journal (actors/journal.py) keeps
the tick and episode counters and the episode in progress, so a restarted producer continues the
clock, aborts the episode it left unfinished and runs it again. A playback during which the follower
or the recorder went away (liveliness), during which the follower lost its arm's controller (status
`disconnected`: a cable, a switch; run again once the follower is back), or that the recorder did
not record completely (`@rpc/sync` after each episode), is aborted and run again as well: the scene
reset makes it the same run.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from pathlib import Path

import pinocchio as pin
import zenoh

from actors.journal import RunJournal
from actors.runtime import Actor, RpcError, StartupRefused, wait_until
from core.follower import Execution
from core.io.mcap import NotAnMcap, read_recording
from core.messages import (
    STOPPED_STATUS,
    Episode,
    FollowerState,
    FollowerSteps,
    Header,
    PoseCommand,
    encode,
    end_of_tick_state,
)
from core.refine import Playback
from core.se3 import PoseTrajectory
from core.timing import MAX_LOCKSTEP_WINDOW, STEPS_PER_TICK, TICK_TIMEOUT_S, tick_t_ns

MAX_ATTEMPTS = 5  # runs of one playback that lost the follower or the recorder, before giving up
DISCONNECTED = "disconnected"  # the follower's status for a lost controller (core/messages.FOLLOWER_STATUS)
READY_HOLD_S = 0.2  # a follower back from a lost controller: this long taking commands before the playback runs again
SYNC_WAIT_S = 2.0  # the recorder's answer may trail the last messages by a moment


def newest_session(out_dir: str, task: str, exclude: str = "") -> Path:
    """The newest session under out_dir holding a finished demonstration of `task` (other than
    `exclude`, the session being recorded now)."""
    found = sorted((p for p in Path(out_dir).glob("*/session.mcap") if p.parent.name != exclude), key=lambda p: p.stat().st_mtime)
    for path in reversed(found):
        try:
            episodes = read_recording(path).episodes
        except NotAnMcap:  # a recorder killed as it began, or a stray file: no demonstration in it
            continue
        if any(e["kind"] == "demo" and e["task"] == task and e["end_ns"] is not None for e in episodes):
            return path
    raise FileNotFoundError(
        f"no session with a {task} demonstration under {out_dir}/: record one first (hasten launch deploy/sim-teleop.toml)"
    )


class ReferenceProducer(Actor):
    """An actor that plays references on the follower, one recorded episode each (`execute`)."""

    episode_kind = "playback"  # the episodes' kind: playback | rollout
    _kind = "playback"  # the kind of the episode being played (execute's)

    def connect(self, wait_for: tuple[str, ...], start_timeout_s: float, journal: Path) -> None:
        """Wait for the rig (`wait_for`), subscribe to the follower's state, open the command and
        episode publishers and the run journal at `journal`."""
        rig = self.config.rig
        self.start_timeout_s = start_timeout_s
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
        self.wait_alive(wait_for, start_timeout_s)
        # One state per tick is needed: the end-of-tick one (the others are validated and skipped).
        self.states = self.inbox(
            self.keys.follower_state,
            (FollowerState, FollowerSteps),
            capacity=1 << 14,
            keep=lambda m: end_of_tick_state(m) is not None,
        )
        self.cmd_pub = self.publisher(self.keys.follower_cmd_pose, realtime=not self.lockstep)
        self.episode_pub = self.publisher(self.keys.episodes, realtime=False)
        self.wait_routes((self.cmd_pub, self.episode_pub), wait_for)
        self.journal = RunJournal(journal, self.launch_id)
        self.done_keys: set[str] = set()  # the journal keys whose results are saved (`resume`)
        # Where the streaming's time goes (logged with `done`, read by `hasten bench lockstep`).
        self.stream_profile = {"ticks": 0, "send_s": 0.0, "state_wait_s": 0.0}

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

    def _recover(self, playback: Playback, lost: ActorLost) -> None:
        """After a loss: wait until the rig is back (a follower that lost its controller: until it
        reports a status that takes commands again), then abort the episode left unfinished."""
        self.wait_alive(self.watched, self.start_timeout_s)
        self.wait_routes((self.cmd_pub, self.episode_pub), self.watched)  # the restarted actors' subscriptions
        if isinstance(lost, ControllerDisconnected):
            self._wait_follower_ready(self.start_timeout_s + self._follower_reconnect_s())
        self._abort_open(playback)

    def _follower_reconnect_s(self) -> float:
        follower = self.config.actors.get("follower")
        return follower.params.reconnect_s if follower is not None and follower.kind == "follower" else 0.0

    def _wait_follower_ready(self, timeout_s: float) -> None:
        """Until the follower's states show a status that takes commands (its controller back) for
        READY_HOLD_S in a row. The states queued so far are from before or during the loss."""
        self.states.accept(len(self.states.take_all()))
        deadline = time.monotonic() + timeout_s
        status, ready_since = DISCONNECTED, None
        while time.monotonic() < deadline:
            if self.stopping.is_set():
                raise InterruptedError("stopping")
            msg = self.states.get(timeout=0.1)
            if msg is None:
                continue
            self.states.accept()
            status = end_of_tick_state(msg).status
            if status in STOPPED_STATUS:
                ready_since = None
            elif ready_since is None:
                ready_since = time.monotonic()
            elif time.monotonic() - ready_since >= READY_HOLD_S:
                self.log("follower_back", status=status)
                return
        raise TimeoutError(f"the follower still reports {status!r} after {timeout_s:.0f} s: its controller did not come back")

    def _abort_open(self, playback: Playback | None = None) -> None:
        """Abort the journal's open episode, the playback of `playback` (None: one a restarted
        producer left, unnamed), and make sure the recorder has the abort on disk."""
        ep = self.journal.open
        if ep is None:
            return
        abort = Episode(
            event="abort",
            episode=ep.episode,
            kind=self._kind if playback is not None else self.episode_kind,  # (unnamed: a restarted producer's)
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
        """The recorder's account of an episode, asked (every 50 ms, for up to SYNC_WAIT_S) until
        `complete(reply)` (it may trail the last messages by a moment); raises ActorLost if it never is."""
        reply = {}
        request = {"episode": episode, "first_tick": first_tick, "end_tick": end_tick}

        def recorded() -> bool:
            nonlocal reply
            try:
                reply = self.call(self.recorder, "sync", request, timeout_s=10.0)
            except RpcError as exc:
                if "recording has stopped" in str(exc):  # disk full: running the episode again cannot help
                    raise StartupRefused(f"{self.recorder}: {exc}; free space, then run again") from None
                raise ActorLost(f"{self.recorder} ({exc})") from None
            return complete(reply)

        try:
            wait_until(recorded, "", SYNC_WAIT_S)
        except TimeoutError:
            raise ActorLost(f"{self.recorder} (recorded {reply.get('counts')} of episode {episode})") from None
        return reply

    def _expected_counts(self, first: int, ticks: int) -> dict[str, int]:
        """What a complete recording of ticks first .. first+ticks-1 holds, per key."""
        want = {self.keys.follower_cmd_pose: ticks, self.keys.follower_state: ticks}
        if self.camera_every:
            steps = range(first * STEPS_PER_TICK, (first + ticks) * STEPS_PER_TICK)
            want[self.camera_key] = sum(1 for s in steps if (s + 1) % self.camera_every == 0)
        return want

    def resume(self) -> None:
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
                    self.wait_alive(self.watched, self.start_timeout_s)
                    self.wait_routes((self.cmd_pub, self.episode_pub), self.watched)
            raise RuntimeError(f"could not abort the open episode: the recorder was lost {MAX_ATTEMPTS} times in a row")

    # --- one playback ---------------------------------------------------------------------------------
    def execute(self, reference: PoseTrajectory, playback: Playback, key: str, kind: str | None = None) -> Execution:
        """Play `reference` as one episode, `playback` naming it, of `kind` (None: the producer's
        `episode_kind`; a rollouts' calibration hold is a playback, not a dataset's episode); a run that
        lost the follower or the recorder is aborted and run again (the scene reset makes it the same
        run). The journal's episode stays open until its result is saved (a checkpoint, a rollout
        row): `_resume` decides by that."""
        self._kind = kind or self.episode_kind
        for attempt in range(1, MAX_ATTEMPTS + 1):
            try:
                return self._play(reference, playback, key)
            except ActorLost as exc:
                self.log("playback_lost", lost=str(exc), attempt=attempt, episode=vars(self.journal.open))
                self._recover(playback, exc)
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
            reply = self.reset_sim_scene(
                first.translation,
                first.rotation,
                noise_run=reference.noise_run(playback.replay),
                tick=ep.first_tick,
                session=playback.session,
                session_time_s=playback.session_time_s,
                window=MAX_LOCKSTEP_WINDOW if self.lockstep else 1,
            )
        except RpcError as exc:
            if DISCONNECTED in str(exc):  # the move to the start pose met a lost controller
                raise ControllerDisconnected(f"follower ({exc})") from None
            if "no reply" not in str(exc):
                raise  # the follower refused the reset: running it again would not help
            raise ActorLost(f"follower ({exc})") from None
        self._check_rig(rig_state)
        window = _granted_window(reply) if self.lockstep else 1
        self.states.accept(len(self.states.take_all()))  # states from before the reset are not this playback's
        header = Header(t_ns=self._t_ns(ep.first_tick), tick=ep.first_tick)
        task = self.config.rig.task
        label = _episode_label(playback)
        start = Episode(event="start", episode=ep.episode, kind=self._kind, task=task, header=header, **label)
        self.episode_pub.put(encode(start))
        states: list[FollowerState] = []
        period = 1.0 / reference.rate_hz
        t0 = time.perf_counter()
        sent = 0
        profile = self.stream_profile
        for k in range(n):
            t_send = time.perf_counter()
            while sent < min(n, k + window):  # the credit: up to `window` ticks beyond the last state in
                self._send(reference, sent, ep.first_tick + sent)
                sent += 1
            if not self.lockstep:
                delay = t0 + (k + 1) * period - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)
            t_wait = time.perf_counter()
            state = self._state_of(ep.first_tick + k, rig_state)
            profile["send_s"] += t_wait - t_send
            profile["state_wait_s"] += time.perf_counter() - t_wait
            if state.status == DISCONNECTED:
                # Not the reference's doing (a cable, a switch): no measurement of it, run again.
                raise ControllerDisconnected(f"follower (its arm's controller was lost at tick {state.header.tick})")
            states.append(state)
            if state.status in STOPPED_STATUS:
                break
        profile["ticks"] += len(states)
        if sent > len(states):
            self.log("in_flight_at_stop", tick=ep.first_tick + len(states) - 1, refused=sent - len(states))
        end_tick = ep.first_tick + len(states)  # the episode's commands: the ticks that were executed
        end = Episode(
            event="end",
            episode=ep.episode,
            kind=self._kind,
            task=self.config.rig.task,
            header=Header(t_ns=self._t_ns(end_tick), tick=end_tick),
            **label,
        )
        self.episode_pub.put(encode(end))
        outcome = self.sim_outcome()
        if self.recorder is not None and self.lockstep:
            want = self._expected_counts(ep.first_tick, len(states))
            complete = lambda r: r["started"] and r["ended"] and all(r["counts"].get(k, 0) >= v for k, v in want.items())  # noqa: E731
            self._sync(ep.episode, ep.first_tick, end_tick, complete)
        self._check_rig(rig_state)
        return Execution.from_tick_states(states, reference.rate_hz, outcome)

    def _send(self, reference: PoseTrajectory, k: int, tick: int) -> None:
        rv = pin.log3(reference.rotations[k])
        header = Header(seq=tick, t_ns=self._t_ns(tick), tick=tick)
        self.cmd_pub.put(encode(PoseCommand(position=reference.positions[k].tolist(), rotvec=rv.tolist(), header=header)))

    def _t_ns(self, tick: int) -> int:
        return tick_t_ns(tick) if self.lockstep else time.time_ns()

    def _state_of(self, tick: int, rig_state: tuple) -> FollowerState:
        """The follower's end-of-tick state of `tick` (lockstep: exactly that tick; realtime: that
        one, a later one, or a stopped one). Older states, and valid states of other ticks, are skipped."""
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
            # Realtime: a stop refuses the commands after it, so its states keep the last accepted tick.
            if s.header.tick == tick or (not self.lockstep and (s.header.tick > tick or s.status in STOPPED_STATUS)):
                return s
        self._check_rig(rig_state)
        raise TimeoutError(f"no follower state for tick {tick} within {TICK_TIMEOUT_S} s")


def _granted_window(reply: dict) -> int:
    """The credit a follower's scene-reset reply grants (a follower that grants none: 1)."""
    window = reply.get("window", 1)
    if not isinstance(window, int) or isinstance(window, bool) or not 1 <= window <= MAX_LOCKSTEP_WINDOW:
        raise RpcError(f"follower reset_scene: window must be 1..{MAX_LOCKSTEP_WINDOW}, got {window!r}")
    return window


def _episode_label(playback: Playback | None) -> dict:
    """An episode marker's label of `playback` (None: unnamed, an episode a restart left open)."""
    if playback is None:
        return {"method": "", "speed": 1, "iteration": 0}
    return {"method": playback.method, "speed": playback.speed, "iteration": playback.iteration}


class ActorLost(RuntimeError):
    """The follower or the recorder went away (or restarted) during a playback, or the recorder
    did not record it completely."""


class ControllerDisconnected(ActorLost):
    """The follower lost its arm's controller during a playback (status `disconnected`): the
    playback is aborted and run again once the follower takes commands again."""
