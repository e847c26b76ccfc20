"""The follower actor: the control tick of core/follower.py on an arm, over Zenoh.

Clock modes (DESIGN.md §3):
- realtime: its own 500 Hz loop on the wall clock (core/timing.CycleTimer); each step takes the
  commands validated since the last one (in order, each through the gate); a stale stream
  (> watchdog) makes it hold. States go to a bounded writer thread: a slow subscriber (a stopped
  recorder) costs dropped states (counted; a gap in `seq`), never a late control step.
- lockstep (sim only): for the command of tick k it runs `FollowerController.run_tick` (10 control
  steps of 2 ms, t_ns = step x 2 ms) and publishes the tick's states as one follower_steps message,
  lossless. Only a valid command for the expected tick (the one after the last stepped, or the
  `tick` a scene reset named) advances the simulation: anything else is rejected and changes
  nothing. Credit: a stream started by a scene reset that asked for a window (`window` in
  `reset_scene`) is granted up to `lockstep_window` ticks ahead: the producer may send the commands
  of ticks k+1 .. k+W-1 before the state of tick k arrives, and the follower queues them (a tick
  outside the window is refused on arrival) and steps through them in order, as fast as it can.
  Nothing the follower computes depends on when a command arrived, so the results are those of a
  window of 1. A protective stop ends a windowed stream: the commands already in flight are refused
  (counted) and not executed, until the next scene reset. Without a reset that asked (the leader,
  the policy: they need each state before the next command) the window is 1.

Commands are decoded and validated off the control thread (core/inbox.py); every RPC (`reset`,
`reset_scene`, `outcome`) is run by the control loop between steps, its caller waiting.

What differs between arms lives behind `FollowerBackend` (actors/backends/base.py), chosen by
`FollowerParams.backend`: sim (actors/backends/sim.py: the scene's camera, its reset, the task's
outcome) or ur_rtde (actors/backends/ur_follower.py: the controller's faults and connection, the
move to the start pose, ur_rtde's client in a process of its own, replaced when its connection is lost).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from actors.backends import open_follower_backend
from actors.runtime import Actor
from core.config import FollowerParams
from core.follower import StepLog, controller_for
from core.messages import (
    CameraFrame,
    FollowerState,
    FollowerSteps,
    Header,
    LeaderJoints,
    PoseCommand,
    decode_empty_request,
    decode_reset_scene,
    encode,
)
from core.safety import StreamOrder
from core.timing import MAX_LOCKSTEP_WINDOW, CycleTimer, LoopHealth, step_t_ns

REQUEST_WAIT_S = 10.0  # how long an RPC waits for the control loop to take it
# Realtime: within a live stream a command's tick is 1..25 ticks (up to 0.5 s) after the last
# accepted one. A tick further ahead is not this stream (a second producer, a forgery): refused.
MAX_TICK_ADVANCE = 25
STATE_QUEUE = 250  # realtime: 0.5 s of states may wait for a slow subscriber before any is dropped
COMMAND_QUEUE = 2 * MAX_LOCKSTEP_WINDOW  # validated commands waiting for the control thread: a whole window and more


class FollowerActor(Actor):
    kind = "follower"
    announce_when_ready = True  # the command key and the RPCs exist before anyone sees it alive
    # realtime: whether the 500 Hz loop keeps its rate, in the status every second (None: lockstep, or
    # not yet running; a class attribute: the status thread reads it from the actor's start, before run())
    health: LoopHealth | None = None

    def run(self) -> int:
        params: FollowerParams = self.config.actors[self.name].params
        rig = self.config.rig
        self.params = params
        self.lockstep = rig.clock == "lockstep"
        self.backend = open_follower_backend(params.backend, self, rig)
        self.controller = controller_for(
            self.backend.arm, params.safety, 0.0 if self.lockstep else time.monotonic(), rate_hz=params.rate_hz
        )
        self.ref_tick = 0
        # Lockstep: the tick whose command may advance the simulation next (a fresh follower: 0),
        # and the credit of the stream: how many ticks from it a producer may have in flight.
        self.expected_tick: int | None = 0 if self.lockstep else None
        self.window = 1
        self.stream_stopped = False  # lockstep, windowed: a protective stop ended the stream
        self.order = StreamOrder(MAX_TICK_ADVANCE)  # realtime: the live stream's ticks
        self.seq = 0
        self.cam_seq = 0
        self.source_key = self.keys.leader_joints if params.source == "leader" else self.keys.follower_cmd_pose
        self.command_type = LeaderJoints if params.source == "leader" else PoseCommand
        self.commands = self.inbox(self.source_key, self.command_type, capacity=COMMAND_QUEUE, admit=self._admit)
        if self.lockstep:
            self.state_pub = self.publisher(self.keys.follower_state, lockstep=True)  # lossless, batched
        else:
            self.state_writer = self.writer(self.keys.follower_state, capacity=STATE_QUEUE)
        self.camera_pub = self.publisher(self.keys.follower_camera(params.camera), realtime=False)
        self.camera_every = int(round(params.rate_hz / params.camera_rate_hz)) if params.camera_rate_hz > 0 else 0
        self.camera = self.backend.camera(self._publish_frame) if self.camera_every else None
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
            self.backend.close()
        return 0

    def main(self) -> int:
        code = super().main()
        backend = getattr(self, "backend", None)
        if backend is not None:
            backend.exit(code)
        return code

    # --- time -------------------------------------------------------------------------------------
    def now(self) -> float:
        """Controller time in seconds: simulated in lockstep, monotonic wall clock in realtime."""
        if self.lockstep:
            return self.controller.step_index * self.controller.dt
        return time.monotonic()

    # --- RPCs (served on the RPC thread; run by the control thread between steps) ----------------
    def on_control_thread(self, fn: Callable[[], Any]) -> Any:
        """Run `fn` on the control thread between two steps; its result, or its error raised here."""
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
        self.on_control_thread(lambda: self._reset_stop(cleared))
        return {"cleared": cleared[0]}

    def _reset_stop(self, cleared: list[bool]) -> None:
        c = self.controller
        if not c.gate.stopped:
            return
        if c.fault is not None:
            self.backend.confirm_fault_cleared()  # ValueError while the arm's controller still reports one
            self.log("fault_cleared", fault=c.fault)
            c.clear_fault(self.now())
        else:
            c.reset_stop(self.now())
        cleared[0] = True
        self.order.reset()
        self.log("reset")

    def restart_stream(self, tick: int | None, window: int = 1) -> int:
        """End the reference stream: the next command starts a new one (lockstep: at `tick`, None =
        any, with up to `window` ticks in flight, capped at `lockstep_window`). Returns the window granted."""
        if self.lockstep:
            self.expected_tick = tick
            self.window = max(1, min(window, self.params.lockstep_window))
            self.stream_stopped = False
        self.order.reset()
        return self.window

    def _rpc_reset_scene(self, payload: bytes | None) -> dict:
        """The arm at the given TCP pose for a new playback (the backend's scene reset: a simulated
        scene afresh, a real arm moved there). Refused during a protective stop."""
        req = decode_reset_scene(payload)
        pose = pin.SE3(pin.exp3(np.array(req.rotvec)), np.array(req.position))
        return self.backend.reset_scene(pose, req)

    def _rpc_outcome(self, payload: bytes | None) -> dict:
        """The task's result now, where the backend can judge it (sim: erased fraction, or insertion depth)."""
        decode_empty_request("outcome", payload)
        return self.backend.outcome()

    # --- commands ---------------------------------------------------------------------------------
    def _tick_problem(self, msg: LeaderJoints | PoseCommand) -> str | None:
        """Why a command's tick does not belong to the stream the follower follows, or None; the
        control thread's check, which decides (lockstep: exactly the expected tick)."""
        tick = msg.header.tick
        if self.lockstep:
            expected = self.expected_tick
            if expected is not None and tick != expected:
                return f"tick {tick} is not the expected tick {expected}"
            return None
        return self.order.problem(tick, live=not self.controller.gate.stale)

    def _admit(self, msg: LeaderJoints | PoseCommand) -> str | None:
        """Checked when a command arrives, so that a flood of valid commands for other ticks never
        takes a queue slot from the stream: lockstep, a tick within the granted window of the
        expected one (the producer sends tick t only after the state of t - W, and the follower
        moves the expected tick on before it publishes a state, so the stream's own are never refused)."""
        if not self.lockstep:
            return self._tick_problem(msg)
        tick, expected, window = msg.header.tick, self.expected_tick, self.window
        if expected is None or window == 1:
            return self._tick_problem(msg)
        if not expected <= tick < expected + window:
            return f"tick {tick} is outside the granted window {expected}..{expected + window - 1}"
        return None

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
        if self.camera is not None and (step + 1) % self.camera_every == 0:
            header = Header(seq=self.cam_seq, t_ns=self._t_ns(step), tick=self.ref_tick)
            self.cam_seq += 1
            self.camera.request(header)

    def _publish_frame(self, img: np.ndarray, header: Header) -> None:
        self.camera_pub.put(encode(CameraFrame(width=img.shape[1], height=img.shape[0], rgb=img.tobytes(), header=header)))

    # --- the loops --------------------------------------------------------------------------------
    def _run_lockstep(self) -> None:
        block = StepLog(self.controller)
        # Where the loop's time goes (logged at its end, read by `hasten bench lockstep`): waiting
        # for commands, stepping (control, physics, the states), publishing the tick's block.
        wait_s = step_s = publish_s = 0.0
        ticks = 0

        def on_step() -> None:
            block.capture()
            self._after_step()

        while not self.stopping.is_set():
            self._serve_requests()
            t0 = time.perf_counter()
            msg = self.commands.get(timeout=0.1)
            wait_s += time.perf_counter() - t0
            if msg is None:
                continue
            tick = msg.header.tick
            if self.stream_stopped:
                self.commands.reject(f"tick {tick} not executed: a protective stop ended the stream (in flight)")
                continue
            problem = self._tick_problem(msg)
            if problem is not None:
                self.commands.reject(problem)
                continue
            position, rotation = self._reference(msg)
            self.ref_tick, self.expected_tick = tick, tick + 1  # before the state goes out: see _admit
            block.clear()
            t0 = time.perf_counter()
            reason = self.controller.run_tick(tick, position, rotation, on_step=on_step)
            if reason is None:
                self.commands.accept()
            else:
                self.commands.reject(reason)  # the producer's tick still passes, holding the last target
            if self.window > 1 and self.controller.gate.stopped:
                self.stream_stopped = True  # the producer ends the playback at this tick's state
            t1 = time.perf_counter()
            self.state_pub.put(encode(self._block(block, tick)))
            self.seq += 1
            ticks += 1
            step_s += t1 - t0
            publish_s += time.perf_counter() - t1
        self.log("loop_done", ticks=ticks, wait_s=round(wait_s, 3), step_s=round(step_s, 3), publish_s=round(publish_s, 3))

    def _block(self, block: StepLog, tick: int) -> FollowerSteps:
        columns = block.columns()
        header = Header(seq=self.seq, t_ns=self._t_ns(columns["first_step"]), tick=tick)
        return FollowerSteps(**columns, rejected=self.commands.counts.rejected, header=header)

    def loop_health(self) -> LoopHealth | None:
        return self.health if self.health is not None and self.health.windows else None

    def _run_realtime(self) -> None:
        c = self.controller
        timer = CycleTimer(self.params.rate_hz)
        self.health = LoopHealth(self.params.rate_hz)
        warmed = False
        while not self.stopping.is_set():
            self._serve_requests()
            now = self.now()
            self.backend.watch(now)
            busy = self.backend.busy()  # the backend drives the arm itself (a real arm's scene reset)
            for msg in self.commands.take_all():
                # Within a live stream ticks go forward by a little; a stale stream (or a reset)
                # ends it and the next command starts a new one, whatever its tick.
                reason = self._tick_problem(msg) or busy or c.offer(*self._reference(msg), now)
                if reason is None:
                    self.commands.accept()
                    self.ref_tick = msg.header.tick
                    self.order.accept(msg.header.tick)
                else:
                    self.commands.reject(reason)
            c.step(now, watchdog=busy is None)
            self.backend.after_step(now)
            self.state_writer.put(self._state())
            self.seq += 1
            self._after_step()
            if self.health.windows == 1 and not warmed:
                # The loop's first second made what it keeps (lazy imports, compiled kernels, the
                # states' buffers: ~75,000 objects): out of the collector's reach too, or every full
                # collection walks them (12-19 ms each, set off by a payload of many containers).
                self.freeze_heap()
                warmed = True
            if self.health.observe(time.perf_counter(), timer.wait()):
                h = self.health  # a change of state is logged; the status says it every second
                self.log(
                    "degraded" if h.state == "degraded" else "rate_restored",
                    achieved_hz=round(h.achieved_hz, 1),
                    rate_hz=h.rate_hz,
                    missed_share=round(h.missed_share, 4),
                )
        skipped = self.camera.skipped if self.camera is not None else 0
        h = self.health
        self.log(
            "loop_done",
            steps=c.step_index,
            late_resyncs=timer.resyncs,
            camera_skipped=skipped,
            degraded_windows=h.degraded_windows,
            windows=h.windows,
        )
