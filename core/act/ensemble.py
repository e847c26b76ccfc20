"""Turning predicted chunks into one action per tick (ACT paper, Algorithm 2; notes §1.6).

TemporalEnsembler: the policy is queried every tick; the action for tick t is the weighted mean of
every prediction made for t by the chunks still covering it, oldest first, w_i = exp(-m i).
ChunkQueue: one query per `n_action_steps` ticks, the chunk's actions executed in order.
"""

from __future__ import annotations

import numpy as np


class TemporalEnsembler:
    def __init__(self, chunk_size: int, m: float = 0.01) -> None:
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        self.chunk_size = chunk_size
        self.m = m
        self.reset()

    def reset(self) -> None:
        self._chunks: list[tuple[int, np.ndarray]] = []  # (tick the chunk starts at, (k, D) actions)
        self.tick = 0

    def add(self, chunk: np.ndarray) -> np.ndarray:
        """Add the chunk predicted for ticks tick..tick+k-1 and return the action for this tick."""
        chunk = np.asarray(chunk, float)
        if chunk.ndim != 2 or len(chunk) != self.chunk_size:
            raise ValueError(f"expected a ({self.chunk_size}, D) chunk, got {chunk.shape}")
        self._chunks.append((self.tick, chunk))
        self._chunks = [(s, c) for s, c in self._chunks if self.tick - s < self.chunk_size]
        preds = np.stack([c[self.tick - s] for s, c in self._chunks])  # oldest first
        w = np.exp(-self.m * np.arange(len(preds)))
        self.tick += 1
        return (w[:, None] * preds).sum(0) / w.sum()


class ChunkQueue:
    def __init__(self, n_action_steps: int) -> None:
        if n_action_steps < 1:
            raise ValueError(f"n_action_steps must be >= 1, got {n_action_steps}")
        self.n_action_steps = n_action_steps
        self.reset()

    def reset(self) -> None:
        self._queue: list[np.ndarray] = []

    @property
    def needs_chunk(self) -> bool:
        return not self._queue

    def add(self, chunk: np.ndarray) -> None:
        self._queue = list(np.asarray(chunk, float)[: self.n_action_steps])

    def pop(self) -> np.ndarray:
        if not self._queue:
            raise RuntimeError("the action queue is empty: add a chunk first")
        return self._queue.pop(0)
