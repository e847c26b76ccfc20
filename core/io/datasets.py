"""hasten's own dataset folder for ACT: `data.npz` (every episode's image, pose, wrench and action
arrays), `stats.json` (the normalisation, core/act/data.py `Stats`) and `info.json` (the source, one
entry per episode, the number of samples). `hasten dataset` writes one, `hasten train` reads it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from core.act.data import Dataset, Episode, Stats


def save_dataset(dataset: Dataset, folder: str | Path) -> Path:
    """Write `dataset` into `folder` (made if missing; data.npz replaced atomically); returns the folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for i, e in enumerate(dataset.episodes):
        for name in ("image", "pose", "wrench", "action"):
            arrays[f"{i}.{name}"] = getattr(e, name)
    tmp = folder / "data.tmp.npz"
    np.savez(tmp, **arrays)
    tmp.replace(folder / "data.npz")
    (folder / "stats.json").write_text(dataset.stats.to_json())
    episodes = [e.meta | {"ticks": len(e.pose)} for e in dataset.episodes]
    frames = sum(len(e.pose) for e in dataset.episodes)  # every frame; `samples`: those with a next action
    info = {**dataset.info, "episodes": episodes, "frames": frames, "samples": len(dataset)}
    (folder / "info.json").write_text(json.dumps(info, indent=1))
    return folder


def load_dataset(folder: str | Path) -> Dataset:
    """The dataset `save_dataset` wrote into `folder` (FileNotFoundError naming what is missing)."""
    folder = Path(folder)
    for name in ("data.npz", "stats.json", "info.json"):
        if not (folder / name).exists():
            raise FileNotFoundError(
                f"{folder}: not a dataset (no {name}); make one with `hasten dataset SESSION.mcap --out {folder}`"
            )
    info = json.loads((folder / "info.json").read_text())
    metas = info.get("episodes", [])
    with np.load(folder / "data.npz") as data:
        n = len({name.split(".")[0] for name in data.files})
        episodes = [
            Episode(
                image=data[f"{i}.image"],
                pose=data[f"{i}.pose"],
                wrench=data[f"{i}.wrench"],
                action=data[f"{i}.action"],
                meta={k: v for k, v in (metas[i] if i < len(metas) else {}).items() if k != "ticks"},
            )
            for i in range(n)
        ]
    return Dataset(episodes, Stats.from_json((folder / "stats.json").read_text()), info)
