"""The follower actor: FDCC at 500 Hz on an arm, state every tick, camera frames, safety.

Clock modes (DESIGN.md §3):
- realtime: its own 500 Hz loop on the wall clock; the newest reference is taken from a small ring
  channel each tick, a stale stream (> watchdog) makes it hold.
- lockstep (sim only): for each reference of tick k it simulates 10 control steps of 2 ms and
  publishes their states (tick k, steps 10k..10k+9); the producer sends tick k+1 after the last.
"""

from __future__ import annotations

import queue
import threading
import time

import msgpack
import numpy as np
import pinocchio as pin
import zenoh

from actors.runtime import Actor
from core.config import FollowerParams
from core.follower import FollowerController
from core.messages import (
    STEPS_PER_TICK,
    CameraFrame,
    FollowerState,
    Header,
    LeaderJoints,
    MessageError,
    PoseCommand,
    decode,
    encode,
)
from core.robot import HOME_Q, Kinematics
from core.sim.demos import tool_down_rotation
from core.sim.env import CONTROL_DT, FtNoise, SimArm
from core.sim.scenes import build_scene

START_HEIGHT_M = 0.06  # the arm starts above the task centre, tool down


class FollowerActor(Actor):
    kind = "follower"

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
        lockstep = rig.clock == "lockstep"
        self.controller = FollowerController(arm, tcp, params.safety, self._now(0), rate_hz=params.rate_hz)
        self.step_index = 0
        self.ref_tick = 0
        self.seq = 0
        self.cam_seq = 0
        key = self.keys.leader_joints if params.source == "leader" else self.keys.follower_cmd_pose
        self.source_key = key
        if lockstep:
            sub = self.subscribe_queue(key)
        else:
            sub = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(8))
        self.state_pub = self.publisher(self.keys.follower_state, recorded=True)
        self.camera_pub = self.publisher(self.keys.follower_camera(params.camera), realtime=False)
        self.session.declare_queryable(self.keys.rpc(self.name, "reset"), self._on_reset)
        self.session.declare_queryable(self.keys.rpc(self.name, "reset_scene"), self._on_reset_scene)
        self.session.declare_queryable(self.keys.rpc(self.name, "outcome"), self._on_outcome)
        self._reset_requested = False
        self._scene_request: tuple[pin.SE3, int, threading.Event, list] | None = None
        self._wake = sub if lockstep else None
        camera_every = int(round(params.rate_hz / params.camera_rate_hz)) if params.camera_rate_hz > 0 else 0
        self.camera_every = camera_every
        self.log("ready", source=key, clock=rig.clock, backend=params.backend)
        try:
            if lockstep:
                self._run_lockstep(sub)
            else:
                self._run_realtime(sub)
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
        if self.config.rig.clock == "lockstep":
            return self.step_index * 2_000_000
        return time.time_ns()

    # --- inputs -----------------------------------------------------------------------------------
    def _on_reset(self, query: zenoh.Query) -> None:
        with query:
            self._reset_requested = True
            query.reply(query.key_expr, b'{"ok": true}')

    def _on_reset_scene(self, query: zenoh.Query) -> None:
        """Sim only: fresh ink / peg back, the arm settled at the given TCP pose, stop cleared.
        Runs on the control thread; this handler waits for it and replies."""
        with query:
            try:
                if self._sim is None:
                    raise ValueError("reset_scene exists only for the sim backend")
                req = msgpack.unpackb(query.payload.to_bytes()) if query.payload is not None else {}
                pose = pin.SE3(pin.exp3(np.array(req["rotvec"], float)), np.array(req["position"], float))
                noise_run = req.get("noise_run", 0)
                if not isinstance(noise_run, int) or isinstance(noise_run, bool) or not 0 <= noise_run < 2**32:
                    raise ValueError(f"reset_scene: noise_run must be an integer in [0, 2**32), got {noise_run!r}")
                done, answer = threading.Event(), []
                self._scene_request = (pose, noise_run, done, answer)
                if self._wake is not None:
                    self._wake.put(b"")  # wake the lockstep loop
                if not done.wait(10.0):
                    raise TimeoutError("the control loop did not take the reset")
                if answer and answer[0] is not None:
                    raise ValueError(answer[0])
                query.reply(query.key_expr, msgpack.packb({"ok": True}))
            except (ValueError, KeyError, TypeError, TimeoutError, RuntimeError) as exc:
                self.reject(self.keys.rpc(self.name, "reset_scene"), exc)
                query.reply_err(msgpack.packb({"ok": False, "error": str(exc)}))

    def _on_outcome(self, query: zenoh.Query) -> None:
        """Sim only: the task's result now (erased fraction, or insertion depth). A read; in
        lockstep the control loop is idle between references."""
        with query:
            if self._sim is None:
                query.reply_err(msgpack.packb({"ok": False, "error": "outcome exists only for the sim backend"}))
            else:
                query.reply(query.key_expr, msgpack.packb(self._sim.outcome()))

    def _serve_scene_request(self) -> None:
        pose, noise_run, done, answer = self._scene_request
        self._scene_request = None
        try:
            q = self.controller.kin.ik(pose, self.controller.q)
            self._sim.reset(q, noise_run=noise_run)
            self.controller.filter.reset()
            self.controller.fdcc.reset(self._sim.q())
            self.controller.pose = self.controller.kin.fk(self._sim.q())
            self.controller.q = self._sim.q()
            self.controller.gate.reset(
                self.controller.pose.translation, self.controller.pose.rotation, self._now(self.step_index)
            )
            answer.append(None)
            self.log("scene_reset", position=np.round(pose.translation, 4).tolist())
        except Exception as exc:  # reported to the caller, the actor keeps running
            answer.append(f"{exc.__class__.__name__}: {exc}")
        done.set()

    def _take(self, payload: bytes, now_s: float) -> None:
        """Validate one incoming reference and offer it to the gate; count what is rejected."""
        try:
            msg = decode(payload)
            # The tick is the producer's clock: states carry it whether or not the gate accepts
            # the reference (a lockstep producer waits for exactly that tick).
            self.ref_tick = msg.header.tick
            if self.params.source == "leader":
                if not isinstance(msg, LeaderJoints):
                    raise MessageError(LeaderJoints.TYPE, "type", f"expected leader_joints, got {msg.TYPE}")
                reason = self.controller.offer_joints(np.array(msg.q), now_s)
            else:
                if not isinstance(msg, PoseCommand):
                    raise MessageError(PoseCommand.TYPE, "type", f"expected pose_command, got {msg.TYPE}")
                reason = self.controller.offer(np.array(msg.position), pin.exp3(np.array(msg.rotvec)), now_s)
            if reason is not None:
                raise ValueError(reason)
        except ValueError as exc:
            self.reject(self.source_key, exc)

    # --- one control step -------------------------------------------------------------------------
    def _control_step(self, watchdog: bool) -> None:
        c = self.controller
        if self._reset_requested:
            self._reset_requested = False
            c.reset_stop(self._now(self.step_index))
            self.log("reset")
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
            rejected=sum(self.rejected.values()),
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

    def _run_lockstep(self, sub: queue.Queue) -> None:
        while not self.stopping.is_set():
            try:
                payload = sub.get(timeout=0.1)
            except queue.Empty:
                continue
            if self._scene_request is not None:
                self._serve_scene_request()
            if not payload:  # only a wake-up
                continue
            self._take(payload, self._now(self.step_index))
            for _ in range(STEPS_PER_TICK):
                self._control_step(watchdog=False)

    def _run_realtime(self, sub: zenoh.Subscriber) -> None:
        period = 1.0 / self.params.rate_hz
        next_t = time.perf_counter()
        late = 0
        while not self.stopping.is_set():
            now = self._now(self.step_index)
            if self._scene_request is not None:
                self._serve_scene_request()
            while (sample := sub.try_recv()) is not None:
                self._take(sample.payload.to_bytes(), now)
            self._control_step(watchdog=True)
            next_t += period
            delay = next_t - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif delay < -period:  # more than a whole period behind: do not try to catch up
                late += 1
                next_t = time.perf_counter()
        self.log("loop_done", steps=self.step_index, late_resyncs=late)
