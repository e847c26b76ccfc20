"""ACT's files: training checkpoints and trained policies (torch files holding the model's config and
weights, the dataset's normalisation and, for a checkpoint, the optimiser, step and RNG states), and
the training summary `train.json`. Checkpoints are written atomically (tmp file + rename)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch

if TYPE_CHECKING:
    from core.act.data import Stats
    from core.act.model import Act


def save_checkpoint(path: Path, model: Act, stats: Stats, extra: dict) -> None:
    """The model's config and weights, the stats and `extra` into `path` (tmp file + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(
        {"config": model.config.to_dict(), "model": model.state_dict(), "stats": stats.to_json(), **extra},
        tmp,
    )
    os.replace(tmp, path)


def load_checkpoint(path: Path, device: torch.device) -> dict[str, Any] | None:
    """The checkpoint at `path` (tensors on `device`), or None when there is none."""
    if not path.exists():
        return None
    return torch.load(path, map_location=device, weights_only=False)


def load_policy_file(path: str | Path, device: torch.device) -> dict[str, Any]:
    """A trained policy's file (config, model, stats): FileNotFoundError when missing, ValueError
    when it is not a hasten ACT checkpoint."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such checkpoint (train one with `hasten train DATASET --out DIR`)")
    ck = torch.load(path, map_location=device, weights_only=False)
    for key in ("config", "model", "stats"):
        if key not in ck:
            raise ValueError(f"{path}: not a hasten ACT checkpoint (no {key!r})")
    return ck


def write_train_summary(path: Path, summary: dict[str, Any]) -> None:
    """The training's summary and (thinned) loss history as JSON."""
    path.write_text(json.dumps(summary, indent=1))
