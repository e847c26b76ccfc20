"""Noisy rollouts of a refined reference: the IL dataset's episodes (paper §IV-D).

The paper executes the final-stage refined reference with additive Gaussian noise, 10 times per
demonstration for erasing (6x) and 30 times for the peg (10x). White noise on a 50 Hz pose stream
would be a 25 Hz rattle the compliance controller filters anyway, so the noise here is Gaussian
noise low-passed to `cutoff_hz` and rescaled to the requested standard deviation: the reference
wanders smoothly, and the observations the policy is trained on cover poses around the refined path
with the references that lead back to it. `start_sigma_m` adds a Gaussian offset of the start in
the horizontal plane that fades out (cosine) over the first `fade_fraction` of the reference, so
that the data also shows how to reach the path from a displaced start.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from core.refine.sessions import CALIBRATION, Playback, SessionClock, replay_of, sensor_session

if TYPE_CHECKING:
    from core.se3 import PoseTrajectory

# pinocchio (core.se3) and scipy load when noise is drawn: core/config.py, and so `hasten --help`,
# reads the defaults below.


@dataclass(frozen=True)
class RolloutNoise:
    sigma_m: float = 0.001  # std of the smooth position noise, per axis
    sigma_rad: float = 0.005  # std of the smooth rotation noise, per axis
    cutoff_hz: float = 2.0
    start_sigma_m: float = 0.02  # std of the start offset in x and y
    fade_fraction: float = 0.35

    def __post_init__(self) -> None:
        for name in ("sigma_m", "sigma_rad", "start_sigma_m"):
            if getattr(self, name) < 0:
                raise ValueError(f"rollout noise {name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 < self.fade_fraction <= 1.0:
            raise ValueError(f"rollout noise fade_fraction must be in (0, 1], got {self.fade_fraction}")
        if self.cutoff_hz <= 0:
            raise ValueError(f"rollout noise cutoff_hz must be > 0, got {self.cutoff_hz}")


@dataclass(frozen=True)
class RolloutConfig:
    """The rollouts of one refined reference, each setting defined once (the rollouts actor's
    parameters, deploy/sim-rollouts.toml and `hasten demo --with-policy` read these): `count` noisy
    executions of `method`'s final reference at `speed` (0: the highest refined), drawn from `seed`."""

    method: str = "i2rlc"
    speed: float = 0
    count: int = 30  # the paper: 30 for the peg at 10x
    noise: RolloutNoise = field(default_factory=RolloutNoise)
    seed: int = 0
    # The rollouts run in a sitting of their own: a calibration hold before the first and after every
    # `calibrate_every` (the sensor drifts: 0.2 N/min is 0.7 mm in a minute at 300 N/m), and the reference
    # adapted to it from its refinement's sitting (core/refine/sittings.py). 0: no holds, played as refined.
    calibrate_every: int = 10

    def __post_init__(self) -> None:
        if self.count < 1:
            raise ValueError(f"rollouts must be >= 1, got {self.count}")
        if self.speed < 0:
            raise ValueError(f"rollout speed must be >= 0 (0: the highest refined), got {self.speed}")
        if self.calibrate_every < 0:
            raise ValueError(f"rollouts calibrate_every must be >= 0 (0: never), got {self.calibrate_every}")


# The erasing IL dataset (paper §IV-D, 10 rollouts per demonstration at 6x): 20 per demonstrated
# pattern at 6x, wider smooth noise and a smaller, quicker start offset than the peg's.
ERASE_ROLLOUTS = RolloutConfig(speed=6, count=20, noise=RolloutNoise(sigma_m=0.002, start_sigma_m=0.01, fade_fraction=0.15))


def smooth_gaussian(n: int, dims: int, sigma: float, cutoff_hz: float, rate_hz: float, rng: np.random.Generator) -> np.ndarray:
    """(n, dims) zero-mean noise, low-passed (zero-phase 2nd-order Butterworth), std `sigma` per dim."""
    from scipy.signal import butter, filtfilt

    if sigma == 0 or n == 0:
        return np.zeros((n, dims))
    pad = 3 * int(rate_hz / cutoff_hz)
    white = rng.standard_normal((n + 2 * pad, dims))
    wn = min(cutoff_hz / (rate_hz / 2), 0.99)
    b, a = butter(2, wn)
    smooth = filtfilt(b, a, white, axis=0)[pad : pad + n]
    return smooth * (sigma / np.maximum(smooth.std(axis=0), 1e-12))


def noisy_reference(reference: PoseTrajectory, noise: RolloutNoise, rng: np.random.Generator) -> PoseTrajectory:
    """`reference` with smooth noise and a fading start offset drawn from `rng`."""
    import pinocchio as pin

    from core.se3 import PoseTrajectory

    n, rate = len(reference), reference.rate_hz
    dp = smooth_gaussian(n, 3, noise.sigma_m, noise.cutoff_hz, rate, rng)
    dr = smooth_gaussian(n, 3, noise.sigma_rad, noise.cutoff_hz, rate, rng)
    if noise.start_sigma_m > 0:
        offset = np.zeros(3)
        offset[:2] = rng.normal(0.0, noise.start_sigma_m, 2)
        s = np.arange(n) / max(noise.fade_fraction * n, 1.0)
        weight = np.where(s < 1.0, 0.5 * (1 + np.cos(np.pi * np.clip(s, 0, 1))), 0.0)
        dp = dp + weight[:, None] * offset
    rot = np.array([pin.exp3(dr[k]) @ reference.rotations[k] for k in range(n)])
    return PoseTrajectory(reference.positions + dp, rot, rate)


def rollout_playback(clock: SessionClock, method: str, speed: float, number: int, reference: PoseTrajectory) -> Playback:
    """Rollout `number` (1-based) of `method`'s refined reference at `speed`, `reference` its noisy
    copy: in the rollouts' sitting of their own, with that copy's own sensor noise (replay 0)."""
    session = sensor_session("rollout", speed)
    return Playback(method, speed, number, session, 0, clock.start(session, reference.duration_s))


def calibration_playback(clock: SessionClock, speed: float, number: int, hold: PoseTrajectory) -> Playback:
    """The rollouts' `number`-th calibration hold (1-based), in their sitting, with noise of its own."""
    label = "rollout" + CALIBRATION
    session = sensor_session(label, speed)
    return Playback(label, speed, number, session, replay_of(label, number), clock.start(session, hold.duration_s))
