"""The refinement scheduler: a recorded demonstration refined with playback, IRLC, I2RLC and LIRLC
by driving the follower over Zenoh.

It loads the demo episode from a session MCAP (reference = FK of the leader's joints, measured =
the follower's TCP at the end of each tick), then runs core.refine's comparison with an `execute`
that plays each reference as one recorded episode (actors/producer.py: scene reset, episode
markers, lockstep streaming, protective stop; killed at any moment, the same results). Every
execution is checkpointed (actors/refine_files.py), so a restarted scheduler resumes with the same
results. Writes results.json, references.npz, table.md and finals.npz; it logs each playback
(`iteration`) and how many it plans (`planned`), from which the CLI draws progress and, after the
run, plots.
"""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path

import numpy as np
import pinocchio as pin

from actors.producer import ReferenceProducer, newest_session
from actors.refine_files import CheckpointedExecute, write_refinement
from actors.runtime import follower_tcp
from core.config import SchedulerParams
from core.io.mcap import read_recording
from core.messages import ConfirmRequest, FollowerState, LeaderJoints, decode_confirm
from core.recording import decoded
from core.refine import (
    CALIBRATION,
    Demonstration,
    Playback,
    RefinementConfig,
    SessionClock,
    compare_methods,
    planned_playbacks,
    task_bound,
)
from core.robot import Kinematics
from core.se3 import PoseTrajectory
from core.timing import ends_tick


def refinement_config(params: SchedulerParams, task: str) -> RefinementConfig:
    """The scheduler's refinement settings for `task` as core.refine takes them."""
    if params.max_deviation_m <= 0:
        bound = None
    elif params.bound_shape == "task":
        tangent = {"tangent_m": params.max_tangent_deviation_m} if params.max_tangent_deviation_m > 0 else {}
        bound = task_bound(task, normal_m=params.max_normal_deviation_m, max_rad=params.max_deviation_rad, **tangent)
    else:
        bound = (params.max_deviation_m, params.max_deviation_rad)
    lead = params.lead_config()
    return RefinementConfig(
        speeds=list(params.speeds),
        iterations=params.iterations,
        gain=params.gain,
        bound=bound,
        methods=params.methods,
        heldout=params.heldout,
        calibration_s=params.calibration_s,
        lead=lead,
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


class OperatorGate:
    """`confirm = "ready"`: before each playback the scheduler waits until an operator calls its
    `@rpc/confirm` (`hasten confirm`; the lab profile's ACL lets only operators call it); `"outcome"`:
    after each playback too, for the operator's outcome (`--erased F` or `--inserted yes|no`), which
    goes into results.json beside the measured one (`operator_erased_fraction`, `operator_inserted`).
    `"none"`: no wait (a simulated rig resets its scene itself). A sitting's calibration hold
    (core/refine/sittings.py) waits for "ready" only."""

    def __init__(self, actor: ReferenceProducer, mode: str) -> None:
        self.actor, self.mode = actor, mode
        self._cond = threading.Condition()
        self._waiting: tuple[str, str] | None = None  # (phase, playback label)
        self._answer: ConfirmRequest | None = None
        if mode != "none":
            actor.serve("confirm", self._rpc_confirm)

    def wait(self, phase: str, playback: Playback) -> dict:
        """Block until an operator confirms `phase` ("ready" or "outcome") of `playback` (nothing to
        wait for in this mode: at once); the operator's outcome (empty for "ready")."""
        if self.mode == "none" or (phase == "outcome" and self.mode != "outcome"):
            return {}
        if phase == "outcome" and playback.method.endswith(CALIBRATION):
            return {}  # a sitting's calibration hold has no outcome (the arm moves, so "ready" it has)
        label = f"{playback.method} {playback.speed:g}x #{playback.iteration}"
        with self._cond:
            self._waiting, self._answer = (phase, label), None
        self.actor.log("waiting_for_operator", phase=phase, playback=label)
        with self._cond:
            while self._answer is None:
                if self.actor.stopping.is_set():
                    raise InterruptedError("stopping")
                self._cond.wait(0.2)
            answer, self._waiting = self._answer, None
        judged = answer.outcome()
        self.actor.log("operator_confirmed", phase=phase, playback=label, operator=answer.operator, **judged)
        return judged

    def _rpc_confirm(self, payload: bytes | None) -> dict:
        request = decode_confirm(payload)
        with self._cond:
            if self._waiting is None:
                raise ValueError("confirm: no playback is waiting for an operator now")
            phase, label = self._waiting
            if phase == "outcome" and not request.outcome():
                raise ValueError(f"confirm: {label} has been played: give its outcome (--erased F or --inserted yes|no)")
            if phase == "ready" and request.outcome():
                raise ValueError(f"confirm: {label} has not been played yet: confirm without an outcome")
            self._answer = request
            self._cond.notify_all()
        return {"confirmed": phase, "playback": label}


class SchedulerActor(ReferenceProducer):
    kind = "scheduler"
    episode_kind = "playback"

    def run(self) -> int:
        params: SchedulerParams = self.config.actors[self.name].params
        rig = self.config.rig
        if rig.clock != "lockstep":
            self.log("warning", note="realtime refinement streams references at 50 Hz on the wall clock")
        session = Path(params.session) if params.session else newest_session(rig.out_dir, rig.task, exclude=self.session_id)
        out = Path(params.out) if params.out else session.parent / rig.task
        out.mkdir(parents=True, exist_ok=True)
        kin = Kinematics(follower_tcp(self.config))  # the follower's tool: the joints it was sent give its poses
        demo, ep = load_demonstration(session, params.episode, kin)
        if ep["task"] != rig.task:
            raise ValueError(f"{session}: the demonstration is of {ep['task']!r}, the rig is set for {rig.task!r}")
        self.log("demonstration", session=str(session), ticks=len(demo.reference), out=str(out))
        self.connect(params.wait_for, params.start_timeout_s, out / "refine-journal.json")
        config = refinement_config(params, rig.task)
        operator = OperatorGate(self, params.confirm)

        def play(ref: PoseTrajectory, playback: Playback):
            operator.wait("ready", playback)  # the operator has reset the scene (a re-inked board, the peg back)
            ex = self.execute(ref, playback, key=CheckpointedExecute.key(ref, playback))
            judged = operator.wait("outcome", playback)  # what the operator saw, beside what was measured
            return dataclasses.replace(ex, outcome={**(ex.outcome or {}), **judged}) if judged else ex

        # The journal's open episode is closed by the checkpoint: an execution that is in it is complete
        # (a resumed refinement neither replays it nor asks the operator again).
        execute = CheckpointedExecute(play, out / "checkpoint")
        self.done_keys = set(execute.cache)
        self.resume()
        self.log("planned", task=rig.task, playbacks=planned_playbacks(config))
        clock = SessionClock(rig.rig_profile().ft.reset_duration_s)
        progress = lambda it: self.log("iteration", **it.summary())  # noqa: E731
        result = compare_methods(execute, demo, config, rig.task, progress=progress, clock=clock)
        files = write_refinement(result, out)
        self.log(
            "done",
            out=str(out),
            replayed_from_checkpoint=execute.replayed,
            files=[p.name for p in files],
            stream=self.stream_profile,
        )
        return 0
