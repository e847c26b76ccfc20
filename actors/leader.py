"""The leader actor: joint angles at 50 Hz, force feedback K_f J^T F_ext from the follower's wrench.

The feedback is bounded (core/safety.py FeedbackGuard): a follower state whose wrench is not one the
follower could report is rejected and the last plausible wrench kept; no state for `max_age_s`
renders none; the rendered torque is clipped per joint to `feedback_torque_limit_nm`.

Backends:
- sim: a simulated operator performs the task's demonstration at human speed through the leader
  (the scripted reference of core/sim/demos.py, mapped to joints with the shared kinematics) and
  yields to the force feedback like a compliant hand: the rendered feedback force pushes the hand
  by K_f F / k_hand, and the hand's pose is what the leader's encoders read.
- dynamixel: the 3D-printed leader (actors/backends/dynamixel.py).
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin

from actors.runtime import Actor, RpcError, follower_tcp
from core.config import LeaderParams
from core.inbox import Inbox
from core.messages import (
    Episode,
    FollowerState,
    FollowerSteps,
    Header,
    LeaderFeedback,
    LeaderJoints,
    encode,
    end_of_tick_state,
)
from core.robot import HOME_Q, Kinematics
from core.safety import FeedbackGuard, StreamOrder
from core.sim.demos import demo_reference
from core.sim.plant import operator_for
from core.sim.scenes import build_scene
from core.sim.teleop import VisualCorrection, VisualCorrectionParams
from core.timing import STEPS_PER_TICK, CycleTimer, tick_t_ns

LOCKSTEP_WAIT_S = 10.0
PREROLL_MAX_TICKS = 500  # 10 s to bring the follower to the demonstration's start
PREROLL_TOLERANCE_M = 0.002
# Realtime: a live follower-state stream's step goes forward by at most this much per state taken
# (1 s at 500 Hz); a state further ahead (a forgery, a second follower) is refused.
MAX_STEP_ADVANCE = 500


def feedback_torque(kin: Kinematics, q: np.ndarray, wrench_base: np.ndarray, gain: float) -> np.ndarray:
    """Joint torques that render the follower's wrench on the leader: K_f J(q)^T F (same kinematics)."""
    jac = pin.computeFrameJacobian(kin.model, kin.data, q, kin.tcp_id, pin.LOCAL_WORLD_ALIGNED)
    return gain * jac.T @ wrench_base


class LeaderActor(Actor):
    kind = "leader"

    def run(self) -> int:
        params: LeaderParams = self.config.actors[self.name].params
        if params.backend == "dynamixel":
            return self._run_dynamixel(params)
        rig = self.config.rig
        lockstep = rig.clock == "lockstep"
        scene = build_scene(rig.task, rig.offset)
        kin = Kinematics(follower_tcp(self.config))  # the follower's tool: it turns these joints into its TCP
        # The rig profile's simulated person (their encoders' quantisation included, and their eyes:
        # slow offsets of the follower they see are corrected), or the script played blind.
        profile = rig.rig_profile()
        demo = demo_reference(scene, operator_for(profile)).downsample(params.pace)
        eyes = VisualCorrection() if profile.operator.model == "human" else None
        # Aligning the arms before the demonstration, in free air, the person sees the height too.
        align = VisualCorrection(VisualCorrectionParams(axes=(1.0, 1.0, 1.0))) if eyes else None
        self.log("waiting_for", actors=list(params.wait_for))
        self.wait_alive(params.wait_for, params.start_timeout_s)
        # Lockstep: one block per tick, its last state is what matters; realtime: every state (newest wins).
        keep = (lambda m: end_of_tick_state(m) is not None) if lockstep else None
        self._follow_states(params, lockstep)
        types = (FollowerSteps, FollowerState) if lockstep else FollowerState
        states = self.inbox(self.keys.follower_state, types, capacity=1 << 16, keep=keep, admit=self._state_problem)
        joints_pub = self.publisher(self.keys.leader_joints, realtime=not lockstep)
        feedback_pub = self.publisher(self.keys.leader_feedback, realtime=not lockstep)
        episode_pub = self.publisher(self.keys.episodes, realtime=False)
        self.wait_routes((joints_pub, feedback_pub, episode_pub), params.wait_for)

        def t_ns(tick: int) -> int:
            return tick_t_ns(tick) if lockstep else time.time_ns()

        q = kin.ik(demo.pose(0), HOME_Q)
        start_pos = demo.pose(0).translation
        hand_offset = np.zeros(3)
        wrench = np.zeros(6)
        last_step = -1
        self._last_position = None
        timer = CycleTimer(params.rate_hz)
        start = time.perf_counter()
        tick = 0

        def next_tick() -> None:
            nonlocal last_step, wrench
            if lockstep and tick > 0:
                last_step, wrench = self._wait_state(states, STEPS_PER_TICK * tick - 1, last_step, wrench)
            else:
                if tick > 0:
                    timer.wait()
                last_step, wrench = self._latest_state(states, last_step, wrench)
                if not lockstep:
                    wrench = self.guard.wrench(time.monotonic())

        # Pre-roll, as an operator aligns the arms before demonstrating: hold the start pose until
        # the follower has reached it (by eye, where the person corrects what they see). Not part of
        # the episode.
        waited = False  # whether the state of the last pre-roll tick has been waited for
        while tick < PREROLL_MAX_TICKS:
            next_tick()
            waited = True
            if self.stopping.is_set():
                return 1
            if self._last_position is not None and np.linalg.norm(self._last_position - start_pos) < PREROLL_TOLERANCE_M:
                break
            if align is not None:
                aligned = pin.SE3(demo.pose(0).rotation, start_pos + align.update(start_pos, self._last_position))
                q = kin.ik(aligned, q, tol=1e-12, max_iter=20)
            joints_pub.put(encode(LeaderJoints(q=q.tolist(), header=Header(seq=tick, t_ns=t_ns(tick), tick=tick))))
            tick += 1
            waited = False
        first = tick
        episode = Episode(
            event="start", episode=0, kind="demo", task=rig.task, method="teleop", header=Header(t_ns=t_ns(first), tick=first)
        )
        episode_pub.put(encode(episode))
        for k in range(len(demo)):
            if self.stopping.is_set():
                self.log("interrupted", tick=tick)
                return 1
            if k > 0 or not waited:  # (a pre-roll that ran out has not waited for its last state)
                next_tick()
            # The operator's hand yields to the rendered feedback force (its own compliance).
            feedback_force = params.force_feedback_gain * wrench[:3]
            hand_offset += 0.2 * (feedback_force / params.operator_stiffness_n_per_m - hand_offset)
            target = demo.pose(k)
            seen = eyes.update(demo.positions[max(k - 1, 0)], self._last_position) if eyes else 0.0
            target = pin.SE3(target.rotation, target.translation + hand_offset + seen)
            q = kin.ik(target, q, tol=1e-12, max_iter=20)
            header = Header(seq=tick, t_ns=t_ns(tick), tick=tick)
            joints_pub.put(encode(LeaderJoints(q=q.tolist(), header=header)))
            tau = self.guard.clip(feedback_torque(kin, q, wrench, params.force_feedback_gain))
            fb_header = Header(seq=k, t_ns=header.t_ns, tick=tick)  # its own stream: seq from 0
            feedback_pub.put(encode(LeaderFeedback(torque=tau.tolist(), wrench=wrench.tolist(), header=fb_header)))
            tick += 1
        if lockstep:
            self._wait_state(states, STEPS_PER_TICK * tick - 1, last_step, wrench)
        end = Episode(
            event="end", episode=0, kind="demo", task=rig.task, method="teleop", header=Header(seq=1, t_ns=t_ns(tick), tick=tick)
        )
        episode_pub.put(encode(end))
        self.log("demo_done", ticks=len(demo), preroll_ticks=first, wall_s=round(time.perf_counter() - start, 3))
        # Lockstep: every tick's joints and follower state are recorded (none is dropped; the
        # recorder counts by tick what carries the tick's pose).
        keys = (self.keys.leader_joints, self.keys.follower_state)
        return self._confirm_recorded(first, tick, dict.fromkeys(keys, tick - first) if lockstep else {})

    def _run_dynamixel(self, params: LeaderParams) -> int:
        """The real leader: read the servos, render gravity/friction compensation and the force
        feedback, publish the joints; until stopped. Realtime only."""
        from actors.backends.dynamixel import DynamixelLeaderArm, LeaderCalibration

        kin = Kinematics(follower_tcp(self.config))
        cal = LeaderCalibration(ids=params.ids, offsets=params.offsets, signs=params.signs)
        arm = DynamixelLeaderArm(params.port, params.baudrate, cal)
        try:
            self.wait_alive(params.wait_for, params.start_timeout_s)
            self._follow_states(params, lockstep=False)
            states = self.inbox(self.keys.follower_state, FollowerState, capacity=1 << 12, admit=self._state_problem)
            joints_pub = self.publisher(self.keys.leader_joints)
            feedback_pub = self.publisher(self.keys.leader_feedback)
            episode_pub = self.publisher(self.keys.episodes, realtime=False)
            self.wait_routes((joints_pub, feedback_pub, episode_pub), params.wait_for)
            # A real operator's session is one demonstration: from the first joints sent until the
            # leader is stopped (Ctrl-C on its host); the scheduler refines what lies between.
            episode_pub.put(encode(self._demo_marker("start", 0)))
            self.log("demo_started")
            timer = CycleTimer(params.rate_hz)
            k = 0
            last_step, wrench = -1, np.zeros(6)
            while not self.stopping.is_set():
                q = arm.read()
                last_step, wrench = self._latest_state(states, last_step, wrench)
                wrench = self.guard.wrench(time.monotonic())  # none if the follower went quiet
                feedback = self.guard.clip(feedback_torque(kin, q, wrench, params.force_feedback_gain))
                arm.command_torque(arm.compensation_torque(q, arm.qd) + feedback)
                header = Header(seq=k, t_ns=time.time_ns(), tick=k)
                joints_pub.put(encode(LeaderJoints(q=q.tolist(), header=header)))
                feedback_pub.put(encode(LeaderFeedback(torque=feedback.tolist(), wrench=wrench.tolist(), header=header)))
                k += 1
                timer.wait()
            episode_pub.put(encode(self._demo_marker("end", k)))
            self.log("demo_done", ticks=k)
            # Realtime: the joints may drop, the markers never. The episode ends because the leader
            # is stopped: its recorder (on another host, or stopped after it) is asked all the same.
            return self._confirm_recorded(0, k, {}, interruptible=False)
        finally:
            arm.close()

    def _confirm_recorded(self, first: int, end: int, want: dict[str, int], interruptible: bool = True) -> int:
        """Before the leader exits (which ends a teleop rig: `exit_with`; stops the supervisor's
        recorder after it), every recorder says it has the demonstration on disk (both markers,
        and `want` per key over its ticks): no recorder is stopped, and no session closed, with
        the last messages still on their way. 1 if one cannot say so (gone, a full disk,
        something missing), with a `not_recorded` line naming it."""
        try:
            self.wait_recorded(0, first, end, want, interruptible=interruptible)
        except (RpcError, TimeoutError) as exc:
            self.log("not_recorded", error=str(exc))
            return 1
        return 0

    def _demo_marker(self, event: str, tick: int) -> Episode:
        return Episode(
            event=event,
            episode=0,
            kind="demo",
            task=self.config.rig.task,
            method="teleop",
            header=Header(seq=0 if event == "start" else 1, t_ns=time.time_ns(), tick=tick),
        )

    def _follow_states(self, params: LeaderParams, lockstep: bool) -> None:
        self.guard = FeedbackGuard(params.feedback)
        self.lockstep = lockstep
        self.state_order = StreamOrder(MAX_STEP_ADVANCE, name="step")
        self._state_s: float | None = None  # when the last state was taken (realtime)

    def _state_problem(self, msg: FollowerState) -> str | None:
        """Realtime: whether a state belongs to the follower's live stream (lockstep waits for
        exact steps instead)."""
        if self.lockstep:
            return None
        live = self._state_s is not None and time.monotonic() - self._state_s < self.guard.limits.max_age_s
        return self.state_order.problem(msg.step, live)

    def _handle(self, msg: FollowerState, states: Inbox, last_step: int, wrench: np.ndarray) -> tuple[int, np.ndarray]:
        now = time.monotonic()
        reason = self._state_problem(msg) or self.guard.offer(np.array(msg.wrench), now)
        if reason is not None:
            states.reject(reason)  # not rendered: the last plausible wrench stays
            return (last_step if not self.lockstep else msg.step), self.guard.last
        states.accept()
        self.state_order.accept(msg.step)
        self._state_s = now
        self._last_position = np.array(msg.position)
        return msg.step, self.guard.last

    def _latest_state(self, states: Inbox, last_step: int, wrench: np.ndarray) -> tuple[int, np.ndarray]:
        for msg in states.take_all():
            last_step, wrench = self._handle(msg, states, last_step, wrench)
        return last_step, wrench

    def _wait_state(self, states: Inbox, step: int, last_step: int, wrench: np.ndarray) -> tuple[int, np.ndarray]:
        """Lockstep: block until the follower has published the state of control step `step`
        (exactly that step: in lockstep the follower's steps are the producer's ticks x 10)."""
        deadline = time.monotonic() + LOCKSTEP_WAIT_S
        while last_step != step:
            if self.stopping.is_set():
                return last_step, wrench
            if time.monotonic() > deadline:
                raise TimeoutError(f"no follower state for step {step} within {LOCKSTEP_WAIT_S} s")
            msg = states.get(timeout=0.1)
            if msg is None:
                continue
            if isinstance(msg, FollowerSteps):
                msg = msg.state(-1)
            if msg.step != step:
                states.accept()  # valid, but not the step awaited: an older one, or not the follower's
                continue
            last_step, wrench = self._handle(msg, states, last_step, wrench)
        return last_step, wrench
