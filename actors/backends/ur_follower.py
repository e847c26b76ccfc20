"""The real UR5e under the follower actor: the arm through ur_rtde (actors/backends/ur_rtde.py, its
client in a process of its own) and the supervision of its controller. Each control step the follower
asks what the controller reports (faults, a stalled or closed connection); a fault clears only once
the controller has cleared it; a lost connection gets a new client process, the sensor's zero kept;
a scene reset is a move to the start pose (core/follower.MoveTo). The scene itself (ink, the peg)
and the task's result are the lab's: no camera, no outcome.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pinocchio as pin

from actors.backends.base import FollowerHost
from actors.backends.ur_rtde import UrRtdeArm
from core.config import RigConfig
from core.follower import FAULT_GRAVITY, MoveTo
from core.messages import Header, ResetSceneRequest

MOVE_WAIT_MAX_S = 12.0  # a scene reset must be done within this (the caller's RPC waits 15 s)
# Data that stops on a live connection for this long (a stalled controller or client) gets a new
# client; shorter stalls (a late switch, a loaded robot PC) are waited out on the same one.
STALL_REPLACE_S = 1.0
CONNECT_ATTEMPT_S = 5.0  # one try to connect (a pulled cable: TCP's own timeout would be minutes)
RECONNECT_PAUSES_S = (0.2, 0.5, 1.0, 2.0)  # between failed tries (the last one repeats)
SENSOR_ZERO_FILE = "follower-sensor-zero.json"  # under the rig's out_dir: the sitting's zero (ur_rtde.SensorZero)


class ControllerLost(RuntimeError):
    """The arm's controller stayed lost for longer than `reconnect_s`: the actor exits non-zero and
    its restart policy decides (a restarted follower keeps the sitting's zero, or fails to start)."""


class UrFollowerBackend:
    """The follower actor's `FollowerBackend` for a real UR e-Series arm."""

    def __init__(self, host: FollowerHost, rig: RigConfig) -> None:
        p = host.params
        self.host = host
        zero_file = Path(rig.out_dir) / SENSOR_ZERO_FILE
        self.arm = UrRtdeArm(p.robot_ip, rate_hz=p.rate_hz, tcp_z_m=p.tcp_z_m, zero_file=zero_file, launch=host.launch_id)
        host.log("sensor_zero", kept=self.arm.zero_kept, file=str(zero_file), bias=np.round(self.arm.ft_bias, 3).tolist())
        self._move: MoveTo | None = None  # a scene reset in progress
        self._move_done: threading.Event | None = None
        self._move_error: list[Exception] = []
        self._lost_since: float | None = None  # since when the controller is lost
        self._reconnect: dict | None = None  # a client being replaced
        self._attempt = 0  # tries to reconnect since the controller was lost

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
        (nothing commanded, commands refused, status names it). A lost connection is ridden
        through: data that stops on a live connection (a late switch) is waited for STALL_REPLACE_S;
        a closed connection, a wedged client or a longer silence gets a new client process, tried
        again with a growing pause (RECONNECT_PAUSES_S, each try at most CONNECT_ATTEMPT_S). Back,
        the follower holds where the arm is (a stream starts again with an approach); the sensor's
        zero is kept. Only a controller lost for longer than `reconnect_s` ends the actor
        (ControllerLost): its restart policy decides, and a restarted follower keeps the sitting's zero."""
        host, arm = self.host, self.arm
        c, _params = host.controller, host.params
        if self._reconnect is not None:
            self._drive_reconnect(now_s)
            if self._reconnect is not None:
                return
        fault = arm.fault()
        if fault is not None and (c.fault is None or FAULT_GRAVITY[fault] > FAULT_GRAVITY[c.fault]):
            c.arm_fault(fault)
            host.log(
                "controller_fault",
                fault=fault,
                controller_time_s=round(arm.controller_time(), 4),
                data_age_s=round(min(arm.data_age_s(), 1e6), 4),
                step=c.step_index,
            )
        if fault != "disconnected":
            if c.fault == "disconnected" and fault is None:
                # Data again (the same client after a stall, or a new one): hold where the arm is
                # now; a stream starts again with an approach.
                host.log("connection_back", after_s=round(now_s - (self._lost_since or now_s), 3), clients=arm.clients_started)
                c.clear_fault(now_s)
                host.restart_stream(None)
            self._lost_since = None
            self._attempt = 0
            return
        if self._lost_since is None:
            self._lost_since = now_s
        self._give_up_after(now_s)
        closed = arm.connection_closed()
        if closed or arm.wedged() or now_s - self._lost_since >= STALL_REPLACE_S:
            why = "connection closed" if closed else "client wedged" if arm.wedged() else "no data"
            self._reconnect = {"connecting": False, "next_s": now_s, "why": why}
            self._drive_reconnect(now_s)

    def _drive_reconnect(self, now_s: float) -> None:
        """One step of replacing the client: start a try when its pause is over, see whether it connected."""
        r, arm = self._reconnect, self.arm
        if not r["connecting"]:
            self._give_up_after(now_s)
            if now_s < r["next_s"]:
                return
            self._attempt += 1
            self.host.log("reconnecting", attempt=self._attempt, why=r["why"], lost_s=round(now_s - self._lost_since, 3))
            arm.reconnect()
            r["connecting"] = True
            return
        up = arm.poll_reconnect()
        if up is None and arm.connecting_s() <= CONNECT_ATTEMPT_S:
            return
        if up:
            self.host.log("reconnected", attempt=self._attempt, lost_s=round(now_s - self._lost_since, 3))
            self._reconnect = None
            return
        error = arm.connect_error() or f"no connection within {CONNECT_ATTEMPT_S:g} s"
        self.host.log("reconnect_failed", attempt=self._attempt, error=error)
        pause = RECONNECT_PAUSES_S[min(self._attempt, len(RECONNECT_PAUSES_S)) - 1]
        self._reconnect = {"connecting": False, "next_s": now_s + pause, "why": "the last try failed"}
        self._give_up_after(now_s)

    def _give_up_after(self, now_s: float) -> None:
        lost_s = now_s - self._lost_since
        if lost_s > self.host.params.reconnect_s:
            raise ControllerLost(
                f"{self.host.params.robot_ip}: the robot controller was lost for {lost_s:.1f} s"
                f" (reconnect_s {self.host.params.reconnect_s:g}, {self._attempt} tries to reconnect)"
            )

    def close(self) -> None:
        self.arm.close()

    def exit(self, code: int) -> None:
        """Nothing of ur_rtde lives in this process: it ends as any other."""
