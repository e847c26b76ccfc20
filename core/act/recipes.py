"""Training recipes of ACT: named step counts and batch sizes (no torch: `hasten --help` reads it).

`tiny` is a smoke test of the pipeline, for tests: 30 steps teach a policy nothing (it erases next
to nothing and rarely inserts). The figures of docs/imitation.md come from `default` and `short`.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Recipe:
    steps: int = 4000
    batch_size: int = 16
    lr: float = 1e-4  # higher than ACT's 1e-5: a small model from scratch, a few thousand steps
    weight_decay: float = 1e-4
    grad_clip: float = 10.0
    checkpoint_every: int = 500
    seed: int = 0
    threads: int = 0  # 0 = torch's default


RECIPES = {
    "default": Recipe(),  # 13-27 min on a 2-core machine (2.5-5.4 steps/s measured)
    "short": Recipe(steps=1200, checkpoint_every=300),  # ~4 min: `hasten demo --with-policy`
    "tiny": Recipe(steps=30, batch_size=4, checkpoint_every=10),  # a smoke test: the policy learns nothing
}

RECIPE_HELP = (
    "default: 4000 steps (13-27 min on 2 cores); short: 1200 steps (~4 min); "
    "tiny: 30 steps, a smoke test of the pipeline whose policy does not do the task"
)
