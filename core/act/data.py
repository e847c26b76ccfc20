"""Training data for ACT: episodes of (observation, reference) per 50 Hz tick, normalisation, chunks.

An episode holds, for every tick t of a rollout:
    image[t]   RGB (H, W, 3) uint8, the camera at the end of tick t
    pose[t]    follower TCP at the end of tick t: translation (m) + rotation vector (rad)
    wrench[t]  filtered F/T wrench on the tool at the end of tick t, base axes (N, Nm)
    action[t]  the pose reference commanded at tick t, same 6-D form
A training sample at t pairs the observation of t with the chunk action[t+1 : t+1+k] (the next k
references, what the policy must command after seeing t), padded past the episode's end.

Rotation vectors are taken relative to a fixed origin rotation R0 (the first pose of the dataset):
the tool points down, which is a rotation by exactly pi from the base frame, where the rotation
vector flips sign; relative to R0 the values stay near zero and continuous.

Pure: the dataset's folder (data.npz, stats.json, info.json) is core/io/datasets.py's.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

STD_FLOOR = 1e-3  # a feature that barely varies is not blown up by normalisation


def pose_features(positions: np.ndarray, rotations: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(T, 6) translation + rotation vector of R0^T R."""
    rv = np.array([pin.log3(origin.T @ r) for r in rotations]).reshape(-1, 3)
    return np.concatenate([np.asarray(positions, float).reshape(-1, 3), rv], axis=1)


def pose_from_features(vec: np.ndarray, origin: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `pose_features` for one 6-vector: (position, rotation matrix)."""
    return np.asarray(vec[:3], float), origin @ pin.exp3(np.asarray(vec[3:6], float))


@dataclass
class Episode:
    image: np.ndarray  # (T, H, W, 3) uint8
    pose: np.ndarray  # (T, 6)
    wrench: np.ndarray  # (T, 6)
    action: np.ndarray  # (T, 6)
    meta: dict

    def __post_init__(self) -> None:
        n = len(self.pose)
        for name in ("image", "wrench", "action"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"episode {self.meta}: {name} has {len(getattr(self, name))} ticks, pose has {n}")
        if n < 2:
            raise ValueError(f"episode {self.meta}: needs at least 2 ticks, has {n}")


@dataclass
class Stats:
    """Per-dimension mean and std of each input and of the actions, the image channel mean / std,
    and the rotation origin. Stored as stats.json beside the data."""

    pose_mean: np.ndarray
    pose_std: np.ndarray
    wrench_mean: np.ndarray
    wrench_std: np.ndarray
    action_mean: np.ndarray
    action_std: np.ndarray
    image_mean: np.ndarray  # (3,) in [0, 1]
    image_std: np.ndarray
    rotation_origin: np.ndarray  # (3, 3)

    @staticmethod
    def compute(episodes: list[Episode], rotation_origin: np.ndarray) -> Stats:
        cat = {k: np.concatenate([getattr(e, k) for e in episodes]) for k in ("pose", "wrench", "action")}
        pixels = np.concatenate([e.image[:: max(1, len(e.image) // 20)].reshape(-1, 3) for e in episodes]) / 255.0
        return Stats.of(cat["pose"], cat["wrench"], cat["action"], pixels.mean(0), pixels.std(0), rotation_origin)

    @staticmethod
    def of(
        pose: np.ndarray,
        wrench: np.ndarray,
        action: np.ndarray,
        image_mean: np.ndarray,
        image_std: np.ndarray,
        rotation_origin: np.ndarray,
    ) -> Stats:
        """From all samples' vectors and the pixels' mean and std (0..1); every std floored."""
        return Stats(
            pose_mean=pose.mean(0),
            pose_std=np.maximum(pose.std(0), STD_FLOOR),
            wrench_mean=wrench.mean(0),
            wrench_std=np.maximum(wrench.std(0), STD_FLOOR),
            action_mean=action.mean(0),
            action_std=np.maximum(action.std(0), STD_FLOOR),
            image_mean=np.asarray(image_mean, float),
            image_std=np.maximum(image_std, STD_FLOOR),
            rotation_origin=np.asarray(rotation_origin, float),
        )

    def to_json(self) -> str:
        return json.dumps({k: np.asarray(v).tolist() for k, v in vars(self).items()}, indent=1)

    @staticmethod
    def from_json(text: str) -> Stats:
        d = json.loads(text)
        return Stats(**{k: np.asarray(v, float) for k, v in d.items()})


class Dataset:
    """Episodes plus their stats; `chunk(e, t, k)` gives one training sample's target."""

    def __init__(self, episodes: list[Episode], stats: Stats, info: dict | None = None) -> None:
        if not episodes:
            raise ValueError("a dataset needs at least one episode")
        shapes = {e.image.shape[1:] for e in episodes}
        if len(shapes) != 1:
            raise ValueError(f"episodes have different image sizes: {sorted(shapes)}")
        self.episodes = episodes
        self.stats = stats
        self.info = info or {}
        # every (episode, t) that has at least one future action
        self.index = np.array([(i, t) for i, e in enumerate(episodes) for t in range(len(e.pose) - 1)], dtype=np.int64)

    @property
    def image_shape(self) -> tuple[int, int]:
        h, w, _ = self.episodes[0].image.shape[1:]
        return h, w

    def __len__(self) -> int:
        return len(self.index)

    def chunk(self, episode: int, t: int, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(actions (k, 6), pad (k,) bool): action[t+1 : t+1+k], the last one repeated past the end."""
        a = self.episodes[episode].action
        idx = np.arange(t + 1, t + 1 + k)
        pad = idx >= len(a)
        return a[np.minimum(idx, len(a) - 1)], pad
