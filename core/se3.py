"""Pose trajectories: positions and rotation matrices sampled at a fixed rate, and their 6-D form."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import pinocchio as pin


@dataclass(frozen=True)
class PoseTrajectory:
    """T poses: `positions` (T, 3) in m and `rotations` (T, 3, 3), sampled at `rate_hz`."""

    positions: np.ndarray
    rotations: np.ndarray
    rate_hz: float = 50.0

    def __post_init__(self) -> None:
        p, r = np.asarray(self.positions), np.asarray(self.rotations)
        if p.ndim != 2 or p.shape[1] != 3 or r.shape != (len(p), 3, 3):
            raise ValueError(f"PoseTrajectory needs positions (T, 3) and rotations (T, 3, 3), got {p.shape} and {r.shape}")
        if not (np.isfinite(p).all() and np.isfinite(r).all()):
            raise ValueError("PoseTrajectory holds non-finite values")

    def __len__(self) -> int:
        return len(self.positions)

    @property
    def duration_s(self) -> float:
        return len(self) / self.rate_hz

    def pose(self, k: int) -> pin.SE3:
        return pin.SE3(self.rotations[k], self.positions[k])

    def downsample(self, n: int) -> PoseTrajectory:
        """The paper's n-fold speed-up: samples n, 2n, ... (1-based), i.e. floor(T/n) of them,
        played at the same rate."""
        if n < 1:
            raise ValueError(f"speed-up must be a positive integer, got {n}")
        idx = np.arange(n - 1, len(self), n)
        return PoseTrajectory(self.positions[idx], self.rotations[idx], self.rate_hz)

    def digest(self) -> str:
        """A stable content hash (hex): names a reference for checkpoints and noise seeds."""
        h = hashlib.sha1()
        h.update(np.ascontiguousarray(self.positions, dtype=float).tobytes())
        h.update(np.ascontiguousarray(self.rotations, dtype=float).tobytes())
        return h.hexdigest()

    def noise_run(self) -> int:
        """A 32-bit number from the digest: the simulator's noise realisation for playing this
        reference (different references, independent noise; the same one, the same noise)."""
        return int(self.digest()[:8], 16)

    def as_vectors(self) -> np.ndarray:
        """(T, 6): translation and rotation vector (log3), the form ACT and the wire use."""
        rv = np.array([pin.log3(r) for r in self.rotations])
        return np.concatenate([self.positions, rv], axis=1)

    @staticmethod
    def from_vectors(vec: np.ndarray, rate_hz: float = 50.0) -> PoseTrajectory:
        vec = np.asarray(vec, float)
        return PoseTrajectory(vec[:, :3].copy(), np.array([pin.exp3(w) for w in vec[:, 3:]]), rate_hz)
