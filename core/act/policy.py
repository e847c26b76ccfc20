"""A trained ACT policy: observation in, pose references out (chunks, or one per tick).

`Policy` loads a checkpoint (model, config and the dataset's normalisation) and maps one
observation to a chunk of absolute TCP references. `PolicyRunner` adds the execution scheme
(temporal ensembling or a chunk queue), so the policy actor and the simulator's evaluation drive
the arm with the same code.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from core.act.data import Stats, pose_features, pose_from_features
from core.act.ensemble import ChunkQueue, TemporalEnsembler
from core.act.model import Act, ActConfig
from core.act.train import Normaliser, device
from core.io.checkpoints import load_policy_file


@dataclass
class Observation:
    image: np.ndarray  # (H, W, 3) uint8
    position: np.ndarray  # TCP (3,), m, base frame
    rotation: np.ndarray  # (3, 3)
    wrench: np.ndarray  # (6,) filtered F/T on the tool, base axes


class Policy:
    def __init__(self, model: Act, stats: Stats, episode_ticks: int = 0) -> None:
        self.model = model.eval()
        self.episode_ticks = episode_ticks  # median length of the training episodes (0: unknown)
        self.stats = stats
        self.config: ActConfig = model.config
        self.dev = next(model.parameters()).device
        self.norm = Normaliser(stats, self.dev)

    @staticmethod
    def load(path: str | Path) -> Policy:
        """The policy in a checkpoint `hasten train` wrote (core/io/checkpoints.py reads the file)."""
        ck = load_policy_file(path, device())
        model = Act(ActConfig.from_dict(ck["config"])).to(device())
        model.load_state_dict(ck["model"])
        return Policy(model, Stats.from_json(ck["stats"]), int(ck.get("episode_ticks", 0)))

    def features(self, obs: Observation) -> np.ndarray:
        return pose_features(obs.position[None], obs.rotation[None], self.stats.rotation_origin)[0]

    @torch.inference_mode()
    def chunk(self, obs: Observation) -> np.ndarray:
        """(chunk_size, 6) absolute references (translation + rotation vector relative to R0)."""
        h, w = self.config.image_size
        if obs.image.shape != (h, w, 3):
            raise ValueError(f"the policy expects {w}x{h} RGB images, got shape {obs.image.shape}")
        img = self.norm.images(torch.as_tensor(obs.image[None], device=self.dev))
        pose = torch.as_tensor(self.features(obs)[None], dtype=torch.float32, device=self.dev)
        wrench = torch.as_tensor(np.asarray(obs.wrench, float)[None], dtype=torch.float32, device=self.dev)
        pred, _, _ = self.model(img, self.norm.norm(pose, self.norm.pose), self.norm.norm(wrench, self.norm.wrench))
        return self.norm.unnorm_action(pred[0]).cpu().numpy().astype(float)


class PolicyRunner:
    """One reference per tick from a policy: `mode` "ensemble" (query every tick, temporal
    ensembling with coefficient m) or "queue" (query every `n_action_steps` ticks)."""

    def __init__(self, policy: Policy, mode: str = "ensemble", m: float = 0.01, n_action_steps: int = 0) -> None:
        if mode not in ("ensemble", "queue"):
            raise ValueError(f"policy mode must be ensemble or queue, got {mode!r}")
        self.policy = policy
        self.mode = mode
        k = policy.config.chunk_size
        self.ensembler = TemporalEnsembler(k, m)
        self.queue = ChunkQueue(n_action_steps or k)

    def reset(self) -> None:
        self.ensembler.reset()
        self.queue.reset()

    def step(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        """(position, rotation matrix) to command for the next tick."""
        if self.mode == "ensemble":
            action = self.ensembler.add(self.policy.chunk(obs))
        else:
            if self.queue.needs_chunk:
                self.queue.add(self.policy.chunk(obs))
            action = self.queue.pop()
        return pose_from_features(action, self.policy.stats.rotation_origin)
