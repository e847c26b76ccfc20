"""The policy actor: a trained ACT checkpoint driving the follower with pose references at 50 Hz.

Per tick it takes the follower's newest end-of-tick state and camera frame, asks the runner
(temporal ensembling, m = 0.01, or a chunk queue) for the next reference and publishes it on the
follower's pose-command key. It is a producer like any other: the follower's reference gate (jump
and speed limits, workspace box, watchdog, protective stop) applies to it unchanged.

lockstep (sim): the scene is reset with the arm at the task's demonstration start (plus
`start_offset`), the first tick holds that pose, and each later tick waits for the state and frame
of the one before. realtime: a 50 Hz loop on the wall clock with the newest observation; a stale
observation (older than `max_obs_age_s`) makes it stop publishing, so the follower's watchdog holds.
Each run is one recorded episode (kind rollout, method "act").
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from actors.runtime import Actor, RpcError, wait_until
from core.act.policy import Observation, Policy, PolicyRunner
from core.config import PolicyParams
from core.messages import (
    STOPPED_STATUS,
    CameraFrame,
    Episode,
    FollowerState,
    FollowerSteps,
    Header,
    PoseCommand,
    encode,
    end_of_tick_state,
)
from core.sim.demos import demo_reference
from core.sim.scenes import build_scene
from core.timing import REFERENCE_RATE_HZ, TICK_TIMEOUT_S, CycleTimer, tick_t_ns


class PolicyActor(Actor):
    kind = "policy"

    def run(self) -> int:
        params: PolicyParams = self.config.actors[self.name].params
        rig = self.config.rig
        self.params = params
        policy = Policy.load(params.checkpoint)
        self.runner = PolicyRunner(policy, mode=params.mode, m=params.ensemble_m, n_action_steps=params.n_action_steps)
        self.image_hw = policy.config.image_size
        ticks = int(params.duration_s * 50) if params.duration_s > 0 else (policy.episode_ticks or 100) + 10
        self.lockstep = rig.clock == "lockstep"
        self.wait_alive(params.wait_for, params.start_timeout_s)
        self.states = self.inbox(
            self.keys.follower_state,
            (FollowerState, FollowerSteps),
            capacity=1 << 12,
            keep=lambda m: end_of_tick_state(m) is not None,
        )
        self.frames = self.inbox(self.keys.follower_camera(params.camera), CameraFrame, capacity=256)
        self.cmd_pub = self.publisher(self.keys.follower_cmd_pose, realtime=not self.lockstep)
        self.episode_pub = self.publisher(self.keys.episodes, realtime=False)
        # Its own subscriptions need no wait: the scene reset (lockstep) or the first command that
        # makes the follower publish for it is sent after them, and Zenoh keeps that order.
        self.wait_routes((self.cmd_pub, self.episode_pub), params.wait_for)
        self.latest_state: FollowerState | None = None
        self.latest_frame: CameraFrame | None = None
        self.log("ready", checkpoint=params.checkpoint, mode=params.mode, ticks=ticks, clock=rig.clock)
        start = self._start_pose() if self.lockstep else None
        self.tick = 0
        if start is not None:
            self.reset_sim_scene(start.translation, start.rotation, tick=0)
        self._drain()  # what arrived before this run is not its observation
        self.latest_state = self.latest_frame = None
        self.tick = 0

        def marker(event: str) -> bytes:
            header = Header(t_ns=self._t_ns(), tick=self.tick)
            return encode(Episode(event=event, episode=0, kind="rollout", task=rig.task, method="act", header=header))

        self.episode_pub.put(marker("start"))
        published = self._run_lockstep(start, ticks) if self.lockstep else self._run_realtime(ticks)
        self.episode_pub.put(marker("end"))
        # Lockstep: each tick's command and follower state are recorded (none is dropped).
        want = dict.fromkeys((self.keys.follower_cmd_pose, self.keys.follower_state), published) if self.lockstep else {}
        outcome = self.sim_outcome()
        for box in self.inboxes.values():  # the run is over: what is still queued is dropped, so the report adds up
            box.close()
        report = {"ticks": published, "outcome": outcome, "inputs": self.input_counts()}
        self.log("done", **report)
        if params.out:
            Path(params.out).parent.mkdir(parents=True, exist_ok=True)
            Path(params.out).write_text(json.dumps(report, indent=1))
        return self._confirm_recorded(published, want)

    def _confirm_recorded(self, end: int, want: dict[str, int]) -> int:
        """The policy's exit ends the rig (`exit_with`): before it exits, every recorder says it has
        the episode on disk (both markers, and `want` per key over its ticks), so that the rig is
        never stopped with its last messages still on their way. 1 if one cannot say so."""
        try:
            self.wait_recorded(0, 0, end, want)
        except (RpcError, TimeoutError) as exc:
            self.log("not_recorded", error=str(exc))
            return 1
        return 0

    # --- set-up (sim) ----------------------------------------------------------------------------
    def _start_pose(self) -> pin.SE3:
        scene = build_scene(self.config.rig.task, self.config.rig.offset)
        start = demo_reference(scene).pose(0)
        dx, dy = self.params.start_offset
        return pin.SE3(start.rotation, start.translation + np.array([dx, dy, 0.0]))

    # --- observations ------------------------------------------------------------------------------
    def _drain(self) -> None:
        """Take everything received (validated by the inboxes): the newest state and frame win. In
        lockstep a state or frame of a tick not yet published cannot be the follower's: skipped."""
        for inbox in (self.states, self.frames):
            for msg in inbox.take_all():
                if isinstance(msg, CameraFrame) and (msg.height, msg.width) != tuple(self.image_hw):
                    h, w = self.image_hw
                    inbox.reject(f"camera frame is {msg.width}x{msg.height}, the policy needs {w}x{h}")
                    continue
                inbox.accept()
                if self.lockstep and msg.header.tick >= self.tick:
                    continue
                if isinstance(msg, (FollowerState, FollowerSteps)):
                    self.latest_state = end_of_tick_state(msg)
                else:
                    self.latest_frame = msg

    def _observation(self) -> Observation:
        s, f = self.latest_state, self.latest_frame
        return Observation(
            image=np.frombuffer(f.rgb, np.uint8).reshape(f.height, f.width, 3),
            position=np.array(s.position),
            rotation=pin.exp3(np.array(s.rotvec)),
            wrench=np.array(s.wrench),
        )

    def _wait_tick(self, tick: int) -> None:
        """Lockstep: until the state and the frame of `tick` are in (looked for every 0.5 ms: a
        tick's wait is the loop's whole latency)."""

        def arrived() -> bool:
            self._drain()
            s, f = self.latest_state, self.latest_frame
            return s is not None and f is not None and s.header.tick == tick and f.header.tick == tick

        what = f"no follower state and camera frame for tick {tick}"
        wait_until(arrived, what, TICK_TIMEOUT_S, stopping=self.stopping, poll_s=0.0005)

    # --- loops -------------------------------------------------------------------------------------
    def _t_ns(self) -> int:
        return tick_t_ns(self.tick) if self.lockstep else time.time_ns()

    def _publish(self, position: np.ndarray, rotation: np.ndarray) -> None:
        cmd = PoseCommand(
            position=np.asarray(position, float).tolist(),
            rotvec=pin.log3(rotation).tolist(),
            header=Header(seq=self.tick, t_ns=self._t_ns(), tick=self.tick),
        )
        self.cmd_pub.put(encode(cmd))
        self.tick += 1

    def _run_lockstep(self, start: pin.SE3, ticks: int) -> int:
        self.tick = 0
        self.runner.reset()
        self._publish(start.translation, start.rotation)  # tick 0 holds the start, as the rollouts began
        for _ in range(ticks - 1):
            if self.stopping.is_set():
                break
            self._wait_tick(self.tick - 1)
            if self.latest_state.status in STOPPED_STATUS:
                self.log("protective_stop", tick=self.tick)
                break
            self._publish(*self.runner.step(self._observation()))
        if not self.stopping.is_set():
            self._wait_tick(self.tick - 1)
        return self.tick

    def _run_realtime(self, ticks: int) -> int:
        self.tick = 0
        self.runner.reset()
        timer = CycleTimer(REFERENCE_RATE_HZ)
        while self.tick < ticks and not self.stopping.is_set():
            self._drain()
            s, f = self.latest_state, self.latest_frame
            max_age_ns = self.params.max_obs_age_s * 1e9
            fresh = s is not None and f is not None and time.time_ns() - min(s.header.t_ns, f.header.t_ns) < max_age_ns
            if fresh and s.status not in STOPPED_STATUS:
                self._publish(*self.runner.step(self._observation()))
            timer.wait()
        return self.tick
