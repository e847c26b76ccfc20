"""Forward Dynamics Compliance Control (FDCC), after FZI's `cartesian_compliance_controller`.

Per control cycle (shared/notes/fdcc-irlc.md §1.3-1.8):

    q_sim <- q_meas                                  (positions re-synchronised, velocity kept)
    repeat `iterations` times:
        e      = [p_ref - p, log3(R_ref R^T)]        (each part clamped to 1 m / 1 rad)
        F_net  = K_B e + F_sensor,B                  (K in the compliance frame, rotated to base)
        u      = error_scale * (Kp F_net + Kd dF_net/dt_int)
        qdd    = H^-1 J^T u                          (virtual model: point link masses, 1 kg EE)
        q_sim  = q_sim + v_sim dt_int ;  v_sim = damping * (v_sim + qdd dt_int)
    command q_sim to the joint position servos

Two backends compute the same cycle: "compiled" (default) runs all iterations in one numba call
(`core.fdcc_kernel`: ~3 us per step with 1 iteration, ~9 us with 10), "pinocchio" calls
`pin.computeFrameJacobian` and `pin.aba` per iteration (~16 us each) and is the reference the
kernel is tested against (tests/test_fdcc_kernel.py: equal to ~1e-12).

Deliberate differences from the reference implementation, and why:
- By default (`FdccGains.first_pose="measured"`) the pose error of the first iteration uses FK of
  the freshly synchronised q_meas, not the stale FK of the previous cycle's q_sim (§1.3): FK is
  computed anyway for the Jacobian, and the stale pose is an artefact of KDL caching, not part of
  the method. `first_pose="commanded"` reproduces FZI (the Jacobian, inertia and frame rotations
  of that iteration stay at q_meas, as there).
- By default (`ee_mass_at="tcp"`) the virtual 1 kg end effector sits at the TCP; FZI puts it at
  `end_effector_link`, which OMRON's configs set to the flange (`ee_mass_at="flange"`).
- The compliance frame and the Jacobian's reference point are both the TCP (C = E for the wrench),
  so the moment reference-point caveat of §1.13.6 vanishes; `ee_mass_at` moves only the mass.
- `reset()` clears the virtual velocity; callers use it on a protective stop or a watchdog hold,
  where the reference code would let the kept velocity push the arm on release (sim-pitfalls §5).
  After a reset the D term starts from the first net wrench it sees, so a restart in contact does
  not differentiate a jump from zero.
- The F/T wrench is low-pass filtered before the controller (2nd-order Butterworth, 10 Hz at
  500 Hz), as OMRON SINIC X does upstream of the FZI controller (§1.6); FZI itself filters nothing.
  The filter is a separate object so that a setup with its own filter can pass wrenches through.

Conventions: `F_sensor` is the wrench the environment exerts on the tool, expressed in the F/T
sensor frame S (force first). Gains follow the paper's table, with `error_scale` folded in (1.0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.signal import butter

from core import fdcc_kernel
from core.robot import FLANGE_FRAME, TCP_FRAME, load_pinocchio_model
from core.se3 import WrenchAtTcp
from core.timing import CONTROL_RATE_HZ

FIRST_POSES = ("measured", "commanded")
EE_MASS_PLACES = ("tcp", "flange")
BACKENDS = ("compiled", "pinocchio")


@dataclass(frozen=True)
class FdccGains:
    """FDCC parameters; defaults are the paper's table (Kc, Kp, Kd) and FZI's solver defaults."""

    stiffness: tuple[float, ...] = (300.0, 300.0, 300.0, 100.0, 100.0, 100.0)  # N/m, Nm/rad in C
    p: tuple[float, ...] = (0.0252, 0.0252, 0.0252, 0.36, 0.36, 0.36)  # base axes
    d: tuple[float, ...] = (0.0072,) * 6  # base axes, on the net wrench
    error_scale: float = 1.0
    iterations: int = 1
    link_mass: float = 0.1  # kg, virtual point mass of each moving link
    dt_internal: float = 0.02  # s, FZI's hard-coded internal period
    velocity_damping: float = 0.9  # FZI's 10 % damping per internal step
    max_distance: float = 1.0  # m, pose error clamp
    max_angle: float = 1.0  # rad, pose error clamp
    # Pose of the first iteration's error: FK of q_meas ("measured") or, as FZI's cached KDL pose,
    # of the previous cycle's command ("commanded"; after reset() that is the reset q).
    first_pose: str = "measured"
    # Where the virtual 1 kg / unit-inertia end effector sits: "tcp" or, as FZI with OMRON's
    # end_effector_link = tool0, "flange".
    ee_mass_at: str = "tcp"

    def __post_init__(self) -> None:
        for name in ("stiffness", "p", "d"):
            values = getattr(self, name)
            if len(values) != 6 or not all(np.isfinite(values)) or min(values) < 0:
                raise ValueError(f"FdccGains.{name} must be 6 finite non-negative numbers, got {values!r}")
        if self.iterations < 1:
            raise ValueError(f"FdccGains.iterations must be >= 1, got {self.iterations}")
        if not 0.0 < self.velocity_damping <= 1.0:
            raise ValueError(f"FdccGains.velocity_damping must be in (0, 1], got {self.velocity_damping}")
        if self.first_pose not in FIRST_POSES:
            raise ValueError(f"FdccGains.first_pose must be one of {FIRST_POSES}, got {self.first_pose!r}")
        if self.ee_mass_at not in EE_MASS_PLACES:
            raise ValueError(f"FdccGains.ee_mass_at must be one of {EE_MASS_PLACES}, got {self.ee_mass_at!r}")


class WrenchFilter:
    """Butterworth low-pass on a 6-D wrench, one sample at a time.

    scipy designs the filter; the per-sample update is one small matrix product on the stacked
    [input; state] rows (direct form II transposed), since `scipy.signal.lfilter` per 500 Hz sample
    costs more than the whole controller.
    """

    def __init__(self, cutoff_hz: float = 10.0, rate_hz: float = CONTROL_RATE_HZ, order: int = 2) -> None:
        if not 0 < cutoff_hz < rate_hz / 2:
            raise ValueError(f"cutoff_hz must be in (0, {rate_hz / 2}), got {cutoff_hz}")
        b, a = butter(order, cutoff_hz, fs=rate_hz)
        b, a = b / a[0], a / a[0]
        self.order = order
        # rows of [y, z_0', ..., z_{order-1}'] as a linear map of [x, z_0, ..., z_{order-1}]:
        # y = b0 x + z0 ;  z_k' = b_{k+1} x + z_{k+1} - a_{k+1} y  (z_order = 0)
        step = np.zeros((order + 1, order + 1))
        step[0, 0], step[0, 1] = b[0], 1.0
        for k in range(order):
            step[k + 1, 0] = b[k + 1] - a[k + 1] * b[0]
            step[k + 1, 1] = -a[k + 1]
            if k + 2 <= order:
                step[k + 1, k + 2] = 1.0
        self._step = step
        self._b, self._a = b, a
        self._buf = np.zeros((order + 1, 6))  # [x; z_0; ...]
        self._primed = False

    def reset(self, wrench: np.ndarray | None = None) -> None:
        """Start from steady state at `wrench` (zero if None), so the output does not ring."""
        w = np.zeros(6) if wrench is None else np.asarray(wrench, dtype=float)
        # Steady-state DF2T state for a constant input w: z_k = sum_{j>k} (b_j - a_j) w.
        for k in range(self.order):
            self._buf[k + 1] = (self._b[k + 1 :] - self._a[k + 1 :]).sum() * w
        self._primed = True

    def __call__(self, wrench: np.ndarray) -> np.ndarray:
        if not self._primed:
            self.reset(wrench)
        buf = self._buf
        buf[0] = wrench
        out = self._step @ buf
        buf[1:] = out[1:]
        return out[0]


@dataclass
class FdccState:
    q: np.ndarray
    v: np.ndarray
    prev_net_wrench: np.ndarray | None = None  # None: the D term starts from the first net wrench


class Fdcc:
    """The controller. Build once per tool; call `step` every control cycle."""

    def __init__(
        self,
        tcp_offset: pin.SE3,
        sensor_offset: pin.SE3 | None = None,
        gains: FdccGains | None = None,
        backend: str = "compiled",
    ) -> None:
        """`tcp_offset`: flange -> TCP (= end effector and compliance frame).
        `sensor_offset`: flange -> F/T sensor frame S (identity: the sensor sits at the flange).
        `backend`: "compiled" (numba kernel, the default) or "pinocchio" (the reference)."""
        if backend not in BACKENDS:
            raise ValueError(f"Fdcc backend must be one of {BACKENDS}, got {backend!r}")
        self.backend = backend
        self.gains = gains or FdccGains()
        g = self.gains
        self.model = self._virtual_model(tcp_offset, g.link_mass, g.ee_mass_at)
        self.data = self.model.createData()
        self.tcp_id = self.model.getFrameId(TCP_FRAME)
        self.lower = self.model.lowerPositionLimit.copy()
        self.upper = self.model.upperPositionLimit.copy()
        # Static sensor -> compliance frame transform, as FZI's setFtSensorReferenceFrame; both hang
        # on the flange here, so it does not depend on q.
        self._wrench_s_to_c = WrenchAtTcp(tcp_offset, sensor_offset).sensor_to_tcp  # KDL Frame * Wrench
        self._k = np.array(g.stiffness, dtype=float)
        self._isotropic = bool(np.all(self._k[:3] == self._k[0]) and np.all(self._k[3:] == self._k[3]))
        self._commanded_first_pose = g.first_pose == "commanded"
        self._rot6 = np.zeros((6, 6))
        self._zero_v = np.zeros(self.model.nv)
        self._clamp_check_sq = min(g.max_distance, g.max_angle) ** 2
        self._p = np.array(g.p) * g.error_scale
        self._d = np.array(g.d) * g.error_scale / g.dt_internal
        self._p_plus_d = self._p + self._d
        self._damped_dt = g.velocity_damping * g.dt_internal
        self.state: FdccState | None = None
        self.measured_pose = np.eye(4)  # homogeneous TCP pose at the last step's q_meas
        if backend == "compiled":
            # The geometry comes from the same virtual model the reference uses (ValueError if the
            # kernel cannot represent it), the gains from the values precomputed above.
            self._chain = fdcc_kernel.chain_from_model(self.model, self.tcp_id)
            self._ctrl = fdcc_kernel.controller_params(
                self._k,
                self._p_plus_d,
                self._d,
                self._wrench_s_to_c,
                g.dt_internal,
                g.velocity_damping,
                self._damped_dt,
                g.max_distance,
                g.max_angle,
                self._clamp_check_sq,
                g.iterations,
                self._isotropic,
                self._commanded_first_pose,
            )
            self._zero6 = np.zeros(6)
            self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) now, not in the first control cycle, where a
        seconds-long compile would stall a real arm's command stream."""
        q = np.clip(np.zeros(self.model.nq), self.lower, self.upper)
        pose = self.tcp_pose(q)
        z = self._zero6
        fdcc_kernel.fdcc_cycle(
            self._chain, self._ctrl, q, q, z, z, False, pose.translation.copy(), pose.rotation.copy(), z,
            np.empty(18), np.empty((4, 4)),
        )  # fmt: skip

    @staticmethod
    def _virtual_model(tcp_offset: pin.SE3, link_mass: float, ee_mass_at: str = "tcp") -> pin.Model:
        """FZI's generic model (§1.8): each moving link a point mass at its joint origin, the end
        effector a 1 kg body with unit rotational inertia at the TCP (or the flange), no gravity."""
        model = load_pinocchio_model(tcp_offset)
        model.gravity = pin.Motion.Zero()
        model.armature[:] = 0.0  # the MJCF's rotor inertia belongs to the real arm, not the virtual one
        for jid in range(1, model.njoints):
            model.inertias[jid] = pin.Inertia(link_mass, np.zeros(3), 1e-6 * np.eye(3))
        ee = model.frames[model.getFrameId(TCP_FRAME if ee_mass_at == "tcp" else FLANGE_FRAME)]
        model.inertias[ee.parentJoint] = model.inertias[ee.parentJoint] + ee.placement.act(
            pin.Inertia(1.0, np.zeros(3), np.eye(3))
        )
        return model

    def reset(self, q: np.ndarray) -> None:
        """(Re)start at the measured configuration with zero virtual velocity."""
        self.state = FdccState(q=np.array(q, dtype=float), v=np.zeros(len(q)))

    def tcp_pose(self, q: np.ndarray) -> pin.SE3:
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.tcp_id].copy()

    def step(self, q_meas: np.ndarray, p_ref: np.ndarray, r_ref: np.ndarray, wrench_s: np.ndarray) -> np.ndarray:
        """One control cycle. Returns the joint position command.

        `p_ref`, `r_ref`: TCP reference position (m) and rotation matrix in the base frame.
        `wrench_s`: environment wrench on the tool in the sensor frame (filtered upstream).
        """
        if self.state is None:
            self.reset(q_meas)
        if self.backend == "compiled":
            return self._step_compiled(q_meas, p_ref, r_ref, wrench_s)
        return self._step_pinocchio(q_meas, p_ref, r_ref, wrench_s)

    def _step_compiled(self, q_meas: np.ndarray, p_ref: np.ndarray, r_ref: np.ndarray, wrench_s: np.ndarray) -> np.ndarray:
        st = self.state
        prev = st.prev_net_wrench
        out = np.empty(18)  # fresh every cycle: callers may keep the last command (state.q)
        pose = np.empty((4, 4))
        # One dtype and layout, so numba never compiles a second specialisation mid-run.
        fdcc_kernel.fdcc_cycle(
            self._chain,
            self._ctrl,
            np.ascontiguousarray(q_meas, dtype=np.float64),
            st.q,
            st.v,
            self._zero6 if prev is None else prev,
            prev is not None,
            np.ascontiguousarray(p_ref, dtype=np.float64),
            np.ascontiguousarray(r_ref, dtype=np.float64),
            np.ascontiguousarray(wrench_s, dtype=np.float64),
            out,
            pose,
        )
        st.q, st.v, st.prev_net_wrench = out[:6], out[6:12], out[12:]
        self.measured_pose = pose
        return st.q

    def _step_pinocchio(self, q_meas: np.ndarray, p_ref: np.ndarray, r_ref: np.ndarray, wrench_s: np.ndarray) -> np.ndarray:
        g = self.gains
        model, data, st = self.model, self.data, self.state
        if self._commanded_first_pose:
            # FZI's KDL pose is refreshed at the end of each solver iteration only: the first error
            # of this cycle is taken from FK of the previous cycle's command.
            pin.forwardKinematics(model, data, st.q)
            cached_pose = pin.updateFramePlacement(model, data, self.tcp_id).homogeneous.copy()
        q = q_meas  # position re-sync (not mutated: q is rebound below); st.v is kept
        v = st.v
        wrench_c = self._wrench_s_to_c @ wrench_s
        dt = g.dt_internal
        rot6 = self._rot6
        for _ in range(g.iterations):
            # One call: forward kinematics, the TCP placement and its Jacobian (base axes, TCP origin).
            jac = pin.computeFrameJacobian(model, data, q, self.tcp_id, pin.LOCAL_WORLD_ALIGNED)
            pose = data.oMf[self.tcp_id].homogeneous
            if _ == 0:
                self.measured_pose = pose.copy()  # TCP at q_meas, for callers that need it too
            rot = pose[:3, :3]
            err_pose = cached_pose if _ == 0 and self._commanded_first_pose else pose
            # Pose error in base axes, each part clamped as FZI does.
            err = np.concatenate((p_ref - err_pose[:3, 3], pin.log3(r_ref @ err_pose[:3, :3].T)))
            if err @ err > self._clamp_check_sq:  # rare: only then look at each part
                dist = math.sqrt(err[:3] @ err[:3])
                if dist > g.max_distance:
                    err[:3] *= g.max_distance / dist
                angle = math.sqrt(err[3:] @ err[3:])
                if angle > g.max_angle:
                    err[3:] *= g.max_angle / angle
            # Spring in the compliance frame (= TCP, at the current q even when the error is
            # "commanded", as FZI's displayInBaseLink) plus the sensed wrench there, rotated to base.
            rot6[:3, :3] = rot
            rot6[3:, 3:] = rot
            if self._isotropic:  # R diag(k) R^T = k I per block: no need to rotate the error
                net = self._k * err + rot6 @ wrench_c
            else:
                net = rot6 @ (self._k * (rot6.T @ err) + wrench_c)
            if st.prev_net_wrench is None:  # (re)start: no derivative kick from a stale zero
                st.prev_net_wrench = net
            u = self._p_plus_d * net - self._d * st.prev_net_wrench  # Kp F + Kd (F - F_prev)/dt
            st.prev_net_wrench = net
            # qdd = H^-1 J^T u: ABA with zero velocity and zero gravity is exactly that, and
            # cheaper than forming H (crba) and solving.
            qdd = pin.aba(model, data, q, self._zero_v, jac.T @ u)
            q = q + v * dt  # explicit Euler with the old velocity, as the reference
            v = g.velocity_damping * v + self._damped_dt * qdd
            np.minimum(np.maximum(q, self.lower, out=q), self.upper, out=q)  # joint limits
        st.q, st.v = q, v
        return q
