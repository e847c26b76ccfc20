"""Pose trajectories (positions and rotation matrices at a fixed rate, their 6-D form) and the wrench convention."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from core.timing import REFERENCE_RATE_HZ


@dataclass(frozen=True)
class PoseTrajectory:
    """T poses: `positions` (T, 3) in m and `rotations` (T, 3, 3), sampled at `rate_hz`."""

    positions: np.ndarray
    rotations: np.ndarray
    rate_hz: float = REFERENCE_RATE_HZ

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

    def at_speed(self, speed: float) -> PoseTrajectory:
        """The trajectory `speed` times faster, played at the same rate: floor(T / speed) samples, the
        k-th (1-based) taken at k * speed samples of this one. An integer speed keeps every n-th
        sample (`downsample`); a fractional one falls between samples: positions interpolated
        linearly, rotations along the geodesic between the two (R_i exp(a log(R_i^T R_i+1)))."""
        if not speed >= 1:
            raise ValueError(f"speed-up must be >= 1, got {speed}")
        if float(speed).is_integer():
            return self.downsample(int(speed))
        n = int(len(self) // speed)
        at = np.arange(1, n + 1) * float(speed) - 1.0  # 0-based fractional sample index
        i = np.minimum(np.floor(at).astype(int), len(self) - 2)
        a = at - i
        pos = self.positions[i] * (1 - a)[:, None] + self.positions[i + 1] * a[:, None]
        rot = np.array(
            [
                r0 @ pin.exp3(ak * pin.log3(r0.T @ r1))
                for r0, r1, ak in zip(self.rotations[i], self.rotations[i + 1], a, strict=True)
            ]
        ).reshape(n, 3, 3)
        return PoseTrajectory(pos, rot, self.rate_hz)

    def digest(self) -> str:
        """A stable content hash (hex): names a reference for checkpoints and noise seeds."""
        h = hashlib.sha1()
        h.update(np.ascontiguousarray(self.positions, dtype=float).tobytes())
        h.update(np.ascontiguousarray(self.rotations, dtype=float).tobytes())
        return h.hexdigest()

    def noise_run(self, replay: int = 0) -> int:
        """A 32-bit number from the digest: the simulator's noise realisation for playing this
        reference (different references, independent noise; the same one, the same noise).
        `replay` k > 0 names the k-th fresh realisation of the same reference (held-out replays)."""
        base = int(self.digest()[:8], 16)
        if replay == 0:
            return base
        return int(hashlib.sha1(f"{base}/{int(replay)}".encode()).hexdigest()[:8], 16)

    def as_vectors(self) -> np.ndarray:
        """(T, 6): translation and rotation vector (log3), the form ACT and the wire use."""
        rv = np.array([pin.log3(r) for r in self.rotations])
        return np.concatenate([self.positions, rv], axis=1)

    @staticmethod
    def from_vectors(vec: np.ndarray, rate_hz: float = REFERENCE_RATE_HZ) -> PoseTrajectory:
        vec = np.asarray(vec, float)
        return PoseTrajectory(vec[:, :3].copy(), np.array([pin.exp3(w) for w in vec[:, 3:]]), rate_hz)


class WrenchAtTcp:
    """The F/T sensor's wrench moved to the TCP: the one convention of the rig's wrenches.

    The sensor reports the wrench the environment exerts on the tool, force and moment about the
    sensor origin, in sensor axes. FDCC works with it in the compliance frame (the TCP), and the
    follower publishes it with the moment about the TCP, in base axes; the leader's force feedback
    J^T F uses the TCP Jacobian in those axes (LOCAL_WORLD_ALIGNED), so the three agree. Moving the
    point matters when the tool is long and the force lateral: the moment changes by r x F.
    `tcp_offset` / `sensor_offset`: flange -> TCP / flange -> sensor (identity: at the flange)."""

    def __init__(self, tcp_offset: pin.SE3, sensor_offset: pin.SE3 | None = None) -> None:
        tcp_from_sensor = tcp_offset.actInv(sensor_offset if sensor_offset is not None else pin.SE3.Identity())
        self.sensor_to_tcp = tcp_from_sensor.toDualActionMatrix()  # (6, 6) on [force, moment]

    def tcp(self, wrench_sensor: np.ndarray) -> np.ndarray:
        """Moment about the TCP, TCP axes."""
        return self.sensor_to_tcp @ wrench_sensor

    def base(self, wrench_sensor: np.ndarray, rotation_base_tcp: np.ndarray) -> np.ndarray:
        """Moment about the TCP, base axes (what the follower publishes)."""
        w = self.sensor_to_tcp @ wrench_sensor
        return np.concatenate((rotation_base_tcp @ w[:3], rotation_base_tcp @ w[3:]))
