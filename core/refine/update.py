"""The update maths of refinement: the IRLC update (paper eq. for U_t), its lead-compensated form,
the lag it compensates, the I2RLC warm start's subsampling, and corrections (what refinement added to
the demonstration's reference) moved between speeds. Pure functions of trajectories."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from core.se3 import PoseTrajectory


def irlc_update(reference: PoseTrajectory, measured: PoseTrajectory, desired: PoseTrajectory, gain: float) -> PoseTrajectory:
    """U_t = Tref_t exp(l log(T_t^-1 That_t)) for every t (all three of one length): the paper's update,
    `lead_update` with no lead."""
    if not 0.0 < gain <= 1.0:
        raise ValueError(f"learning gain must be in (0, 1], got {gain}")
    return lead_update(reference, measured, desired, gain, 0)


def subsample_to(traj: PoseTrajectory, length: int) -> PoseTrajectory:
    """Uniform subsampling to `length` samples (the I2RLC warm start), keeping the first and last."""
    if length < 1 or length > len(traj):
        raise ValueError(f"cannot subsample {len(traj)} samples to {length}")
    idx = np.round(np.linspace(0, len(traj) - 1, length)).astype(int)
    return PoseTrajectory(traj.positions[idx], traj.rotations[idx], traj.rate_hz)


def measure_lag(reference: PoseTrajectory, measured: PoseTrajectory, max_lag: int = 25) -> int:
    """The samples by which `measured` trails `reference`: the shift L that best aligns the measured
    velocity at t + L with the reference's at t (normalised correlation of the 3-D velocities over
    the whole playback). The servo, the controller and FDCC's compliance delay the arm by a roughly
    fixed time, so in samples of the 50 Hz playback the lag is the same at every speed."""
    vr = np.diff(reference.positions, axis=0)
    vm = np.diff(measured.positions, axis=0)
    n = min(len(vr), len(vm))
    best, best_score = 0, -np.inf
    for lag in range(0, min(max_lag, n - 2) + 1):
        a, b = vr[: n - lag], vm[lag:n]
        denom = float(np.linalg.norm(a) * np.linalg.norm(b))
        score = float(np.sum(a * b)) / denom if denom > 0 else -np.inf
        if score > best_score:
            best, best_score = lag, score
    return best


def lead_update(
    reference: PoseTrajectory,
    measured: PoseTrajectory,
    desired: PoseTrajectory,
    gain: float,
    lag: int,
    learn_below_hz: float | None = None,
) -> PoseTrajectory:
    """The IRLC update with the error taken `lag` samples ahead: U_t = Tref_t exp(l log(T_{t+L}^-1
    That_{t+L})) (the last sample's error past the end). The arm's error at t + L is what the
    reference at t caused; the paper's update (lag 0) corrects the sample that could not have caused it."""
    if not (len(reference) == len(measured) == len(desired)):
        raise ValueError(
            f"IRLC update needs equal lengths, got reference {len(reference)}, measured {len(measured)}, desired {len(desired)}"
        )
    if gain <= 0.0:
        raise ValueError(f"learning gain must be > 0, got {gain}")
    if lag < 0:
        raise ValueError(f"lag must be >= 0 samples, got {lag}")
    n = len(reference)
    errors = np.array([pin.log6(measured.pose(k).actInv(desired.pose(k))).vector for k in range(n)])
    if learn_below_hz is not None:
        errors = low_pass(errors, learn_below_hz, reference.rate_hz)
    ahead = np.minimum(np.arange(n) + lag, n - 1)
    pos = np.empty_like(reference.positions)
    rot = np.empty_like(reference.rotations)
    for t in range(n):
        u = reference.pose(t) * pin.exp6(gain * errors[int(ahead[t])])
        pos[t], rot[t] = u.translation, u.rotation
    return PoseTrajectory(pos, rot, reference.rate_hz)


LOW_PASS_ORDER = 4


def low_pass(signal: np.ndarray, cutoff_hz: float, rate_hz: float) -> np.ndarray:
    """(T, k) `signal` without its content above `cutoff_hz`: a zero-phase Butterworth (scipy's
    sosfiltfilt, forward and back, so nothing is delayed)."""
    from scipy.signal import butter, sosfiltfilt

    if not 0.0 < cutoff_hz < rate_hz / 2:
        raise ValueError(f"low-pass cutoff must be in (0, {rate_hz / 2}) Hz at {rate_hz} Hz, got {cutoff_hz}")
    sos = butter(LOW_PASS_ORDER, cutoff_hz, fs=rate_hz, output="sos")
    if len(signal) < 2:
        return signal
    return sosfiltfilt(sos, signal, axis=0, padlen=min(3 * (2 * len(sos) + 1), len(signal) - 1))


def correction_of(reference: PoseTrajectory, anchor: PoseTrajectory) -> np.ndarray:
    """(T, 6): log6(anchor_t^-1 reference_t), what refinement added to the demonstration's reference."""
    return np.array([pin.log6(anchor.pose(t).actInv(reference.pose(t))).vector for t in range(len(anchor))])


def with_correction(anchor: PoseTrajectory, correction: np.ndarray) -> PoseTrajectory:
    """anchor_t exp6(correction_t): the inverse of `correction_of`."""
    poses = [anchor.pose(t) * pin.exp6(correction[t]) for t in range(len(anchor))]
    return PoseTrajectory(np.array([q.translation for q in poses]), np.array([q.rotation for q in poses]), anchor.rate_hz)


def resample_correction(correction: np.ndarray, length: int) -> np.ndarray:
    """A correction over a playback's normalised time [0, 1], linearly interpolated to `length` samples."""
    src = np.linspace(0.0, 1.0, len(correction))
    dst = np.linspace(0.0, 1.0, length)
    return np.stack([np.interp(dst, src, correction[:, j]) for j in range(correction.shape[1])], axis=1)
