"""The follower actor: FDCC at 500 Hz on an arm, state every tick, camera frames, safety.

Clock modes (DESIGN.md §3):
- realtime: its own 500 Hz loop on the wall clock; each step takes the commands validated since the
  last one (in order, each through the gate); a stale stream (> watchdog) makes it hold.
- lockstep (sim only): for the command of tick k it simulates 10 control steps of 2 ms and publishes
  their states (tick k, steps 10k..10k+9, t_ns = step x 2 ms); the producer sends tick k+1 after the
  last. Only a valid command for the expected tick (the one after the last stepped, or the `tick` a
  scene reset named) advances the simulation: anything else is rejected and changes nothing.

Commands are decoded and validated off the control thread (core/inbox.py); the RPCs that change the
controller (`reset`, `reset_scene`) are run by the control loop between steps, their caller waiting.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from actors.runtime import Actor
from core.config import FollowerParams
from core.follower import FollowerController
from core.messages import (
    STEPS_PER_TICK,
    CameraFrame,
    FollowerState,
    Header,
    LeaderJoints,
    PoseCommand,
    decode_empty_request,
    decode_reset_scene,
    encode,
)
from core.robot import HOME_Q, Kinematics
from core.safety import StreamOrder
from core.sim.demos import tool_down_rotation
from core.sim.env import CONTROL_DT, FtNoise, SimArm
from core.sim.scenes import build_scene

START_HEIGHT_M = 0.06  # the arm starts above the task centre, tool down
REQUEST_WAIT_S = 10.0  # how long an RPC waits for the control loop to take it
# Realtime: within a live stream a command's tick is 1..25 ticks (up to 0.5 s) after the last
# accepted one. A tick further ahead is not this stream (a second producer, a forgery): refused.
MAX_TICK_ADVANCE = 25
IK_TOLERANCE_M = 1e-4  # a scene reset whose pose the arm cannot reach is refused


class FollowerActor(Actor):
    kind = "follower"
    announce_when_ready = True  # the command key and the RPCs exist before anyone sees it alive

    def run(self) -> int:
        params: FollowerParams = self.config.actors[self.name].params
        rig = self.config.rig
        if params.backend == "sim":
            scene = build_scene(rig.task, rig.offset)
            arm = SimArm(scene, FtNoise(force_std_n=params.ft_noise_n, torque_std_nm=params.ft_noise_n * 0.05))
            self._sim = arm
            tcp = scene.tcp_offset
            start = pin.SE3(tool_down_rotation(), scene.center + np.array([0.0, 0.0, START_HEIGHT_M]))
            arm.reset(Kinematics(tcp).ik(start, HOME_Q))
        else:
            from actors.backends.ur_rtde import UrRtdeArm, ur_tool_offset

            tcp = ur_tool_offset(params.tcp_z_m)
            arm = UrRtdeArm(params.robot_ip, rate_hz=params.rate_hz)
            self._sim = None
        self.params = params
        self.arm = arm
        self.lockstep = rig.clock == "lockstep"
        self.controller = FollowerController(arm, tcp, params.safety, self._now(0), rate_hz=params.rate_hz)
        self.step_index = 0
        self.ref_tick = 0
        # Lockstep: the tick whose command may advance the simulation next (a fresh follower: 0).
        self.expected_tick: int | None = 0 if self.lockstep else None
        self.order = StreamOrder(MAX_TICK_ADVANCE)  # realtime: the live stream's ticks
        self.seq = 0
        self.cam_seq = 0
        self.source_key = self.keys.leader_joints if params.source == "leader" else self.keys.follower_cmd_pose
        self.command_type = LeaderJoints if params.source == "leader" else PoseCommand
        self.commands = self.inbox(self.source_key, self.command_type, capacity=64, admit=self._tick_problem)
        self.state_pub = self.publisher(self.keys.follower_state, recorded=True)
        self.camera_pub = self.publisher(self.keys.follower_camera(params.camera), realtime=False)
        self._requests: queue.Queue = queue.Queue()
        self.serve("reset", self._rpc_reset)
        self.serve("reset_scene", self._rpc_reset_scene)
        self.serve("outcome", self._rpc_outcome)
        self.camera_every = int(round(params.rate_hz / params.camera_rate_hz)) if params.camera_rate_hz > 0 else 0
        self.announce()
        self.log("ready", source=self.source_key, clock=rig.clock, backend=params.backend)
        try:
            if self.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        finally:
            if hasattr(arm, "close"):
                arm.close()
        return 0

    # --- time -------------------------------------------------------------------------------------
    def _now(self, step: int) -> float:
        """Controller time in seconds: simulated in lockstep, monotonic wall clock in realtime."""
        if self.config.rig.clock == "lockstep":
            return step * CONTROL_DT
        return time.monotonic()

    def _t_ns(self) -> int:
        if self.lockstep:
            return self.step_index * 2_000_000
        return time.time_ns()

    # --- RPCs (served on the RPC thread; what changes the controller runs on the control thread) ---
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
        """Clear a protective stop: hold the current pose, accept references again."""
        decode_empty_request("reset", payload)
        self._on_control_thread(self._reset_stop)
        return {}

    def _reset_stop(self) -> None:
        self.controller.reset_stop(self._now(self.step_index))
        self.order.reset()
        self.log("reset")

    def _rpc_reset_scene(self, payload: bytes | None) -> dict:
        """Sim only: fresh ink / peg back, the arm settled at the given TCP pose (inside the workspace
        box), the F/T noise realisation, the next tick. Refused during a protective stop."""
        if self._sim is None:
            raise ValueError("reset_scene exists only for the sim backend")
        req = decode_reset_scene(payload)
        position = np.array(req.position)
        limits = self.params.safety
        if np.any(position < limits.workspace_min) or np.any(position > limits.workspace_max):
            raise ValueError(
                f"reset_scene: position {np.round(position, 4).tolist()} is outside the workspace box "
                f"{list(limits.workspace_min)}..{list(limits.workspace_max)}"
            )
        pose = pin.SE3(pin.exp3(np.array(req.rotvec)), position)
        self._on_control_thread(lambda: self._reset_scene(pose, req.noise_run, req.tick))
        return {}

    def _reset_scene(self, pose: pin.SE3, noise_run: int, tick: int | None) -> None:
        c = self.controller
        if c.gate.stopped:
            raise ValueError("reset_scene: a protective stop is active; clear it first with @rpc/reset")
        # From a fixed seed, not the current joints: the same request gives the same arm whatever
        # the follower did before (or whether it was restarted).
        q = c.kin.ik(pose, HOME_Q)
        reached = c.kin.fk(q)
        if np.linalg.norm(reached.translation - pose.translation) > IK_TOLERANCE_M:
            raise ValueError(f"reset_scene: the arm cannot reach {np.round(pose.translation, 4).tolist()}")
        self._sim.reset(q, noise_run=noise_run)
        c.filter.reset()
        c.fdcc.reset(self._sim.q())
        c.q = self._sim.q()
        c.pose = c.kin.fk(c.q)
        c.gate.reset(c.pose.translation, c.pose.rotation, self._now(self.step_index))
        if self.lockstep:
            self.expected_tick = tick
        self.order.reset()
        self.log("scene_reset", position=np.round(pose.translation, 4).tolist(), tick=tick)

    def _rpc_outcome(self, payload: bytes | None) -> dict:
        """Sim only: the task's result now (erased fraction, or insertion depth). A read; in lockstep
        the control loop is idle between references."""
        decode_empty_request("outcome", payload)
        if self._sim is None:
            raise ValueError("outcome exists only for the sim backend")
        return self._sim.outcome()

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

    def _offer(self, msg: LeaderJoints | PoseCommand, now_s: float) -> str | None:
        """The gate's verdict on a valid command: None (accepted) or why it is refused."""
        if isinstance(msg, LeaderJoints):
            return self.controller.offer_joints(np.array(msg.q), now_s)
        return self.controller.offer(np.array(msg.position), pin.exp3(np.array(msg.rotvec)), now_s)

    # --- one control step -------------------------------------------------------------------------
    def _control_step(self, watchdog: bool) -> None:
        c = self.controller
        c.step(self._now(self.step_index), watchdog=watchdog)
        if c.just_stopped:
            self.log("protective_stop", force_n=float(np.linalg.norm(c.wrench_base[:3])))
        pose = c.pose
        header = Header(seq=self.seq, t_ns=self._t_ns(), tick=self.ref_tick)
        state = FollowerState(
            step=self.step_index,
            q=c.q.tolist(),
            position=pose.translation.tolist(),
            rotvec=pin.log3(pose.rotation).tolist(),
            wrench=c.wrench_base.tolist(),
            ref_position=c.gate.target_p.tolist(),
            ref_rotvec=pin.log3(c.gate.target_r).tolist(),
            status=c.status,
            rejected=self.commands.counts.rejected,
            header=header,
        )
        self.state_pub.put(encode(state))
        self.seq += 1
        # The frame of the tick's last step: it shows the scene the tick's end-of-tick state describes.
        if self.camera_every and self._sim is not None and (self.step_index + 1) % self.camera_every == 0:
            img = self._sim.render(self.params.camera, size=(self.params.camera_width, self.params.camera_height))
            frame = CameraFrame(width=img.shape[1], height=img.shape[0], rgb=img.tobytes(), header=header)
            frame.header = Header(seq=self.cam_seq, t_ns=header.t_ns, tick=header.tick)
            self.camera_pub.put(encode(frame))
            self.cam_seq += 1
        self.step_index += 1

    def _run_lockstep(self) -> None:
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
            # The simulated time is the producer's: steps 10k..10k+9 for tick k, whatever this
            # process did before, so a restarted follower continues the same clock.
            self.step_index = tick * STEPS_PER_TICK
            reason = self._offer(msg, self._now(self.step_index))
            if reason is None:
                self.commands.accept()
            else:
                self.commands.reject(reason)  # the producer's tick still passes, holding the last target
            self.ref_tick, self.expected_tick = tick, tick + 1
            for _ in range(STEPS_PER_TICK):
                self._control_step(watchdog=False)

    def _run_realtime(self) -> None:
        period = 1.0 / self.params.rate_hz
        next_t = time.perf_counter()
        late = 0
        while not self.stopping.is_set():
            self._serve_requests()
            now = self._now(self.step_index)
            for msg in self.commands.take_all():
                # Within a live stream ticks go forward by a little; a stale stream (or a reset)
                # ends it and the next command starts a new one, whatever its tick.
                reason = self._tick_problem(msg) or self._offer(msg, now)
                if reason is None:
                    self.commands.accept()
                    self.ref_tick = msg.header.tick
                    self.order.accept(msg.header.tick)
                else:
                    self.commands.reject(reason)
            self._control_step(watchdog=True)
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -period:  # more than a whole period behind: do not try to catch up
                late += 1
                next_t = time.perf_counter()
        self.log("loop_done", steps=self.step_index, late_resyncs=late)
