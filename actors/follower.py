"""The follower actor: the control tick of core/follower.py on an arm, over Zenoh.

Clock modes (DESIGN.md §3):
- realtime: its own 500 Hz loop on the wall clock (core/timing.CycleTimer); each step takes the
  commands validated since the last one (in order, each through the gate); a stale stream
  (> watchdog) makes it hold. States go to a bounded writer thread: a slow subscriber (a stopped
  recorder) costs dropped states (counted; a gap in `seq`), never a late control step. Camera
  frames of the simulated scene are rendered on their own thread from a snapshot.
- lockstep (sim only): for the command of tick k it runs `FollowerController.run_tick` (10 control
  steps of 2 ms, t_ns = step x 2 ms) and publishes the tick's states as one follower_steps message,
  lossless; the producer sends tick k+1 after it. Only a valid command for the expected tick (the
  one after the last stepped, or the `tick` a scene reset named) advances the simulation: anything
  else is rejected and changes nothing.

Commands are decoded and validated off the control thread (core/inbox.py); every RPC (`reset`,
`reset_scene`, `outcome`) is run by the control loop between steps, its caller waiting.
"""

from __future__ import annotations

import os
import queue
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from actors.runtime import Actor
from core.config import FollowerParams
from core.follower import FAULT_GRAVITY, MoveTo, controller_for
from core.messages import (
    CameraFrame,
    FollowerState,
    FollowerSteps,
    Header,
    LeaderJoints,
    PoseCommand,
    ResetSceneRequest,
    decode_empty_request,
    decode_reset_scene,
    encode,
)
from core.safety import StreamOrder
from core.sim.env import SimArm
from core.timing import CycleTimer, first_step, step_t_ns

REQUEST_WAIT_S = 10.0  # how long an RPC waits for the control loop to take it
# Realtime: within a live stream a command's tick is 1..25 ticks (up to 0.5 s) after the last
# accepted one. A tick further ahead is not this stream (a second producer, a forgery): refused.
MAX_TICK_ADVANCE = 25
STATE_QUEUE = 250  # realtime: 0.5 s of states may wait for a slow subscriber before any is dropped
CLOSED_GRACE_S = 0.2  # a real arm's closed connection: `disconnected` states go out this long before the exit
MOVE_WAIT_MAX_S = 12.0  # a real arm's scene reset must be done within this (the caller's RPC waits 15 s)


class ControllerLost(RuntimeError):
    """The arm's controller is lost (its connection closed, or no data for `reconnect_s`): the actor
    exits non-zero and its restart policy decides (a restarted follower connects afresh, or fails to start)."""


class CameraThread:
    """Realtime sim: renders the scene camera off the control thread. The control loop hands it a
    snapshot of the simulation state; one that arrives while a frame is still being rendered is
    skipped (counted): a frame takes ~16 ms here, eight control periods."""

    def __init__(self, arm: SimArm, params: FollowerParams, publish: Callable[[np.ndarray, Header], None]) -> None:
        self.arm, self.params, self.publish = arm, params, publish
        self.skipped = 0
        self._snap = arm.snapshot()
        self._pending: Header | None = None
        self._ready = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="camera", daemon=True)
        self._thread.start()

    def request(self, header: Header) -> None:
        with self._ready:
            if self._pending is not None:
                self.skipped += 1
                return
            self.arm.snapshot(self._snap)
            self._pending = header
            self._ready.notify()

    def _run(self) -> None:
        p = self.params
        while True:
            with self._ready:
                while self._pending is None and not self._stop:
                    self._ready.wait()
                if self._stop:
                    return
                header = self._pending
            img = self.arm.render(p.camera, size=(p.camera_width, p.camera_height), data=self._snap)
            with self._ready:
                self._pending = None
            self.publish(img, header)

    def close(self) -> None:
        with self._ready:
            self._stop = True
            self._ready.notify()
        self._thread.join(2.0)


class FollowerActor(Actor):
    kind = "follower"
    announce_when_ready = True  # the command key and the RPCs exist before anyone sees it alive

    def run(self) -> int:
        params: FollowerParams = self.config.actors[self.name].params
        rig = self.config.rig
        if params.backend == "sim":
            from actors.backends.sim import open_sim_arm

            arm = open_sim_arm(rig)
            self.log("plant", profile=arm.profile.name, parameters=arm.plant_parameters())
            self._sim = arm
        else:
            from actors.backends.ur_rtde import UrRtdeArm

            arm = UrRtdeArm(params.robot_ip, rate_hz=params.rate_hz, tcp_z_m=params.tcp_z_m)
            self._sim = None
        self.real = self._sim is None
        self._move: MoveTo | None = None  # a real arm's scene reset in progress
        self._move_done: threading.Event | None = None
        self._move_error: list[Exception] = []
        self._lost_since: float | None = None
        self.params = params
        self.arm = arm
        self.lockstep = rig.clock == "lockstep"
        self.controller = controller_for(arm, params.safety, 0.0 if self.lockstep else time.monotonic(), rate_hz=params.rate_hz)
        self.ref_tick = 0
        # Lockstep: the tick whose command may advance the simulation next (a fresh follower: 0).
        self.expected_tick: int | None = 0 if self.lockstep else None
        self.order = StreamOrder(MAX_TICK_ADVANCE)  # realtime: the live stream's ticks
        self.seq = 0
        self.cam_seq = 0
        self.source_key = self.keys.leader_joints if params.source == "leader" else self.keys.follower_cmd_pose
        self.command_type = LeaderJoints if params.source == "leader" else PoseCommand
        self.commands = self.inbox(self.source_key, self.command_type, capacity=64, admit=self._tick_problem)
        if self.lockstep:
            self.state_pub = self.publisher(self.keys.follower_state, recorded=True)  # lossless, in step
        else:
            self.state_writer = self.writer(self.keys.follower_state, capacity=STATE_QUEUE)
        self.camera_pub = self.publisher(self.keys.follower_camera(params.camera), realtime=False)
        self.camera_every = int(round(params.rate_hz / params.camera_rate_hz)) if params.camera_rate_hz > 0 else 0
        self.camera = None
        if self.camera_every and self._sim is not None and not self.lockstep:
            self.camera = CameraThread(self._sim, params, self._publish_frame)
        self._requests: queue.Queue = queue.Queue()
        self.serve("reset", self._rpc_reset)
        self.serve("reset_scene", self._rpc_reset_scene)
        self.serve("outcome", self._rpc_outcome)
        self.announce()
        self.log("ready", source=self.source_key, clock=rig.clock, backend=params.backend)
        try:
            if self.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        finally:
            if self.camera is not None:
                self.camera.close()
            if hasattr(arm, "close"):
                arm.close()
        return 0

    # --- time -------------------------------------------------------------------------------------
    def _now(self) -> float:
        """Controller time in seconds: simulated in lockstep, monotonic wall clock in realtime."""
        if self.lockstep:
            return self.controller.step_index * self.controller.dt
        return time.monotonic()

    # --- RPCs (served on the RPC thread; run by the control thread between steps) ----------------
    def _on_control_thread(self, fn: Callable[[], Any]) -> Any:
        done, result = threading.Event(), []
        self._requests.put((fn, done, result))
        self.commands.wake()  # a lockstep loop waiting for a command
        if not done.wait(REQUEST_WAIT_S):
            raise TimeoutError("the control loop did not take the request")
        if isinstance(result[0], Exception):
            raise result[0]
        return result[0]

    def _serve_requests(self) -> None:
        while True:
            try:
                fn, done, result = self._requests.get_nowait()
            except queue.Empty:
                return
            try:
                result.append(fn())
            except Exception as exc:  # reported to the caller; the loop goes on
                result.append(exc if isinstance(exc, ValueError) else ValueError(f"{exc.__class__.__name__}: {exc}"))
            done.set()

    def _rpc_reset(self, payload: bytes | None) -> dict:
        """Clear a protective stop: hold the current pose, accept references again. Without a stop
        it changes nothing (a stray or forged reset must not restart the controller mid-run)."""
        decode_empty_request("reset", payload)
        cleared = [False]
        self._on_control_thread(lambda: self._reset_stop(cleared))
        return {"cleared": cleared[0]}

    def _reset_stop(self, cleared: list[bool]) -> None:
        c = self.controller
        if not c.gate.stopped:
            return
        if c.fault is not None:
            # A fault of the arm's controller clears only once the controller has cleared it (the
            # pendant: unlock the protective stop, release the e-stop); its program then runs again.
            now_fault = self.arm.fault()
            if now_fault == "script_stopped":
                self.arm.restart_script()  # raises with the reason
                now_fault = self.arm.fault()
            if now_fault is not None:
                raise ValueError(f"reset: the robot controller still reports {now_fault} (clear it on the teach pendant first)")
            self.log("fault_cleared", fault=c.fault)
            c.clear_fault(self._now())
        else:
            c.reset_stop(self._now())
        cleared[0] = True
        self.order.reset()
        self.log("reset")

    def _rpc_reset_scene(self, payload: bytes | None) -> dict:
        """Sim only: fresh ink / peg back, the arm settled at the given TCP pose (inside the workspace
        box), the F/T noise realisation, the next tick. Refused during a protective stop."""
        req = decode_reset_scene(payload)
        pose = pin.SE3(pin.exp3(np.array(req.rotvec)), np.array(req.position))
        if self.real:
            return self._move_to_start(pose)
        self._on_control_thread(lambda: self._reset_scene(pose, req))
        return {}

    def _move_to_start(self, pose: pin.SE3) -> dict:
        """A real arm's scene reset: it moves there (core/follower.MoveTo) and the reply waits until
        it has settled. The scene itself (ink, the peg) is the lab's to reset; the noise
        realisation and sensor session of the request mean nothing to a real sensor."""
        done = threading.Event()
        self._on_control_thread(lambda: self._start_move(pose, done))
        if not done.wait(MOVE_WAIT_MAX_S + 1.0):
            raise TimeoutError("reset_scene: the move to the start pose did not finish")
        if self._move_error:
            raise ValueError(f"reset_scene: {self._move_error[0]}")
        self.log("moved_to_start", position=np.round(pose.translation, 4).tolist())
        return {}

    def _start_move(self, pose: pin.SE3, done: threading.Event) -> None:
        c = self.controller
        c.scene_pose_joints(pose)  # inside the box and reachable, or the reason why not
        if c.gate.stopped:
            raise ValueError(f"reset_scene: the follower is stopped ({c.status}); clear it first with @rpc/reset")
        move = MoveTo(c, pose, self.params.reset_lift_m, self._now())
        if move.duration_s > MOVE_WAIT_MAX_S:
            raise ValueError(
                f"reset_scene: the start pose is {move.duration_s:.1f} s away at the approach speed"
                f" (at most {MOVE_WAIT_MAX_S:.0f} s): move the arm nearer first"
            )
        self._move, self._move_done, self._move_error = move, done, []
        self.order.reset()

    def _reset_scene(self, pose: pin.SE3, req: ResetSceneRequest) -> None:
        tick = req.tick
        now = first_step(tick) * self.controller.dt if self.lockstep and tick is not None else self._now()
        self.controller.reset_scene(pose, req.noise_run, now, session=req.session, session_time_s=req.session_time_s)
        if self.lockstep:
            self.expected_tick = tick
        self.order.reset()
        self.log("scene_reset", position=np.round(pose.translation, 4).tolist(), tick=tick)

    def _rpc_outcome(self, payload: bytes | None) -> dict:
        """Sim only: the task's result now (erased fraction, or insertion depth)."""
        decode_empty_request("outcome", payload)
        if self.real:
            raise ValueError("outcome exists only for the sim backend (a real scene's result is the lab's to judge)")
        return self._on_control_thread(self._sim.outcome)

    # --- commands ---------------------------------------------------------------------------------
    def _tick_problem(self, msg: LeaderJoints | PoseCommand) -> str | None:
        """Why a command's tick does not belong to the stream the follower follows, or None.
        Checked when it arrives (so a flood of valid commands for other ticks never takes a queue
        slot from the stream) and again on the control thread, which decides."""
        tick = msg.header.tick
        if self.lockstep:
            expected = self.expected_tick
            if expected is not None and tick != expected:
                return f"tick {tick} is not the expected tick {expected}"
            return None
        return self.order.problem(tick, live=not self.controller.gate.stale)

    def _reference(self, msg: LeaderJoints | PoseCommand) -> tuple[np.ndarray, np.ndarray]:
        """A valid command as a TCP pose (leader joints through the shared kinematics)."""
        if isinstance(msg, LeaderJoints):
            pose = self.controller.kin.fk(np.array(msg.q))
            return pose.translation, pose.rotation
        return np.array(msg.position), pin.exp3(np.array(msg.rotvec))

    # --- states -----------------------------------------------------------------------------------
    def _state(self) -> FollowerState:
        s = self.controller.state()
        return FollowerState(
            step=s.step,
            q=s.q.tolist(),
            position=s.position.tolist(),
            rotvec=s.rotvec.tolist(),
            wrench=s.wrench.tolist(),
            ref_position=s.ref_position.tolist(),
            ref_rotvec=s.ref_rotvec.tolist(),
            status=s.status,
            rejected=self.commands.counts.rejected,
            header=Header(seq=self.seq, t_ns=self._t_ns(s.step), tick=self.ref_tick),
        )

    def _t_ns(self, step: int) -> int:
        return step_t_ns(step) if self.lockstep else time.time_ns()

    def _after_step(self) -> None:
        c = self.controller
        if c.just_stopped:
            self.log("protective_stop", force_n=float(np.linalg.norm(c.wrench_base[:3])))
        step = c.step_index - 1
        # The frame of the tick's last step: it shows the scene the tick's end-of-tick state describes.
        if self.camera_every and self._sim is not None and (step + 1) % self.camera_every == 0:
            header = Header(seq=self.cam_seq, t_ns=self._t_ns(step), tick=self.ref_tick)
            self.cam_seq += 1
            if self.camera is not None:
                self.camera.request(header)
            else:
                p = self.params
                self._publish_frame(self._sim.render(p.camera, size=(p.camera_width, p.camera_height)), header)

    def _publish_frame(self, img: np.ndarray, header: Header) -> None:
        self.camera_pub.put(encode(CameraFrame(width=img.shape[1], height=img.shape[0], rgb=img.tobytes(), header=header)))

    # --- the loops --------------------------------------------------------------------------------
    def _run_lockstep(self) -> None:
        block: list[FollowerState] = []

        def on_step() -> None:
            block.append(self._state())
            self._after_step()

        while not self.stopping.is_set():
            self._serve_requests()
            msg = self.commands.get(timeout=0.1)
            if msg is None:
                continue
            tick = msg.header.tick
            problem = self._tick_problem(msg)
            if problem is not None:
                self.commands.reject(problem)
                continue
            position, rotation = self._reference(msg)
            self.ref_tick, self.expected_tick = tick, tick + 1
            block.clear()
            reason = self.controller.run_tick(tick, position, rotation, on_step=on_step)
            if reason is None:
                self.commands.accept()
            else:
                self.commands.reject(reason)  # the producer's tick still passes, holding the last target
            self.state_pub.put(encode(self._block(block)))
            self.seq += 1

    def _block(self, states: list[FollowerState]) -> FollowerSteps:
        first = states[0]
        return FollowerSteps(
            first_step=first.step,
            q=[s.q for s in states],
            position=[s.position for s in states],
            rotvec=[s.rotvec for s in states],
            wrench=[s.wrench for s in states],
            ref_position=[s.ref_position for s in states],
            ref_rotvec=[s.ref_rotvec for s in states],
            status=[s.status for s in states],
            rejected=self.commands.counts.rejected,
            header=Header(seq=self.seq, t_ns=first.header.t_ns, tick=first.header.tick),
        )

    def _advance_move(self, now: float) -> None:
        try:
            finished = self._move.advance(now)
        except (RuntimeError, TimeoutError) as exc:
            self._move_error.append(exc)
            finished = True
        if finished:
            self._move = None
            self._move_done.set()

    def _watch_controller(self, now: float) -> None:
        """A real arm: what its controller reports, each control step. A fault stops the follower
        at once (nothing commanded, commands refused, status names it). Data that stops on a live
        connection (a stalled controller, a late switch) is waited for `reconnect_s`: back, the
        follower holds where the arm is. A closed connection cannot be opened again in this process
        (`UrRtdeArm.connection_closed`): after CLOSED_GRACE_S of `disconnected` states the actor exits
        non-zero (ControllerLost), and so after `reconnect_s` of silence; its restart policy decides."""
        c, arm = self.controller, self.arm
        fault = arm.fault()
        if fault is not None and (c.fault is None or FAULT_GRAVITY[fault] > FAULT_GRAVITY[c.fault]):
            c.arm_fault(fault)
            self.log(
                "controller_fault",
                fault=fault,
                controller_time_s=round(arm.controller_time(), 4),
                data_age_s=round(arm.data_age_s(), 4),
                step=c.step_index,
            )
        if fault != "disconnected":
            if c.fault == "disconnected" and fault is None:
                # Data again on the same connection (the controller or the link stalled past STALE_DATA_S):
                # hold where the arm is now; a stream starts again with an approach.
                self.log("connection_back", after_s=round(now - (self._lost_since or now), 3))
                c.clear_fault(now)
                self.order.reset()
            self._lost_since = None
            return
        if self._lost_since is None:
            self._lost_since = now
        lost_s = now - self._lost_since
        closed = arm.connection_closed() and lost_s >= CLOSED_GRACE_S
        if not closed and lost_s <= self.params.reconnect_s:
            return
        # Nothing more goes over a link that failed (a servoStop on it can throw ur_rtde into its
        # reconnecting loop): the controller holds the arm at its last target.
        arm.abandoned = True
        if closed:
            raise ControllerLost(
                f"{self.params.robot_ip}: the connection to the robot controller closed; ur_rtde cannot open it"
                " again in this process (its control interface would reconnect in a loop, restarting the"
                " script): the follower exits and its restart policy decides"
            )
        raise ControllerLost(
            f"{self.params.robot_ip}: no data from the robot controller for {lost_s:.1f} s"
            f" (reconnect_s {self.params.reconnect_s:g})"
        )

    def main(self) -> int:
        code = super().main()
        if getattr(getattr(self, "arm", None), "abandoned", False):
            # ur_rtde's threads are still reconnecting (UrRtdeArm.connection_closed): its objects'
            # destructors would join them, maybe forever. The log and the final status are out.
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        return code

    def _run_realtime(self) -> None:
        c = self.controller
        timer = CycleTimer(self.params.rate_hz)
        while not self.stopping.is_set():
            self._serve_requests()
            now = self._now()
            if self.real:
                self._watch_controller(now)
            for msg in self.commands.take_all():
                # Within a live stream ticks go forward by a little; a stale stream (or a reset)
                # ends it and the next command starts a new one, whatever its tick.
                moving = "moving to the start pose (a scene reset)" if self._move is not None else None
                reason = self._tick_problem(msg) or moving or c.offer(*self._reference(msg), now)
                if reason is None:
                    self.commands.accept()
                    self.ref_tick = msg.header.tick
                    self.order.accept(msg.header.tick)
                else:
                    self.commands.reject(reason)
            c.step(now, watchdog=self._move is None)
            if self._move is not None:
                self._advance_move(now)
            self.state_writer.put(self._state())
            self.seq += 1
            self._after_step()
            timer.wait()
        skipped = self.camera.skipped if self.camera is not None else 0
        self.log("loop_done", steps=c.step_index, late_resyncs=timer.resyncs, camera_skipped=skipped)
