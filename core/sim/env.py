"""The simulated follower: MuJoCo UR5e + task scene + F/T sensor + joint position servos + ink.

One `step()` is one 2 ms control period (two 1 ms physics steps). The F/T reading is what a flange
sensor reports: the wrench the environment exerts on the tool, in the sensor frame, zeroed at
start (as `zeroFtSensor` on a UR), with Gaussian noise of the e-Series sensor's order.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from core.robot import JOINT_NAMES
from core.sim.scenes import ARM_GROUP, CAMERA_SIZE, TOOL_GROUP, Scene
from core.timing import CONTROL_DT  # one step() is one control period

PHYSICS_STEPS_PER_CONTROL = 1


@dataclass(frozen=True)
class FtNoise:
    """White noise on the F/T reading. UR's e-Series datasheet puts the UR5e's built-in sensor at a
    force precision of a few newtons (3.5 N, torque 0.2 Nm, as we read it; users on UR's forum report
    a standard deviation of ~3.6 N on static loads); 1 N / 0.05 Nm per 500 Hz sample is of that
    order once averaged over the few samples the controller's filter spans. 0 gives an ideal sensor."""

    force_std_n: float = 1.0
    torque_std_nm: float = 0.05
    seed: int = 0


INK_MIN_FORCE_N = 1.0  # pad normal force needed to wipe ink off
INSERTED_MIN_DEPTH_M = 0.020  # peg counts as inserted at >= 20 mm inside the 40 mm hole
# The footprint is wiped every 4th tick (8 ms): at 10x the pad moves < 2 mm in that time, far less
# than its 24 mm width, and wiping every tick would cost as much as the physics step.
WIPE_EVERY_TICKS = 4


class SimArm:
    """A task scene with its arm, stepped at the control rate."""

    def __init__(self, scene: Scene, noise: FtNoise | None = None) -> None:
        self.scene = scene
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        self.noise = noise or FtNoise()
        self._rng = np.random.default_rng(self.noise.seed)
        m = self.model
        self._qadr = np.array([m.joint(n).qposadr[0] for n in JOINT_NAMES])
        if not np.array_equal(self._qadr, self._qadr[0] + np.arange(6)):
            raise ValueError("the arm's joints must come first and in order in the scene")
        self._dadr = np.array([m.joint(n).dofadr[0] for n in JOINT_NAMES])
        self._ft_adr = m.sensor("ft_force").adr[0]
        if m.sensor("ft_torque").adr[0] != self._ft_adr + 3:
            raise ValueError("the scene must declare ft_torque right after ft_force")
        self._touch_adr = m.sensor("pad_touch").adr[0] if scene.ink is not None else -1
        self._pad_body = m.body("eraser").id if scene.ink is not None else -1
        self._tool_body = m.body("tool").id
        self._peg_geom = m.geom("peg").id if scene.task == "peg-in-hole" else -1
        self._tare = np.zeros(6)
        self._noise_std = np.array([self.noise.force_std_n] * 3 + [self.noise.torque_std_nm] * 3)
        # Noise is drawn in blocks: one RNG call per 500 Hz sample would cost more than the physics.
        self._noise_block: np.ndarray | None = None
        self._noise_next = 0
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._ink_uploaded: dict[tuple[int, int], int] = {}  # per renderer: the ink version it shows
        self._ink_version = 0
        self.time = 0.0
        self._tick = 0

    # --- state -----------------------------------------------------------------------------------
    def reset(self, q: np.ndarray, noise_run: int = 0) -> None:
        """Put the arm at `q` at rest, settle the tool, and zero the F/T sensor there.

        `noise_run` picks the sensor-noise realisation of this run: a real sensor's noise differs
        from run to run, and noise that repeated exactly would be a disturbance an iterative
        learner could learn away (it favoured the method with more iterations at one speed).
        The same (seed, run) gives the same noise, so runs stay reproducible."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = q
        self.data.ctrl[:6] = q
        mujoco.mj_forward(self.model, self.data)
        for _ in range(100):  # let the holder spring and servos settle (0.2 s)
            mujoco.mj_step(self.model, self.data)
        self._tare = self._raw_wrench().copy()
        self.time = 0.0
        self._tick = 0
        self._rng = np.random.default_rng([self.noise.seed, noise_run])
        if self.noise.force_std_n or self.noise.torque_std_nm:
            self._noise_block = np.zeros((0, 6))
            self._noise_next = 0
        if self.scene.ink is not None and self.scene.arc is not None:
            self.scene.ink.draw(self.scene.arc)

    def q(self) -> np.ndarray:
        return self.data.qpos[self._qadr[0] : self._qadr[0] + 6].copy()

    def _raw_wrench(self) -> np.ndarray:
        # MuJoCo reports the wrench the parent (flange) exerts on the tool; the environment's wrench
        # on the tool is its negative once the tool's weight is tared out.
        return -self.data.sensordata[self._ft_adr : self._ft_adr + 6]

    def wrench_true(self) -> np.ndarray:
        """Noise-free tared wrench of the environment on the tool, sensor frame."""
        return self._raw_wrench() - self._tare

    def wrench(self) -> np.ndarray:
        """What the F/T sensor reports: tared, noisy, sensor frame (force N, torque Nm)."""
        if self._noise_block is None:
            return self._raw_wrench() - self._tare
        if self._noise_next == len(self._noise_block):
            # noise minus tare, so a reading is one subtraction
            self._noise_block = self._noise_std * self._rng.standard_normal((4096, 6)) - self._tare
            self._noise_next = 0
        w = self._noise_block[self._noise_next] - self.data.sensordata[self._ft_adr : self._ft_adr + 6]
        self._noise_next += 1
        return w

    def pad_force(self) -> float:
        """Normal contact force on the eraser pad (touch sensor), N."""
        return float(self.data.sensordata[self._touch_adr]) if self._touch_adr >= 0 else 0.0

    # --- stepping --------------------------------------------------------------------------------
    def command(self, q_cmd: np.ndarray) -> None:
        self.data.ctrl[:6] = q_cmd

    def step(self) -> None:
        """Advance one control period; wipe ink under the pad if it presses hard enough."""
        for _ in range(PHYSICS_STEPS_PER_CONTROL):
            mujoco.mj_step(self.model, self.data)
        self.time += CONTROL_DT
        self._tick += 1
        if (
            self._touch_adr >= 0
            and self._tick % WIPE_EVERY_TICKS == 0
            and self.data.sensordata[self._touch_adr] >= INK_MIN_FORCE_N
        ):
            self._wipe()

    def _wipe(self) -> None:
        scene = self.scene
        u, v, _ = scene.surface.project(self.data.xpos[self._pad_body])
        x_axis = self.data.xmat[self._pad_body][0::3]  # first column of the row-major matrix
        scene.ink.erase(u, v, scene.surface.yaw(u, x_axis), scene.pad_half)

    # --- task outcome ----------------------------------------------------------------------------
    def peg_tip(self) -> np.ndarray:
        """World position of the peg's actual tip (the floating holder may have pushed it back)."""
        gid = self._peg_geom
        half = self.model.geom_size[gid, 1] + self.model.geom_size[gid, 0]
        return self.data.geom_xpos[gid] + self.data.geom_xmat[gid].reshape(3, 3)[:, 2] * half

    def insertion_depth(self) -> float:
        """Peg tip depth below the hole's top surface while inside the hole's radius, m (0 if not in)."""
        tip = self.peg_tip()
        radial = np.hypot(tip[0] - self.scene.center[0], tip[1] - self.scene.center[1])
        if radial > 0.011:
            return 0.0
        return max(0.0, self.scene.hole_top_z - tip[2])

    def outcome(self) -> dict:
        """The task's result now: erased fraction (the ink model's count, which tests hold within
        0.05 of the paper's image-based rate) or the peg's insertion depth and success."""
        if self.scene.ink is not None:
            return {"erased_fraction": round(self.scene.ink.erased_fraction, 4)}
        depth = self.insertion_depth()
        return {"insertion_depth_mm": round(depth * 1000, 2), "inserted": bool(depth >= INSERTED_MIN_DEPTH_M)}

    # --- rendering -------------------------------------------------------------------------------
    def snapshot(self, into: mujoco.MjData | None = None) -> mujoco.MjData:
        """A copy of the simulation state to render from another thread (`render(data=...)`)."""
        if into is None:
            into = mujoco.MjData(self.model)
        mujoco.mj_copyData(into, self.model, self.data)
        return into

    def render(
        self,
        camera: str = "front",
        show_robot: bool = True,
        size: tuple[int, int] = CAMERA_SIZE,
        data: mujoco.MjData | None = None,
    ) -> np.ndarray:
        """An RGB image (H, W, 3) from a scene camera, `size` = (width, height) up to 480 x 360;
        needs MUJOCO_GL=egl on a headless machine. `data`: a `snapshot()` to render instead of the
        live state (its GL context then lives on the rendering thread)."""
        renderer = self._renderers.get(size)
        if renderer is None:
            renderer = self._renderers[size] = mujoco.Renderer(self.model, size[1], size[0])
            self._ink_uploaded[size] = -1  # a new GL context has the compiled (initial) texture
        ink = self.scene.ink
        if ink is not None:
            if ink.dirty:
                self._ink_version += 1
                ink.dirty = False
            if self._ink_uploaded[size] != self._ink_version:
                # Each renderer has its own GL context: upload into this one, made current first
                # (an upload while another context is current lands in that other one).
                self._upload_ink(renderer)
                self._ink_uploaded[size] = self._ink_version
        opt = mujoco.MjvOption()
        opt.geomgroup[ARM_GROUP] = int(show_robot)
        opt.geomgroup[TOOL_GROUP] = int(show_robot)
        renderer.update_scene(self.data if data is None else data, camera=camera, scene_option=opt)
        return renderer.render().copy()

    def _upload_ink(self, renderer: mujoco.Renderer) -> None:
        tid = self.scene.ink_texture_id
        adr = self.model.tex_adr[tid]
        img = self.scene.ink.texture_rgb()
        self.model.tex_data[adr : adr + img.size] = img.ravel()
        if renderer._gl_context is not None:
            renderer._gl_context.make_current()
        mujoco.mjr_uploadTexture(self.model, renderer._mjr_context, tid)

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()
        self._ink_uploaded.clear()
