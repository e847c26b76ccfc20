"""The simulated follower: the rig's task scene on the config's plant (its profile and every override
in [rig.plant]), powered on where an in-process follower starts (`SimFollower`), with its scene
camera, its scene reset (fresh ink / the peg back, the arm settled) and the task's outcome."""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from actors.backends.base import FollowerHost
from core.config import FollowerParams, RigConfig
from core.messages import Header, ResetSceneRequest
from core.sim.env import SimArm
from core.sim.plant import arm_for, power_on_q
from core.timing import first_step


def open_sim_arm(rig: RigConfig) -> SimArm:
    """The arm a sim follower actor drives: every plant parameter from `rig.rig_profile()`, none from elsewhere."""
    arm = arm_for(rig.task, rig.offset, rig.rig_profile())
    arm.reset(power_on_q(arm.scene))
    return arm


class CameraThread:
    """Realtime: renders the scene camera off the control thread. The control loop hands it a
    snapshot of the simulation state; one that arrives while a frame is still being rendered is
    skipped (counted): a frame takes ~16 ms here, eight control periods."""

    def __init__(
        self,
        arm: SimArm,
        params: FollowerParams,
        publish: Callable[[np.ndarray, Header], None],
        spawn: Callable[[Callable[[], None], str], threading.Thread],
    ) -> None:
        self.arm, self.params, self.publish = arm, params, publish
        self.skipped = 0
        self._snap = arm.snapshot()
        self._pending: Header | None = None
        self._ready = threading.Condition()
        self._stop = False
        self._thread = spawn(self._run, "camera")  # a render that fails ends the follower, logged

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
                    # Its GL context is current on this thread: freed here (from another thread,
                    # EGL refuses with EGL_BAD_ACCESS and the follower's exit crashed).
                    self.arm.close()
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


class LockstepCamera:
    """Lockstep: each frame rendered on the control thread at its step, so that it shows the scene
    the step's state describes (lossless: nothing is skipped)."""

    skipped = 0

    def __init__(self, arm: SimArm, params: FollowerParams, publish: Callable[[np.ndarray, Header], None]) -> None:
        self.arm, self.params, self.publish = arm, params, publish

    def request(self, header: Header) -> None:
        p = self.params
        self.publish(self.arm.render(p.camera, size=(p.camera_width, p.camera_height)), header)

    def close(self) -> None:
        """Nothing runs on its own."""


class SimFollowerBackend:
    """The follower actor's `FollowerBackend` for the simulated arm."""

    def __init__(self, host: FollowerHost, rig: RigConfig) -> None:
        self.host = host
        self.arm = open_sim_arm(rig)
        host.log("plant", profile=self.arm.profile.name, parameters=self.arm.plant_parameters())

    def camera(self, publish: Callable[[np.ndarray, Header], None]) -> CameraThread | LockstepCamera:
        if self.host.lockstep:
            return LockstepCamera(self.arm, self.host.params, publish)
        return CameraThread(self.arm, self.host.params, publish, self.host.spawn)

    def reset_scene(self, pose: pin.SE3, request: ResetSceneRequest) -> dict:
        """Fresh ink / peg back, the arm settled at the TCP pose (inside the workspace box), the F/T
        noise realisation and sensor session of the request, the next tick. Refused during a protective stop."""
        return {"window": self.host.on_control_thread(lambda: self._reset_scene(pose, request))}

    def _reset_scene(self, pose: pin.SE3, request: ResetSceneRequest) -> int:
        host, tick = self.host, request.tick
        # Lockstep: the scene restarts at the named tick's first step (its states are stamped from there).
        now = first_step(tick) * host.controller.dt if host.lockstep and tick is not None else host.now()
        host.controller.reset_scene(pose, request.noise_run, now, session=request.session, session_time_s=request.session_time_s)
        window = host.restart_stream(tick, request.window)
        host.log("scene_reset", position=np.round(pose.translation, 4).tolist(), tick=tick, window=window)
        return window

    def outcome(self) -> dict:
        """The task's result now (erased fraction, or insertion depth), read between two steps."""
        return self.host.on_control_thread(self.arm.outcome)

    def confirm_fault_cleared(self) -> None:
        """A simulated arm has no controller of its own that could still report a fault."""

    def watch(self, now_s: float) -> None:
        """Nothing reports on a simulated arm but the simulation itself."""

    def busy(self) -> str | None:
        return None

    def after_step(self, now_s: float) -> None:
        """Nothing of its own goes on between steps."""

    def close(self) -> None:
        self.arm.close()

    def exit(self, code: int) -> None:
        """A simulated arm's process ends as any other."""
