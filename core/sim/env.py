"""The simulated follower: MuJoCo UR5e + task scene + F/T sensor + joint position servos + ink.

One `step()` is one 2 ms control period. What is between the controller and the physics is set by
the rig profile (core/sim/profile.py):

- servos: a command reaches the stiff MuJoCo position actuators after the command latency and
  servoj's transport delay (whole control periods), through a first-order lag (servoj's lookahead
  filter, modelled: UR does not publish it);
- F/T sensor: the wrench the environment exerts on the tool, in the sensor frame, with the tool's
  weight tared out at each scene reset (the UR's payload compensation), white noise, and per
  session a bias and a drift rate (seeded by (seed, session)), bounded by the datasheet accuracy.
  A session is one sitting between zeroings: the demonstration, a playback sweep, one refinement
  run; a scene reset sets the session's clock where its producer says (core.refine.SessionClock:
  the playbacks and resets before it), so the drift goes on across a session's runs;
- ink: cleared under the pad at >= 1 N (ideal) or worn by Preston's law (rig).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco
import numpy as np

from core.fdcc import FdccGains, WrenchFilter
from core.follower import ControllerSettings
from core.ft_filter import OmronFtFilter
from core.robot import JOINT_NAMES
from core.sim.profile import RigProfile, flatten
from core.sim.scenes import ARM_GROUP, CAMERA_SIZE, TOOL_GROUP, Scene
from core.timing import CONTROL_DT, CONTROL_RATE_HZ  # one step() is one control period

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


INSERTED_MIN_DEPTH_M = 0.020  # peg counts as inserted at >= 20 mm inside the 40 mm hole
ERROR_REFRESH_S = 0.05  # the sensor's session error (bias + drift) is recomputed this often
# The footprint is wiped every 4th tick (8 ms): at 10x the pad moves < 2 mm in that time, far less
# than its 24 mm width, and wiping every tick would cost as much as the physics step.
WIPE_EVERY_TICKS = 4


class SimArm:
    """A task scene with its arm, stepped at the control rate."""

    def __init__(self, scene: Scene, profile: RigProfile, noise: FtNoise | None = None) -> None:
        """`profile` sets servos, solver, sensor noise and errors, filter, zeroing and ink law (there is
        no default: every caller names its plant); `noise` replaces the profile's white sensor noise
        and its seed (unit tests of one effect)."""
        self.scene = scene
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        self.profile = profile
        ft = profile.ft
        self.noise = noise or FtNoise(ft.noise_force_std_n, ft.noise_torque_std_nm, profile.seed)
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
        # Servo: commands wait `delay` periods in a ring, then a first-order lag (servoj).
        servo = profile.servo
        self._delay_steps = int(round(servo.total_delay_s / CONTROL_DT))
        self._lag_alpha = 1.0 - float(np.exp(-CONTROL_DT / servo.lag_s)) if servo.lag_s > 0 else 1.0
        self._cmd_ring = np.zeros((self._delay_steps + 1, 6))
        self._cmd_head = 0
        self._servo_q = np.zeros(6)
        # Sensor errors per session.
        self._err_max = np.array([ft.max_error_force_n] * 3 + [ft.max_error_torque_nm] * 3)
        self._bias_std = np.array([ft.bias_force_std_n] * 3 + [ft.bias_torque_std_nm] * 3)
        self._drift_std = np.array([ft.drift_force_std_n_per_min] * 3 + [ft.drift_torque_std_nm_per_min] * 3) / 60.0
        self._sensor_errors = bool(self._bias_std.any() or self._drift_std.any())
        self.session: int | None = None
        self.session_time = 0.0  # s since the session's zeroing
        self._err_now = np.zeros(6)  # the session's error, refreshed every ERROR_REFRESH_S
        self._err_until = -1.0
        self.session_bias = np.zeros(6)
        self.session_drift = np.zeros(6)  # per second
        # Ink: Preston wear needs the pad's slide since the last wipe.
        ink = profile.ink
        self._preston = ink.removal == "preston"
        self._pad_area = ink.pad_length_m * ink.pad_width_m
        self._last_wipe_uv: tuple[float, float] | None = None

    def controller_settings(self, gains: FdccGains | None = None, rate_hz: float = CONTROL_RATE_HZ) -> ControllerSettings:
        """The control tick's settings for this arm, from its profile: the solver's settings on the
        paper's gains (or `gains`), the F/T filter, OMRON's zeroing or none."""
        p = self.profile
        s = p.solver
        base = gains or FdccGains()
        return ControllerSettings(
            tcp_offset=self.scene.tcp_offset,
            gains=replace(base, iterations=s.iterations, first_pose=s.first_pose, ee_mass_at=s.ee_mass_at),
            wrench_filter=OmronFtFilter() if p.ft.filter == "omron" else WrenchFilter(rate_hz=rate_hz),
            zero_each_session=p.ft.zeroing == "omron",
        )

    def plant_parameters(self) -> dict[str, object]:
        """Every profile parameter as this arm uses it (`section.field` -> value; the sensor's white
        noise and seed as drawn, which `noise` may have replaced): what a follower reports of its plant."""
        out = flatten(self.profile)
        out["ft.noise_force_std_n"] = self.noise.force_std_n
        out["ft.noise_torque_std_nm"] = self.noise.torque_std_nm
        out["seed"] = self.noise.seed
        return out

    # --- sessions --------------------------------------------------------------------------------
    def start_session(self, session: int) -> None:
        """A new sitting: the sensor is zeroed now; this session's bias and drift are drawn."""
        self.session = int(session)
        self.session_time = 0.0
        if self._sensor_errors:
            rng = np.random.default_rng([self.noise.seed, 0x5E55, int(session) & 0xFFFFFFFF])
            self.session_bias = self._bias_std * rng.standard_normal(6)
            self.session_drift = self._drift_std * rng.standard_normal(6)
        self._err_until = -1.0

    def sensor_error(self) -> np.ndarray:
        """This session's bias + drift now, bounded by the datasheet accuracy (zero on an ideal sensor)."""
        if not self._sensor_errors:
            return np.zeros(6)
        return np.clip(self.session_bias + self.session_drift * self.session_time, -self._err_max, self._err_max)

    def _current_error(self) -> np.ndarray:
        # Drift moves < 0.01 N in 50 ms: recomputing it every 500 Hz read would cost more than FDCC.
        if not self.session_time < self._err_until:
            self._err_now = self.sensor_error()
            self._err_until = self.session_time + ERROR_REFRESH_S
        return self._err_now

    # --- state -----------------------------------------------------------------------------------
    def reset(self, q: np.ndarray, noise_run: int = 0, session: int | None = None, session_time_s: float | None = None) -> None:
        """Put the arm at `q` at rest, settle the tool, and tare the tool's weight there.

        `session`: the sitting this run belongs to (None: the current one, or session 0 at first);
        a new one draws its sensor bias and drift. `session_time_s`: the time since that session's
        zeroing (what the drift has had; the producer keeps it, `core.refine.SessionClock`); None:
        0, the session's start. Either way a run does not depend on what this arm did before (a
        restarted follower gives the same run); between resets the clock runs with the steps.

        `noise_run` picks the sensor-noise realisation of this run: a real sensor's noise differs
        from run to run, and noise that repeated exactly would be a disturbance an iterative
        learner could learn away (it favoured the method with more iterations at one speed).
        The same (seed, run) gives the same noise, so runs stay reproducible."""
        if session is None:
            session = 0 if self.session is None else self.session
        if session != self.session:
            self.start_session(session)
        self.session_time = 0.0 if session_time_s is None else float(session_time_s)
        self._err_until = -1.0
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self._qadr] = q
        self.data.ctrl[:6] = q
        self._cmd_ring[:] = q
        self._servo_q = np.array(q, dtype=float)
        self._last_wipe_uv = None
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

    def wrench(self) -> np.ndarray:
        """What the F/T sensor reports: tared, noisy, biased, sensor frame (force N, torque Nm)."""
        if self._sensor_errors:
            return self._noisy_wrench() + self._current_error()
        return self._noisy_wrench()

    def zeroing_wrenches(self, n: int) -> np.ndarray:
        """The `n` readings the session's zeroing took, at rest: the sensor's noise, not the
        session's error (the bias is by definition what the datasheet's accuracy leaves after
        zeroing; the drift starts from zero there). Drawn from (seed, session) alone: the zeroing
        is a fact of the session, the same whichever run asks (a restarted follower included)."""
        rng = np.random.default_rng([self.noise.seed, 0x2E50, int(self.session or 0) & 0xFFFFFFFF])
        noise = self._noise_std * rng.standard_normal((n, 6))
        return noise + (self._raw_wrench() - self._tare)

    def _noisy_wrench(self) -> np.ndarray:
        if self._noise_block is None:
            return self._raw_wrench() - self._tare
        if self._noise_next == len(self._noise_block):
            # noise minus tare, so a reading is one subtraction
            self._noise_block = self._noise_std * self._rng.standard_normal((4096, 6)) - self._tare
            self._noise_next = 0
        w = self._noise_block[self._noise_next] - self.data.sensordata[self._ft_adr : self._ft_adr + 6]
        self._noise_next += 1
        return w

    # --- stepping --------------------------------------------------------------------------------
    def command(self, q_cmd: np.ndarray) -> None:
        """The joint command of this period; it reaches the actuators after the servo's delay."""
        if self._delay_steps == 0 and self._lag_alpha == 1.0:
            self.data.ctrl[:6] = q_cmd
            return
        self._cmd_ring[self._cmd_head] = q_cmd
        self._cmd_head = (self._cmd_head + 1) % len(self._cmd_ring)
        target = self._cmd_ring[self._cmd_head]  # the command of `delay` periods ago
        self._servo_q += self._lag_alpha * (target - self._servo_q)
        self.data.ctrl[:6] = self._servo_q

    def step(self) -> None:
        """Advance one control period; wipe ink under the pad."""
        for _ in range(PHYSICS_STEPS_PER_CONTROL):
            mujoco.mj_step(self.model, self.data)
        self.time += CONTROL_DT
        self.session_time += CONTROL_DT
        self._tick += 1
        if self._touch_adr >= 0 and self._tick % WIPE_EVERY_TICKS == 0:
            force = self.data.sensordata[self._touch_adr]
            if self._preston:
                self._wear(force)
            elif force >= self.profile.ink.min_force_n:
                self._wipe()

    def _pad_on_surface(self) -> tuple[float, float, float]:
        scene = self.scene
        u, v, _ = scene.surface.project(self.data.xpos[self._pad_body])
        x_axis = self.data.xmat[self._pad_body][0::3]  # first column of the row-major matrix
        return u, v, scene.surface.yaw(u, x_axis)

    def _wipe(self) -> None:
        u, v, yaw = self._pad_on_surface()
        self.scene.ink.erase(u, v, yaw, self.scene.pad_half)

    def _wear(self, force: float) -> None:
        """Preston: thickness k (p - p0) ds off the cells under the pad, p the mean pad pressure,
        ds the pad's slide over the board since the last wipe (a pad that presses without sliding,
        or skims below p0, removes nothing)."""
        if force <= 0.0:
            self._last_wipe_uv = None  # lifted: the next touch-down starts a new slide
            return
        u, v, yaw = self._pad_on_surface()
        last = self._last_wipe_uv
        self._last_wipe_uv = (u, v)
        if last is None:
            return
        ink = self.profile.ink
        over = force / self._pad_area - ink.pressure_threshold_pa
        if over <= 0.0:
            return
        ds = float(np.hypot(u - last[0], v - last[1]))
        self.scene.ink.wear(u, v, yaw, self.scene.pad_half, ink.preston_k_per_pa_m * over * ds)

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
