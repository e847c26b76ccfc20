"""A seeded simulated teleoperating person: the human variability of a demonstration.

The scripted demonstrations of core/sim/demos.py are perfect minimum-jerk paths, so two of one task
are identical. A person teleoperating through the leader is not: they press the eraser a little
deeper or shallower each time and let the depth wander while wiping, take more or less time over
each segment, do not follow the ink arc exactly, start the peg from a different place, and their
hand is never quite still. The leader's encoders then quantise what they do. `Operator` is that
model, one frozen set of named parameters and a seed: the same operator (seed included) gives a
bit-identical demonstration, another seed another one. `Operator.ideal()` (or no operator at all)
reproduces the scripted demonstrations exactly.

Parameters (defaults; "assumption" marks an order-of-magnitude choice, not a measurement):

| parameter | default | unit | source / justification |
| --- | --- | --- | --- |
| press_depth_mm | 20 | mm | the scripted demo's depth below the surface (demos.PRESS_DEPTH_M) |
| press_depth_demo_std_mm | 3 | mm | assumption: press set by feel through the force feedback, +-15 % (1) |
| press_depth_wander_mm | 1.5 | mm RMS | assumption: slow drift of a held press over a ~18 s wipe |
| press_depth_wander_hz | 0.2 | Hz | assumption: drift, slower than the 1-3 Hz hand unsteadiness |
| press_depth_limits_mm | (12, 28) | mm | feasibility: the pad stays pressed, the holder's 15 mm travel not exceeded by far (2) |
| segment_time_spread | 0.15 | fraction | assumption: each segment's duration uniform in +-15 % (repeated reaches vary so) |
| jitter_rms_mm | 0.8 | mm RMS, 3-D | assumption: teleoperating hand unsteadiness ~0.5-1 mm (3) |
| jitter_band_hz | (1, 3) | Hz | assumption: the slow unsteadiness band of a hand on a light linkage (3) |
| path_offset_rms_mm | 1.5 | mm RMS | assumption: tracing a drawn line by eye, a person strays ~1-2 mm across it |
| path_offset_hz | 0.15 | Hz | assumption: a slow lateral wander, a few corrections per wipe |
| peg_approach_std_mm | 5 | mm per axis | assumption: where the person happens to start the peg; clipped to +-10 mm |
| peg_align_std_mm | 0.15 | mm per axis | assumption: aligning over the hole by feel (2 mm diametral clearance) |
| peg_align_max_mm | 0.25 | mm | feasibility: with the counts' <= ~0.22 mm, the pushed peg within 0.5 mm of the centre |
| encoder_counts_per_turn | 4096 | counts/turn | Dynamixel X-series 12-bit absolute encoder (emanual.robotis.com); 0: none |

(1) In this simulator (ideal plant) the spread moves the wipe's RMS contact force between 3.0 and
4.5 N over 8 seeds, against 4.0 N scripted. (2) The scripted 20 mm +-8 mm, 2.7 sigma of the
per-demo spread: the pad never lifts while wiping, nor presses far deeper than the script.
(3) Physiological tremor proper is 8-12 Hz and tens of micrometres at the hand, and the
leader's inertia filters it; what moves a teleoperated tool by ~1 mm is the hand's slow unsteadiness
below a few hertz, the band used here.

Simplifications: the hand noise is Gaussian noise band-limited with Butterworth filters (zero
phase: the demonstration is generated whole, offline) and rescaled to its stated RMS, so each
demonstration's RMS is exactly the parameter and only its shape is random. The leader in this
codebase's simulator shares the follower's kinematics (a real leader is a scaled copy); with joint-
space teleoperation the joint angles carry over 1:1, so the quantisation is applied to the follower-
kinematics joints that IK gives for the reference poses, and FK of the quantised joints is what the
follower is asked to do.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pinocchio as pin
from scipy.signal import butter, sosfiltfilt

from core.robot import HOME_Q, Kinematics
from core.se3 import PoseTrajectory

# Independent random streams per source, so that changing one parameter (e.g. the jitter band)
# leaves the other sources' realisations as they were for the same seed.
STREAMS = {"depth": 1, "timing": 2, "jitter": 3, "path": 4, "peg": 5}


@dataclass(frozen=True)
class Operator:
    """A simulated teleoperating person (module docstring: the parameter table and its sources)."""

    seed: int = 0
    press_depth_mm: float = 20.0
    press_depth_demo_std_mm: float = 3.0
    press_depth_wander_mm: float = 1.5
    press_depth_wander_hz: float = 0.2
    press_depth_limits_mm: tuple[float, float] = (12.0, 28.0)
    segment_time_spread: float = 0.15
    jitter_rms_mm: float = 0.8
    jitter_band_hz: tuple[float, float] = (1.0, 3.0)
    path_offset_rms_mm: float = 1.5
    path_offset_hz: float = 0.15
    peg_approach_std_mm: float = 5.0
    peg_align_std_mm: float = 0.15
    peg_align_max_mm: float = 0.25
    encoder_counts_per_turn: int = 4096

    def __post_init__(self) -> None:
        for name in (
            "press_depth_demo_std_mm",
            "press_depth_wander_mm",
            "jitter_rms_mm",
            "path_offset_rms_mm",
            "peg_approach_std_mm",
            "peg_align_std_mm",
            "peg_align_max_mm",
        ):
            if not getattr(self, name) >= 0:
                raise ValueError(f"operator {name} must be >= 0, got {getattr(self, name)}")
        lo, hi = self.press_depth_limits_mm
        if not 0 < lo <= self.press_depth_mm <= hi:
            raise ValueError(f"operator press depth {self.press_depth_mm} mm must lie in its limits {lo}..{hi} mm, above 0")
        if not 0 <= self.segment_time_spread < 0.2:
            # Every segment within +-20 % keeps the whole demonstration within +-20 % of the script.
            raise ValueError(f"operator segment_time_spread must be in [0, 0.2), got {self.segment_time_spread}")
        f_lo, f_hi = self.jitter_band_hz
        if not 0 < f_lo < f_hi < 25.0:
            raise ValueError(f"operator jitter band {self.jitter_band_hz} Hz must be 0 < low < high < 25 Hz (Nyquist at 50 Hz)")
        for name in ("press_depth_wander_hz", "path_offset_hz"):
            if not 0 < getattr(self, name) < 25.0:
                raise ValueError(f"operator {name} must be in (0, 25) Hz, got {getattr(self, name)}")
        if self.encoder_counts_per_turn < 0:
            raise ValueError(f"operator encoder_counts_per_turn must be >= 0 (0: none), got {self.encoder_counts_per_turn}")

    @staticmethod
    def ideal() -> Operator:
        """The scripted demonstration's 'operator': no variability, no quantisation."""
        return Operator(
            press_depth_demo_std_mm=0.0,
            press_depth_wander_mm=0.0,
            segment_time_spread=0.0,
            jitter_rms_mm=0.0,
            path_offset_rms_mm=0.0,
            peg_approach_std_mm=0.0,
            peg_align_std_mm=0.0,
            encoder_counts_per_turn=0,
        )

    def with_seed(self, seed: int) -> Operator:
        return replace(self, seed=seed)

    def rng(self, stream: str) -> np.random.Generator:
        """The seeded generator of one named source of variability."""
        return np.random.default_rng([self.seed, STREAMS[stream]])

    # Draws, each from its own stream (see STREAMS). -----------------------------------------

    def time_scales(self, n_segments: int) -> np.ndarray:
        """Per-segment duration factors, uniform in 1 +- segment_time_spread."""
        u = self.rng("timing").uniform(-1.0, 1.0, n_segments)
        return 1.0 + self.segment_time_spread * u

    def press_depth_m(self, n: int, rate_hz: float) -> np.ndarray:
        """(n,) press depth below the surface in m: the demo's offset plus the slow wander, clipped."""
        rng = self.rng("depth")
        mean_mm = self.press_depth_mm + self.press_depth_demo_std_mm * rng.standard_normal()
        wander = band_limited_noise(n, 1, self.press_depth_wander_mm, (0.0, self.press_depth_wander_hz), rate_hz, rng)[:, 0]
        lo, hi = self.press_depth_limits_mm
        return np.clip(mean_mm + wander, lo, hi) / 1000.0

    def hand_jitter_m(self, n: int, rate_hz: float) -> np.ndarray:
        """(n, 3) band-limited hand noise in m; RMS of its 3-D magnitude = jitter_rms_mm."""
        per_axis_mm = self.jitter_rms_mm / math.sqrt(3.0)
        return band_limited_noise(n, 3, per_axis_mm, self.jitter_band_hz, rate_hz, self.rng("jitter")) / 1000.0

    def path_offset_m(self, n: int, rate_hz: float, dims: int = 1) -> np.ndarray:
        """(n, dims) slow deviation from the intended path in m, RMS path_offset_rms_mm per column."""
        return (
            band_limited_noise(n, dims, self.path_offset_rms_mm, (0.0, self.path_offset_hz), rate_hz, self.rng("path")) / 1000.0
        )

    def peg_offsets_m(self) -> tuple[np.ndarray, np.ndarray]:
        """(start offset (3,), alignment error (2,)) in m: where the peg's approach starts, and how
        far off the hole centre the person aligns and pushes it."""
        rng = self.rng("peg")
        start = np.clip(self.peg_approach_std_mm * rng.standard_normal(3), -10.0, 10.0)
        align = self.peg_align_std_mm * rng.standard_normal(2)
        r = float(np.hypot(*align))
        if r > self.peg_align_max_mm:
            align = align * (self.peg_align_max_mm / r)
        return start / 1000.0, align / 1000.0


def band_limited_noise(
    n: int, dims: int, rms: float, band_hz: tuple[float, float], rate_hz: float, rng: np.random.Generator
) -> np.ndarray:
    """(n, dims) Gaussian noise through a zero-phase 2nd-order Butterworth band-pass (band_hz =
    (low, high) Hz; low 0: low-pass), rescaled so each column's RMS is exactly `rms` (any unit).

    The white noise is drawn with a margin of a few periods of the lowest corner on each side and
    cropped, so the filter's start-up transient is not part of the signal. rms 0 draws nothing."""
    if rms == 0 or n == 0:
        return np.zeros((n, dims))
    lo, hi = band_hz
    nyq = rate_hz / 2
    pad = int(3 * rate_hz / (lo if lo > 0 else hi))
    white = rng.standard_normal((n + 2 * pad, dims))
    if lo > 0:
        sos = butter(2, [lo / nyq, min(hi / nyq, 0.99)], btype="bandpass", output="sos")
    else:
        sos = butter(2, min(hi / nyq, 0.99), output="sos")
    x = sosfiltfilt(sos, white, axis=0)[pad : pad + n]
    return x * (rms / np.maximum(np.sqrt(np.mean(x**2, axis=0)), 1e-300))


def quantise_joints(q: np.ndarray, counts_per_turn: int) -> np.ndarray:
    """Joint angles (rad) rounded to the nearest encoder count of `counts_per_turn` per turn, as the
    leader's encoders read them (count 0 at joint angle 0). Error <= pi / counts_per_turn per joint."""
    q = np.asarray(q, dtype=float)
    if counts_per_turn <= 0:
        return q.copy()
    step = 2 * np.pi / counts_per_turn
    return np.round(q / step) * step


# The 64 ways of rounding six joints each down (0) or up (1) to a neighbouring count.
# Placing by feel, the person aligns across (x, y) and cares less about the height: the peg is
# pushed against the hole's floor through the holder's compliance anyway.
FEEL_WEIGHTS = np.array([1.0, 1.0, 0.25])
_ROUNDINGS = ((np.arange(64)[:, None] >> np.arange(6)) & 1).astype(float)


def quantise_through_encoders(
    reference: PoseTrajectory,
    tcp_offset: pin.SE3 | None,
    counts_per_turn: int,
    q0: np.ndarray = HOME_Q,
    by_feel: np.ndarray | None = None,
) -> tuple[PoseTrajectory, np.ndarray]:
    """The reference as the leader's encoders pass it on: IK of each pose (seeded from the previous
    sample's unquantised solution, the first from `q0`), joints quantised, FK back.

    `by_feel` (T,) bool marks samples where the person positions the tool by feel through the force
    feedback (the peg over and in the hole): there they settle on whichever neighbouring count per
    joint (of the 64 down/up roundings) puts the TCP nearest the intended position (x, y weighted
    above z: FEEL_WEIGHTS), instead of the nearest count per joint.
    Returns the quantised trajectory and the (T, 6) quantised joints."""
    kin = Kinematics(tcp_offset)
    step = 2 * np.pi / counts_per_turn
    q = np.asarray(q0, dtype=float)
    qs = np.empty((len(reference), 6))
    pos = np.empty((len(reference), 3))
    rot = np.empty((len(reference), 3, 3))
    for k in range(len(reference)):
        q = kin.ik(reference.pose(k), q)
        if by_feel is not None and by_feel[k]:
            candidates = (np.floor(q / step) + _ROUNDINGS) * step  # (64, 6)
            # Position rows of the TCP Jacobian: the linear model is exact to ~1 um at 1.5 mrad.
            jac = pin.computeFrameJacobian(kin.model, kin.data, q, kin.tcp_id, pin.LOCAL_WORLD_ALIGNED)[:3]
            moved = (candidates - q) @ jac.T * FEEL_WEIGHTS
            qs[k] = candidates[np.argmin(np.einsum("ij,ij->i", moved, moved))]
        else:
            qs[k] = quantise_joints(q, counts_per_turn)
        m = kin.fk(qs[k])
        pos[k], rot[k] = m.translation, m.rotation
    return PoseTrajectory(pos, rot, reference.rate_hz), qs
