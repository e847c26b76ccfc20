"""The real UR5e under the follower actor: the arm through ur_rtde (actors/backends/ur_rtde.py) and
the supervision of its controller. Each control step the follower asks what the controller reports
(faults, a stalled or closed connection); a fault clears only once the controller has cleared it; a
scene reset is a move to the start pose (core/follower.MoveTo); a connection ur_rtde cannot open
again ends the process without its destructors. The scene itself (ink, the peg) and the task's
result are the lab's: no camera, no outcome.
"""

from __future__ import annotations

import os
import sys
import threading
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from actors.backends.base import FollowerHost
from actors.backends.ur_rtde import UrRtdeArm
from core.config import RigConfig
from core.follower import FAULT_GRAVITY, MoveTo
from core.messages import Header, ResetSceneRequest

CLOSED_GRACE_S = 0.2  # a closed connection: `disconnected` states go out this long before the exit
MOVE_WAIT_MAX_S = 12.0  # a scene reset must be done within this (the caller's RPC waits 15 s)


class ControllerLost(RuntimeError):
    """The arm's controller is lost (its connection closed, or no data for `reconnect_s`): the actor
    exits non-zero and its restart policy decides (a restarted follower connects afresh, or fails to start)."""


class UrFollowerBackend:
    """The follower actor's `FollowerBackend` for a real UR e-Series arm."""

    def __init__(self, host: FollowerHost, rig: RigConfig) -> None:
        p = host.params
        self.host = host
        self.arm = UrRtdeArm(p.robot_ip, rate_hz=p.rate_hz, tcp_z_m=p.tcp_z_m)
        self._move: MoveTo | None = None  # a scene reset in progress
        self._move_done: threading.Event | None = None
        self._move_error: list[Exception] = []
        self._lost_since: float | None = None

    def camera(self, publish: Callable[[np.ndarray, Header], None]) -> None:
        """No camera of the backend's own (a lab camera publishes on its own)."""
        return None

    # --- the scene reset: a move to the start pose --------------------------------------------------
    def reset_scene(self, pose: pin.SE3, request: ResetSceneRequest) -> dict:
        """The arm moves there (core/follower.MoveTo) and the reply waits until it has settled. The
        scene itself (ink, the peg) is the lab's to reset; the noise realisation and sensor session
        of the request mean nothing to a real sensor."""
        done = threading.Event()
        self.host.on_control_thread(lambda: self._start_move(pose, done))
        if not done.wait(MOVE_WAIT_MAX_S + 1.0):
            raise TimeoutError("reset_scene: the move to the start pose did not finish")
        if self._move_error:
            raise ValueError(f"reset_scene: {self._move_error[0]}")
        self.host.log("moved_to_start", position=np.round(pose.translation, 4).tolist())
        return {}

    def _start_move(self, pose: pin.SE3, done: threading.Event) -> None:
        host = self.host
        c = host.controller
        c.scene_pose_joints(pose)  # inside the box and reachable, or the reason why not
        if c.gate.stopped:
            raise ValueError(f"reset_scene: the follower is stopped ({c.status}); clear it first with @rpc/reset")
        move = MoveTo(c, pose, host.params.reset_lift_m, host.now())
        if move.duration_s > MOVE_WAIT_MAX_S:
            raise ValueError(
                f"reset_scene: the start pose is {move.duration_s:.1f} s away at the approach speed"
                f" (at most {MOVE_WAIT_MAX_S:.0f} s): move the arm nearer first"
            )
        self._move, self._move_done, self._move_error = move, done, []
        host.restart_stream(None)

    def busy(self) -> str | None:
        return "moving to the start pose (a scene reset)" if self._move is not None else None

    def after_step(self, now_s: float) -> None:
        if self._move is None:
            return
        try:
            finished = self._move.advance(now_s)
        except (RuntimeError, TimeoutError) as exc:
            self._move_error.append(exc)
            finished = True
        if finished:
            self._move = None
            self._move_done.set()

    def outcome(self) -> dict:
        raise ValueError("outcome exists only for the sim backend (a real scene's result is the lab's to judge)")

    # --- the controller's faults and connection --------------------------------------------------
    def confirm_fault_cleared(self) -> None:
        """A fault of the arm's controller clears only once the controller has cleared it (the
        pendant: unlock the protective stop, release the e-stop); its program then runs again."""
        now_fault = self.arm.fault()
        if now_fault == "script_stopped":
            self.arm.restart_script()  # raises with the reason
            now_fault = self.arm.fault()
        if now_fault is not None:
            raise ValueError(f"reset: the robot controller still reports {now_fault} (clear it on the teach pendant first)")

    def watch(self, now_s: float) -> None:
        """What the arm's controller reports, each control step. A fault stops the follower at once
        (nothing commanded, commands refused, status names it). Data that stops on a live connection
        (a stalled controller, a late switch) is waited for `reconnect_s`: back, the follower holds
        where the arm is. A closed connection cannot be opened again in this process
        (`UrRtdeArm.connection_closed`): after CLOSED_GRACE_S of `disconnected` states the actor exits
        non-zero (ControllerLost), and so after `reconnect_s` of silence; its restart policy decides."""
        host, arm = self.host, self.arm
        c, params = host.controller, host.params
        fault = arm.fault()
        if fault is not None and (c.fault is None or FAULT_GRAVITY[fault] > FAULT_GRAVITY[c.fault]):
            c.arm_fault(fault)
            host.log(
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
                host.log("connection_back", after_s=round(now_s - (self._lost_since or now_s), 3))
                c.clear_fault(now_s)
                host.restart_stream(None)
            self._lost_since = None
            return
        if self._lost_since is None:
            self._lost_since = now_s
        lost_s = now_s - self._lost_since
        closed = arm.connection_closed() and lost_s >= CLOSED_GRACE_S
        if not closed and lost_s <= params.reconnect_s:
            return
        # Nothing more goes over a link that failed (a servoStop on it can throw ur_rtde into its
        # reconnecting loop): the controller holds the arm at its last target.
        arm.abandoned = True
        if closed:
            raise ControllerLost(
                f"{params.robot_ip}: the connection to the robot controller closed; ur_rtde cannot open it"
                " again in this process (its control interface would reconnect in a loop, restarting the"
                " script): the follower exits and its restart policy decides"
            )
        raise ControllerLost(
            f"{params.robot_ip}: no data from the robot controller for {lost_s:.1f} s (reconnect_s {params.reconnect_s:g})"
        )

    def close(self) -> None:
        self.arm.close()

    def exit(self, code: int) -> None:
        if self.arm.abandoned:
            # ur_rtde's threads are still reconnecting (UrRtdeArm.connection_closed): its objects'
            # destructors would join them, maybe forever. The log and the final status are out.
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
