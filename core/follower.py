"""The follower's control tick: the only way a reference reaches an arm, simulated or real.

One `FollowerController.step()`: read the F/T sensor, filter it, check the force limit (protective
stop), take the gated reference (workspace box, jump and speed limits, watchdog), run FDCC, command
the joints. `run_tick()` is one 50 Hz reference tick in lockstep: the reference offered at the
tick's first step, then `STEPS_PER_TICK` control steps. The follower actor drives exactly this, and
so do `execute()` (in-process playback: `hasten sim`, `hasten refine`, the benchmarks) and the
policy evaluation, so in-process and through-the-actors runs come from one plant.

The backend is the simulated arm (`SimArm`) or a real one (`actors/backends/ur_rtde.py`) with the
small `ArmBackend` interface; `reset_scene()` and `execute()` need a simulated one (`SimBackend`).

The published wrench (`wrench_base`) is the filtered wrench the environment exerts on the tool,
with its moment about the TCP, in base axes (`core.se3.WrenchAtTcp`); FDCC and the leader's force
feedback J^T F use the same point.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pinocchio as pin

from core.fdcc import Fdcc, FdccGains, WrenchFilter
from core.ft_filter import OmronFtFilter
from core.messages import STOPPED_STATUS
from core.robot import HOME_Q, Kinematics
from core.safety import ReferenceGate, SafetyLimits
from core.se3 import PoseTrajectory, WrenchAtTcp
from core.timing import CONTROL_RATE_HZ, first_step, steps_per_tick

IK_TOLERANCE_M = 1e-4  # a scene reset whose pose the arm cannot reach is refused
ZEROING_SAMPLES = 25  # 50 ms of the arm at rest after a scene reset, before zeroing (fills both filters)
# The watchdog hold's trim (`FollowerController._trim_hold`): the drift from where the hold began, in
# the held reference in proportion (the tool that coasts on is pulled back at once: a stiffer hold) and
# integrated (what creeps on is taken back), at most HOLD_TRIM_MAX_M together (3 N at 300 N/m: a
# person pushing the arm is yielded to, not fought). Chosen on `hasten study hold`: proportional
# 0, 0.5, 1, 2, 4, 8 took the worst rig cuts at 10x from 3.7 to 2.0-2.6 mm; integral 60 /s rang.
HOLD_TRIM_PROPORTIONAL = 8.0
HOLD_TRIM_INTEGRAL_PER_S = 30.0
# How grave a controller's fault is: a graver one seen while stopped renames the stop (the operator
# must be told of an emergency stop even when the program's stop was seen first).
FAULT_GRAVITY = {"disconnected": 0, "script_stopped": 0, "protective_stop": 1, "emergency_stop": 2}
HOLD_TRIM_MAX_M = 0.01  # the hold's trim against drift: at most this (3 N at 300 N/m)
HOLD_FORCE_MAX_N = 10.0  # the watchdog hold keeps at most this force (K^-1 F: 33 mm at 300 N/m)


@dataclass(frozen=True)
class ControllerSettings:
    """What the control tick must know of the arm behind it, and only the arm's backend knows: the
    flange -> TCP offset, FDCC's gains (the solver's settings included), the F/T filter (a fresh
    one per controller: it keeps state) and whether each sensor session is zeroed as OMRON's node does."""

    tcp_offset: pin.SE3
    gains: FdccGains
    wrench_filter: WrenchFilter | OmronFtFilter
    zero_each_session: bool = False


class ArmBackend(Protocol):
    def q(self) -> np.ndarray: ...
    def wrench(self) -> np.ndarray: ...  # environment on tool, sensor (flange) frame
    def command(self, q: np.ndarray) -> None: ...
    def step(self) -> None: ...
    def controller_settings(self, gains: FdccGains | None = None, rate_hz: float = CONTROL_RATE_HZ) -> ControllerSettings:
        """This arm's settings; `gains` replaces the paper's gains (a simulated arm keeps its profile's solver settings)."""
        ...


class SimBackend(ArmBackend, Protocol):
    session: int | None

    def reset(
        self, q: np.ndarray, noise_run: int = 0, session: int | None = None, session_time_s: float | None = None
    ) -> None: ...
    def zeroing_wrenches(self, n: int) -> np.ndarray: ...
    def outcome(self) -> dict: ...


@dataclass
class StepState:
    """What the follower reports after one control step (the wire's follower_state fields)."""

    step: int
    q: np.ndarray
    position: np.ndarray
    rotvec: np.ndarray
    wrench: np.ndarray  # on the tool, moment about the TCP, base axes
    ref_position: np.ndarray
    ref_rotvec: np.ndarray
    status: str


def controller_for(
    arm: ArmBackend,
    limits: SafetyLimits | None = None,
    now_s: float = 0.0,
    rate_hz: float = CONTROL_RATE_HZ,
    gains: FdccGains | None = None,
) -> FollowerController:
    """The one way every path (the follower actor, in-process playback, the policy evaluation, the
    benchmarks) builds the control tick of an arm: with the settings its backend gives
    (`ArmBackend.controller_settings`: a simulated arm's come from its rig profile)."""
    s = arm.controller_settings(gains, rate_hz)
    return FollowerController(
        arm,
        s.tcp_offset,
        limits or SafetyLimits(),
        now_s,
        gains=s.gains,
        rate_hz=rate_hz,
        wrench_filter=s.wrench_filter,
        zero_each_session=s.zero_each_session,
    )


class FollowerController:
    def __init__(
        self,
        arm: ArmBackend,
        tcp_offset: pin.SE3,
        limits: SafetyLimits,
        now_s: float,
        gains: FdccGains | None = None,
        rate_hz: float = CONTROL_RATE_HZ,
        wrench_filter: WrenchFilter | OmronFtFilter | None = None,
        zero_each_session: bool = False,
    ) -> None:
        """`wrench_filter`: the F/T filter before FDCC (default: the 10 Hz Butterworth, restarted at
        each scene reset; an `OmronFtFilter` runs on through resets, like OMRON's node).
        `zero_each_session`: at the start of each sensor session the filtered wrench is zeroed as
        OMRON's `zero_ftsensor` does it: the offset is one filtered sample of the arm at rest,
        noise included (otherwise the simulated arm's noise-free tare is the only zeroing)."""
        self.arm = arm
        self.kin = Kinematics(tcp_offset)
        self.fdcc = Fdcc(tcp_offset, gains=gains)
        self.filter = wrench_filter if wrench_filter is not None else WrenchFilter(rate_hz=rate_hz)
        self.zero_each_session = zero_each_session
        self.ft_offset = np.zeros(6)  # subtracted from the filtered wrench (the zeroing)
        if zero_each_session and getattr(arm, "session", None) is not None:
            self._zero(arm)  # a simulated arm at rest in its first session: its zeroing
        self.to_tcp = WrenchAtTcp(tcp_offset)
        self.limits = limits
        self.dt = 1.0 / rate_hz
        self.steps_per_tick = steps_per_tick(rate_hz)
        q = arm.q()
        self.fdcc.reset(q)
        pose = self.kin.fk(q)
        self.gate = ReferenceGate(limits, pose.translation, pose.rotation, now_s)
        self._wrench_base: np.ndarray | None = np.zeros(6)
        self._filtered = np.zeros(6)
        self._pose: pin.SE3 | None = pose
        self._pose_h = pose.homogeneous
        self.q = q
        self.just_stopped = False
        # A fault the arm's controller reported (a STOPPED_STATUS: a real arm's protective stop,
        # emergency stop, stopped program, lost connection): latched until `clear_fault`.
        self.fault: str | None = None
        self.q_cmd = q  # the last joint command
        self.step_index = 0  # the next control step's index (lockstep: the producer's tick x 10 + i)
        # The watchdog hold in progress: (its equilibrium position, rotation, where the tool was, the trim).
        self._hold: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._hold_cmd = np.zeros(3)  # the gate's target the hold set last (anything else ends the hold)

    @property
    def status(self) -> str:
        if self.fault is not None:
            return self.fault
        if self.gate.stopped:
            return "protective_stop"
        return "holding" if self.gate.stale else "ok"

    def arm_fault(self, fault: str) -> None:
        """The arm's controller reports `fault` (one of STOPPED_STATUS): the controller has stopped
        the arm (or cannot be reached), so nothing is commanded and references are refused until
        `clear_fault`. A fault no graver than the one already held changes nothing (a protective
        stop that also stops the program stays a protective stop); a graver one names the stop
        (an emergency stop seen after the program stopped is an emergency stop)."""
        if fault not in STOPPED_STATUS:
            raise ValueError(f"arm_fault: {fault!r} is not one of {sorted(STOPPED_STATUS)}")
        if self.fault is not None:
            if FAULT_GRAVITY[fault] > FAULT_GRAVITY[self.fault]:
                self.fault = fault  # already stopped and holding: only the name changes
            return
        self.fault = fault
        self.q = self.arm.q()
        self.pose = self.kin.fk(self.q)
        self.gate.protective_stop(self.pose.translation, self.pose.rotation)
        self.fdcc.reset(self.q)

    def clear_fault(self, now_s: float) -> None:
        """The controller's fault is gone: hold where the arm is now (it may have been moved while
        stopped: a fresh FDCC state and target there, never the old ones) and accept a new stream."""
        self.fault = None
        self.q = self.arm.q()
        self.pose = self.kin.fk(self.q)
        self.reset_stop(now_s)

    def offer(self, position: np.ndarray, rotation: np.ndarray, now_s: float) -> str | None:
        return self.gate.offer(position, rotation, now_s)

    def _trim_hold(self) -> None:
        """The hold keeps the tool where it was when the hold began. The equilibrium holds the force
        the tool felt then, but a sliding tool's friction is gone once it stops (a soft contact
        creeps until no tangential force is left) and the sensor's noise is in it: what that misses
        shows as drift of the measured pose, put back into the held reference (proportional and
        integral on position: the tool's own FK, nothing of the scene). Whatever else commands the
        gate since (a scene reset, a move to the start pose) ends the hold: its target is not ours."""
        p_eq, r_eq, x0, trim = self._hold
        if not (np.array_equal(self.gate.cmd_p, self._hold_cmd) and np.array_equal(self.gate.cmd_r, r_eq)):
            self._hold = None
            return
        err = x0 - self._pose_h[:3, 3]
        trim += HOLD_TRIM_INTEGRAL_PER_S * self.dt * err
        n = math.sqrt(trim @ trim)
        if n > HOLD_TRIM_MAX_M:
            trim *= HOLD_TRIM_MAX_M / n
        correction = trim + HOLD_TRIM_PROPORTIONAL * err
        n = math.sqrt(correction @ correction)
        if n > HOLD_TRIM_MAX_M:
            correction *= HOLD_TRIM_MAX_M / n
        self._hold_cmd = p_eq + correction
        self.gate.retarget(self._hold_cmd, r_eq)

    def reset_stop(self, now_s: float) -> None:
        self._hold = None
        self.fdcc.reset(self.q)
        self.gate.reset(self.pose.translation, self.pose.rotation, now_s)

    def reset_scene(
        self,
        pose: pin.SE3,
        noise_run: int,
        now_s: float,
        session: int | None = None,
        session_time_s: float | None = None,
        settle: bool = True,
    ) -> None:
        """Sim: a fresh scene with the arm settled at the TCP `pose` (inside the workspace box,
        reachable), this F/T noise realisation, in sensor session `session` (None: the current
        one) at `session_time_s` since its zeroing (None: the arm's own clock); the controller
        restarted there. Refused during a protective stop. IK starts from a
        fixed seed, not the current joints: the same request gives the same arm whatever the
        follower did before (or whether it was restarted). `settle=False` leaves the arm set at
        the pose, out of equilibrium by the sitting's offset (`hasten study sittings` measures it)."""
        if self.gate.stopped:
            raise ValueError("reset_scene: a protective stop is active; clear it first with @rpc/reset")
        q = self.scene_pose_joints(pose)
        arm: SimBackend = self.arm  # type: ignore[assignment]
        arm.reset(q, noise_run=noise_run, session=session, session_time_s=session_time_s)
        if not isinstance(self.filter, OmronFtFilter):
            self.filter.reset()
        if self.zero_each_session:
            self._zero(arm)  # the session's zeroing offset (the same for every reset in it)
        elif isinstance(self.filter, OmronFtFilter):
            for _ in range(ZEROING_SAMPLES):  # the node runs on through the move back, the arm at rest
                self.filter(arm.wrench())
        self.q = arm.q()
        self.fdcc.reset(self.q)
        self.pose = self.kin.fk(self.q)
        self.wrench_base = np.zeros(6)
        self._hold = None  # a hold of the scene before: not this one's
        self.gate.reset(self.pose.translation, self.pose.rotation, now_s)
        if settle:
            self._settle_at(pose, now_s)

    def _settle_at(self, pose: pin.SE3, now_s: float) -> None:
        """A simulated reset ends where a real one does: a real arm's is a move under FDCC that ends
        by `MoveTo`'s rule (the compliance equilibrium at the pose, held MOVE_SETTLE_S), with the
        sensor's error of the sitting acting all the way, so its tool starts a playback near rest at
        the sitting's offset. Set at the pose, the simulated tool would start out of equilibrium by
        that offset (1 N: 3.3 mm) and relax over the playback's first few hundred milliseconds, a
        transient the rig does not have. So: held at the pose until settled by the same rule. Its
        steps are the reset's, not the playback's (the step count and the gate start at `now_s`), on
        a clock of their own from 0, so that the same reset settles in the same steps at any tick.
        A sensor so noisy that its equilibrium never holds still for the rule (3 N a sample: ~2 mm
        of jitter after the filter) is held the move's whole time allowance, then the playback starts."""
        first_step_index = self.step_index
        MoveTo(self, pose, 0.0, 0.0).run(0.0, watchdog=False)  # settled, or held its whole allowance
        self.step_index = first_step_index
        self._hold = None
        self.gate.reset(np.array(pose.translation, float), np.array(pose.rotation, float), now_s)

    def scene_pose_joints(self, pose: pin.SE3) -> np.ndarray:
        """The joints of a scene reset's TCP `pose`, or ValueError naming why not: outside the
        workspace box, or out of reach (IK from a fixed seed, so the same pose gives the same joints)."""
        lim = self.limits
        p = pose.translation
        if np.any(p < lim.workspace_min) or np.any(p > lim.workspace_max):
            raise ValueError(
                f"reset_scene: position {np.round(p, 4).tolist()} is outside the workspace box "
                f"{list(lim.workspace_min)}..{list(lim.workspace_max)}"
            )
        q = self.kin.ik(pose, HOME_Q)
        if np.linalg.norm(self.kin.fk(q).translation - p) > IK_TOLERANCE_M:
            raise ValueError(f"reset_scene: the arm cannot reach {np.round(p, 4).tolist()}")
        return q

    # The pose and the published wrench are built when asked for (the states, the stop), not at
    # every 500 Hz step: SE3 and the 6x6 wrench transform cost ~5 us a step in Python.
    @property
    def pose(self) -> pin.SE3:
        if self._pose is None:
            h = self._pose_h
            self._pose = pin.SE3(h[:3, :3], h[:3, 3])
        return self._pose

    @pose.setter
    def pose(self, value: pin.SE3) -> None:
        self._pose = value
        self._pose_h = value.homogeneous

    @property
    def wrench_base(self) -> np.ndarray:
        """The filtered wrench on the tool, moment about the TCP, base axes (after the last step)."""
        if self._wrench_base is None:
            self._wrench_base = self.to_tcp.base(self._filtered, self._pose_h[:3, :3])
        return self._wrench_base

    @wrench_base.setter
    def wrench_base(self, value: np.ndarray) -> None:
        self._wrench_base = value

    def _zero(self, arm: SimBackend) -> None:
        """OMRON's zero_ftsensor at the session's start: the filter fed readings of the arm at rest,
        then one filtered sample becomes the offset (its noise included). The readings are the
        session's (`zeroing_wrenches`), so every reset in a session restores the same offset and
        filter state: the run does not depend on the follower's history."""
        for w in arm.zeroing_wrenches(ZEROING_SAMPLES):
            filtered = self.filter(w)
        self.ft_offset = np.array(filtered)

    def step(self, now_s: float, watchdog: bool = True) -> None:
        arm = self.arm
        if self.fault is not None:
            # The arm's controller holds the arm (or is unreachable): read what it reports, command nothing.
            self.q = arm.q()
            self.pose = self.kin.fk(self.q)
            self.step_index += 1
            return
        q = arm.q()
        w = self.filter(arm.wrench()) - self.ft_offset
        self.q = q
        self.just_stopped = False
        if not self.gate.stopped and w[:3] @ w[:3] > self.limits.force_limit_n**2:
            self.pose = self.kin.fk(q)
            self.gate.protective_stop(self.pose.translation, self.pose.rotation)
            self.fdcc.reset(q)  # drop the virtual velocity: no jump on release
            self.just_stopped = True
        if self.gate.stopped:
            self.pose = self.kin.fk(q)
            self.q_cmd = self.fdcc.state.q  # brake: hold the joints where the stop caught them
        else:
            was_stale = self.gate.stale
            if not was_stale:
                self._hold = None
            elif self._hold is not None:
                self._trim_hold()
            p_ref, r_ref = self.gate.target(now_s, self.dt, watchdog)
            if self.gate.stale and not was_stale:
                # Watchdog hold: keep the tool where it *is*. The gated target leads a moving arm by its
                # tracking lag (cm at speed), so holding it would finish the motion with nobody
                # commanding it; holding the measured pose would let a pressed tool spring off the
                # surface (FDCC presses by F/K). So: the compliance equilibrium at the tool's pose
                # (`equilibrium`). The kept virtual velocity must not carry on.
                self.fdcc.reset(q)
                if self.limits.watchdog_hold == "in_place":
                    p_hold, r_hold = self.equilibrium(q, w)
                    self.gate.retarget(p_hold, r_hold)  # the tracked target glides there, speed-limited
                    self._hold = (p_hold, r_hold, self.kin.fk(q).translation.copy(), np.zeros(3))
                    self._hold_cmd = self.gate.cmd_p
                    p_ref, r_ref = self.gate.target(now_s, self.dt, watchdog)
            self.q_cmd = self.fdcc.step(q, p_ref, r_ref, w)
            self._pose_h = self.fdcc.measured_pose  # FDCC's own FK of q: no second FK in the 500 Hz path
            self._pose = None
        arm.command(self.q_cmd)
        self._filtered = w
        self._wrench_base = None
        arm.step()
        self.step_index += 1

    def equilibrium(self, q: np.ndarray, w_sensor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where to hold so that the tool stays at FK(q) under `w_sensor`, this step's filtered
        reading. FDCC rests where K (x_ref - x) + F = 0, so x_ref = x - R K^-1 R^T F (F, tau in base
        axes; K diagonal in the compliance frame = TCP axes, as FDCC's spring), likewise for the
        rotation. All of F is held, whatever its direction (a contact's normal force however the
        surface is tilted, the sensor's offset: FDCC already sits at x = x_ref + K^-1 F under it), at
        most HOLD_FORCE_MAX_N (a harder push is yielded to, not held against). What changes once the
        tool stops (kinetic friction) is the trim's to correct (`_trim_hold`)."""
        here = self.kin.fk(q)
        rot = here.rotation
        w = self.to_tcp.base(w_sensor, rot)
        f = w[:3]
        magnitude = math.sqrt(f @ f)
        if magnitude > HOLD_FORCE_MAX_N:
            f = f * (HOLD_FORCE_MAX_N / magnitude)
        k = np.maximum(np.asarray(self.fdcc.gains.stiffness, float), 1e-9)
        p = here.translation - rot @ ((rot.T @ f) / k[:3])
        r = pin.exp3(-(rot @ ((rot.T @ w[3:]) / k[3:]))) @ rot
        return p, r

    def run_tick(
        self, tick: int, position: np.ndarray, rotation: np.ndarray, on_step: Callable[[], None] | None = None
    ) -> str | None:
        """Lockstep: the reference of tick `tick` offered at the tick's first step, then the tick's
        control steps (simulated time = the producer's, so a restarted follower keeps the clock).
        A refused reference is reported and the tick still passes, holding the last target.
        `on_step` runs after each step (the actor publishes there)."""
        self.step_index = first_step(tick)
        reason = self.offer(position, rotation, self.step_index * self.dt)
        for _ in range(self.steps_per_tick):
            self.step(self.step_index * self.dt, watchdog=False)
            if on_step is not None:
                on_step()
        return reason

    def state(self) -> StepState:
        """The state after the last step."""
        return StepState(
            step=self.step_index - 1,
            q=self.q,
            position=self.pose.translation,
            rotvec=pin.log3(self.pose.rotation),
            wrench=self.wrench_base,
            ref_position=self.gate.target_p,
            ref_rotvec=pin.log3(self.gate.target_r),
            status=self.status,
        )


class StepLog:
    """A tick's control steps as `FollowerController.state()` gives each, gathered for a lockstep
    block: `capture()` after each step keeps the step's own arrays (about a microsecond; asking for
    `state()` ten times a tick cost ~100 us, a quarter of the tick), `columns()` converts them once
    per tick with the same arithmetic, so every row equals `state()` of its step to the bit."""

    def __init__(self, controller: FollowerController) -> None:
        self.controller = controller
        self.rows: list[tuple] = []

    def clear(self) -> None:
        self.rows.clear()

    def capture(self) -> None:
        c = self.controller
        # the arrays a step leaves are its own (each step makes new ones); q is copied as the arm may reuse it
        self.rows.append((c.step_index - 1, c.q.copy(), c._pose_h, c._filtered, c.gate.target_p, c.gate.target_r, c.status))

    def columns(self) -> dict[str, list]:
        """The steps as columns: first_step, q, position, rotvec, wrench, ref_position, ref_rotvec, status."""
        steps, q, pose_h, filtered, target_p, target_r, status = zip(*self.rows, strict=True)
        h = np.array(pose_h)
        rot = h[:, :3, :3]
        s = self.controller.to_tcp.sensor_to_tcp
        w = (s[None] @ np.array(filtered)[:, :, None])[..., 0]  # per row: WrenchAtTcp.base's arithmetic
        wrench = np.concatenate(((rot @ w[:, :3, None])[..., 0], (rot @ w[:, 3:, None])[..., 0]), axis=1)
        return {
            "first_step": steps[0],
            "q": np.array(q).tolist(),
            "position": h[:, :3, 3].tolist(),
            "rotvec": [pin.log3(r).tolist() for r in rot],
            "wrench": wrench.tolist(),
            "ref_position": np.array(target_p).tolist(),
            "ref_rotvec": [pin.log3(r).tolist() for r in target_r],
            "status": list(status),
        }


@dataclass
class Execution:
    measured: PoseTrajectory  # TCP pose per reference sample (up to a protective stop)
    forces: np.ndarray  # (T, 3) filtered F/T force per reference sample, base axes, N
    peak_force_n: float  # max force norm over the end-of-tick states
    protective_stop: bool
    stop_index: int | None  # reference sample at which the protective stop fired
    outcome: dict | None = None  # the task's result after the run (SimArm.outcome)

    @staticmethod
    def from_tick_states(states: list, rate_hz: float, outcome: dict | None = None) -> Execution:
        """From the end-of-tick states of a playback (StepState or wire FollowerState: the same
        fields), the last one being the protective stop's if one fired. The one place where what
        the follower reports becomes a measured trajectory, in-process and through the actors."""
        n = len(states)
        meas_p = np.array([s.position for s in states], float).reshape(n, 3)
        meas_r = np.array([pin.exp3(np.asarray(s.rotvec, float)) for s in states]).reshape(n, 3, 3)
        forces = np.array([s.wrench[:3] for s in states], float).reshape(n, 3)
        stop = n > 0 and states[-1].status in STOPPED_STATUS
        peak = float(np.linalg.norm(forces, axis=1).max()) if n else 0.0
        return Execution(PoseTrajectory(meas_p, meas_r, rate_hz), forces, peak, stop, n - 1 if stop else None, outcome)


def wire_rotation(rotation: np.ndarray) -> np.ndarray:
    """A rotation as it arrives over the wire (sent as a rotation vector): exp3(log3(R))."""
    return pin.exp3(pin.log3(rotation))


def start_playback(
    controller: FollowerController,
    reference: PoseTrajectory,
    first_tick: int = 0,
    session: int | None = None,
    session_time_s: float | None = None,
    replay: int = 0,
) -> None:
    """The scene reset a playback starts with (the scheduler's `reset_scene` RPC): the arm at the
    reference's first pose, its noise realisation (`replay` > 0: a fresh one, `PoseTrajectory.noise_run`),
    sensor session `session` (None: the current); a protective stop left by a last run cleared."""
    first = reference.pose(0)
    now = first_step(first_tick) * controller.dt
    if controller.gate.stopped:
        controller.reset_stop(now)
    pose = pin.SE3(wire_rotation(first.rotation), first.translation)
    controller.reset_scene(pose, reference.noise_run(replay), now, session=session, session_time_s=session_time_s)
    controller.step_index = first_step(first_tick)


def execute(
    controller: FollowerController,
    reference: PoseTrajectory,
    start: bool = True,
    first_tick: int = 0,
    session: int | None = None,
    session_time_s: float | None = None,
) -> Execution:
    """Play `reference` in lockstep through the control tick, as the scheduler plays it through the
    actors: a scene reset at its first pose with its noise realisation and sensor session (clearing
    a protective stop first), then one tick per sample, measured from the end-of-tick states. Poses
    travel as on the wire (rotation vectors), so the two give the same trajectory. `start=False`
    continues from where the arm is, ticks following the last one."""
    if start:
        start_playback(controller, reference, first_tick, session, session_time_s)
    tick = -(-controller.step_index // controller.steps_per_tick)  # the tick after the last one run
    states = []
    for k in range(len(reference)):
        controller.run_tick(tick + k, reference.positions[k], wire_rotation(reference.rotations[k]))
        s = controller.state()
        states.append(s)
        if s.status in STOPPED_STATUS:
            break
    outcome = controller.arm.outcome() if hasattr(controller.arm, "outcome") else None
    return Execution.from_tick_states(states, reference.rate_hz, outcome)


MOVE_TOLERANCE_M = 0.002  # a real arm's scene reset: at the start pose when the measured TCP is this close
MOVE_TOLERANCE_RAD = 0.02
MOVE_VIA_TOLERANCE_M = 0.005  # ...and past a waypoint on the way (lifted, over the start) this close
MOVE_SETTLE_S = 0.2  # ...and at the last one for this long
# Time allowed beyond the path at the approach speed: FDCC trails its target by ~30 mm at 0.1 m/s
# (0.3 s), caught up at each waypoint, then the settling.
MOVE_SLACK_S = 1.0 + MOVE_SETTLE_S
MOVE_SLACK_PER_WAYPOINT_S = 1.0


class MoveTo:
    """A real arm's scene reset: the tool lifted `lift_m` straight up, carried over the target pose,
    lowered onto it, at the approach speed (ReferenceGate's), then held there until settled. A
    simulated scene is reset by setting the arm there; a real one has to move, and must not drag
    the tool across the surface it was pressing. Driven by the control loop: `advance()` after
    each `FollowerController.step()`; no stream is accepted meanwhile (the caller refuses them)."""

    def __init__(self, controller: FollowerController, pose: pin.SE3, lift_m: float, now_s: float) -> None:
        c = controller
        lim = c.limits
        here = c.pose
        up = np.array([0.0, 0.0, lift_m])
        goal = (np.array(pose.translation, float), np.array(pose.rotation, float))
        if lift_m > 0:
            self.waypoints = [(here.translation + up, here.rotation), (goal[0] + up, goal[1]), goal]
        else:
            self.waypoints = [goal]
        path, turn, last = 0.0, float(np.linalg.norm(pin.log3(goal[1] @ here.rotation.T))), here.translation
        for p, _ in self.waypoints:
            path += float(np.linalg.norm(p - last))
            last = p
        self.duration_s = (
            path / lim.approach_speed_m_s
            + turn / lim.approach_speed_rad_s
            + MOVE_SLACK_S
            + MOVE_SLACK_PER_WAYPOINT_S * len(self.waypoints)
        )
        self.controller = c
        self.deadline_s = now_s + self.duration_s
        self.index = 0
        self.settled_since: float | None = None
        c.gate.reset(c.gate.target_p, c.gate.target_r, now_s)  # hold the tracked target: no jump
        self._aim()

    def _aim(self) -> None:
        gate = self.controller.gate
        gate.retarget(*self.waypoints[self.index])
        gate.approaching = True  # at the approach speed, whatever the gate did before

    def advance(self, now_s: float) -> bool:
        """True once the arm has settled at the target pose; raises if it did not in time."""
        c = self.controller
        if c.status in STOPPED_STATUS:
            raise RuntimeError(f"the move to the start pose was stopped: {c.status}")
        p, r = self.waypoints[self.index]
        # Judged where FDCC rests the tool under what the sensor reads, not on the tool's pose: a
        # sensor's error b (every sitting has one) rests the tool at K^-1 b from the target (1 N:
        # 3.3 mm), which the move must neither chase nor wait for (it timed out on a 1 N bias).
        p_rest, r_rest = c.equilibrium(c.q, c._filtered)
        last = self.index == len(self.waypoints) - 1
        near = (
            np.linalg.norm(p_rest - p) < (MOVE_TOLERANCE_M if last else MOVE_VIA_TOLERANCE_M)
            and np.linalg.norm(pin.log3(r @ r_rest.T)) < MOVE_TOLERANCE_RAD
            and not c.gate.approaching
        )
        if near and not last:
            self.index += 1
            self._aim()
        elif near:
            if self.settled_since is None:
                self.settled_since = now_s
            if now_s - self.settled_since >= MOVE_SETTLE_S:
                return True
        else:
            self.settled_since = None
        if now_s > self.deadline_s:
            err = np.linalg.norm(p_rest - p) * 1000
            raise TimeoutError(
                f"the arm did not reach waypoint {self.index + 1} of {len(self.waypoints)} within"
                f" {self.duration_s:.1f} s ({err:.1f} mm off)"
            )
        return False

    def run(self, start_s: float, watchdog: bool = True) -> bool:
        """Step the controller from `start_s` until the move has settled (True) or its time allowance
        ran out (False): an in-process reset (the simulator's, a study's), which no control loop drives."""
        c, k = self.controller, 0
        while True:
            c.step(start_s + k * c.dt, watchdog=watchdog)
            k += 1
            try:
                if self.advance(start_s + k * c.dt):
                    return True
            except TimeoutError:
                return False
