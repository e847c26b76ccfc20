"""A refined reference in another sitting: the calibration hold and the adaptation it gives.

Every sitting zeroes the F/T sensor anew and carries its own bias (and drift since). FDCC at rest in
free space sits where its stiffness balances the wrench it measures, x = r - K^-1 b: the sensor's
error b moves the tool by K^-1 b (1 N at the paper's 300 N/m: 3.3 mm), and in contact it changes the
force by as much. A refined reference has learned its sitting's b along with the arm's lag, so
replayed in another sitting it misses by the difference.

The follower can observe that difference without knowing b: hold a fixed reference r0 in free
space for `CALIBRATION_S` and the measured pose settles at x0 = r0 exp(-offset); the offset
log6(x0^-1 r0) (the tool's frame, as the sensor's bias is) is K^-1 b of the sitting, the tool's
weight and everything else the same. A refinement ends with one such hold in its own sitting (the
reference carries that offset, `reference_offset`); a new sitting starts with one, and the reference
is played there as r_t exp(offset_new - offset_ref) (`adapt`): where FDCC is linear, the same pose
in free space and the same true force in contact as in the sitting it was refined in. The hold is a
playback of a constant reference: it runs through the actors, on hardware as in simulation.

Pure: the hold to play, the offset of what was measured, the adapted reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from core.refine.settings import CALIBRATION_S, CALIBRATION_SETTLED_S
from core.se3 import PoseTrajectory


@dataclass(frozen=True)
class SittingOffset:
    """A sitting's free-space rest offset at a pose: `offset` (6,) log6(x^-1 r) in the tool frame
    (m, rad) and the `spread_m` of its position samples (the sensor's noise, or an arm not at rest)."""

    offset: np.ndarray
    spread_m: float

    def as_json(self) -> dict:
        return {"offset": [round(float(v), 7) for v in self.offset], "spread_m": round(self.spread_m, 7)}

    @staticmethod
    def from_json(raw: dict) -> SittingOffset:
        try:
            offset = np.asarray(raw["offset"], float)
        except (TypeError, ValueError):
            offset = np.zeros(0)
        if offset.shape != (6,) or not np.all(np.isfinite(offset)):
            raise ValueError(f"offset: a sitting offset is 6 finite numbers (m, rad), got {raw['offset']!r}")
        return SittingOffset(offset, float(raw.get("spread_m", 0.0)))


def calibration_hold(pose: pin.SE3, rate_hz: float, seconds: float = CALIBRATION_S) -> PoseTrajectory:
    """The hold to play: `pose` (in free space: the demonstration's start) for `seconds`."""
    n = int(round(seconds * rate_hz))
    if n < 2:
        raise ValueError(f"a calibration hold needs at least 2 samples, got {seconds} s at {rate_hz} Hz")
    positions = np.repeat(np.asarray(pose.translation, float)[None], n, axis=0)
    rotations = np.repeat(np.asarray(pose.rotation, float)[None], n, axis=0)
    return PoseTrajectory(positions, rotations, rate_hz)


def rest_offset(hold: PoseTrajectory, measured: PoseTrajectory, settled_after_s: float = CALIBRATION_SETTLED_S) -> SittingOffset:
    """The offset the sitting shows at the held pose: the mean of log6(x_t^-1 r) over the measured
    samples after `settled_after_s`. ValueError if the hold was cut short (a stop) before that."""
    start = int(round(settled_after_s * hold.rate_hz))
    n = min(len(hold), len(measured))
    if n - start < 2:
        raise ValueError(f"a calibration hold measured {len(measured)} samples, fewer than it settles in ({start} + 2)")
    r = hold.pose(0)
    errors = np.array([pin.log6(measured.pose(t).actInv(r)).vector for t in range(start, n)])
    spread = float(np.linalg.norm(errors[:, :3].std(axis=0)))
    return SittingOffset(errors.mean(axis=0), spread)


def adapt(reference: PoseTrajectory, new: SittingOffset, refined_in: SittingOffset) -> PoseTrajectory:
    """`reference` (refined in the sitting of `refined_in`) for the sitting of `new`: each pose
    moved by the difference of the two offsets in its own frame (the sensor's frame turns with the tool)."""
    delta = pin.exp6(np.asarray(new.offset, float) - np.asarray(refined_in.offset, float))
    poses = [reference.pose(t) * delta for t in range(len(reference))]
    return PoseTrajectory(np.array([p.translation for p in poses]), np.array([p.rotation for p in poses]), reference.rate_hz)
