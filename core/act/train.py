"""Training ACT on a dataset: seeded, checkpointed, resumable.

A checkpoint holds the model, the optimiser, the step, the sampler's RNG state and torch's RNG
state, so a run interrupted after a checkpoint and resumed from it ends with the same weights as a
run that was never interrupted (tested). core/io/checkpoints.py writes and reads the files
(atomically: tmp file + rename).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from core.act.data import Dataset, Stats
from core.act.model import Act, ActConfig, act_loss, count_parameters
from core.act.recipes import RECIPES, Recipe  # noqa: F401  (RECIPES: re-exported for the trainers' callers)
from core.io.checkpoints import load_checkpoint, save_checkpoint, write_train_summary


def device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


class Normaliser:
    """The dataset's statistics as tensors; maps raw observations / actions to the model's units."""

    def __init__(self, stats: Stats, dev: torch.device) -> None:
        def t(x: np.ndarray) -> torch.Tensor:
            return torch.as_tensor(np.asarray(x), dtype=torch.float32, device=dev)

        self.stats = stats
        self.pose = (t(stats.pose_mean), t(stats.pose_std))
        self.wrench = (t(stats.wrench_mean), t(stats.wrench_std))
        self.action = (t(stats.action_mean), t(stats.action_std))
        self.image = (t(stats.image_mean).view(1, 3, 1, 1), t(stats.image_std).view(1, 3, 1, 1))

    def images(self, rgb_uint8: torch.Tensor) -> torch.Tensor:
        """(B, H, W, 3) uint8 -> (B, 3, H, W) normalised float."""
        x = rgb_uint8.permute(0, 3, 1, 2).float() / 255.0
        return (x - self.image[0]) / self.image[1]

    @staticmethod
    def norm(x: torch.Tensor, ms: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        return (x - ms[0]) / ms[1]

    def unnorm_action(self, a: torch.Tensor) -> torch.Tensor:
        return a * self.action[1] + self.action[0]


def make_batch(ds: Dataset, rows: np.ndarray, k: int, norm: Normaliser, dev: torch.device) -> dict[str, torch.Tensor]:
    eps, ts = ds.index[rows, 0], ds.index[rows, 1]
    pairs = list(zip(eps, ts, strict=True))
    chunks = [ds.chunk(e, t, k) for e, t in pairs]

    def floats(name: str) -> torch.Tensor:
        return torch.as_tensor(np.stack([getattr(ds.episodes[e], name)[t] for e, t in pairs]), dtype=torch.float32, device=dev)

    img = torch.as_tensor(np.stack([ds.episodes[e].image[t] for e, t in pairs]), device=dev)
    pose, wrench = floats("pose"), floats("wrench")
    actions = torch.as_tensor(np.stack([c[0] for c in chunks]), dtype=torch.float32, device=dev)
    pad = torch.as_tensor(np.stack([c[1] for c in chunks]), device=dev)
    return {
        "image": norm.images(img),
        "pose": norm.norm(pose, norm.pose),
        "wrench": norm.norm(wrench, norm.wrench),
        "actions": norm.norm(actions, norm.action),
        "pad": pad,
    }


def train(
    dataset: Dataset,
    out: str | Path,
    recipe: Recipe = RECIPES["default"],
    config: ActConfig | None = None,
    resume: bool = True,
    progress: Callable[[int, dict], None] | None = None,
    stop_after: int | None = None,
) -> dict:
    """Train to `recipe.steps` and write `out/policy.pt` (final) and `out/checkpoint.pt` (latest,
    with optimiser state). With `resume`, an existing `out/checkpoint.pt` is continued. `stop_after`
    ends the run early after that many steps (as an interruption would; tests use it)."""
    out = Path(out)
    dev = device()
    if recipe.threads:
        torch.set_num_threads(recipe.threads)
    h, w = dataset.image_shape
    config = config or ActConfig(image_size=(h, w))
    if config.image_size != (h, w):
        raise ValueError(f"the model expects {config.image_size} images, the dataset has {(h, w)}")
    if h % 16 or w % 16:
        raise ValueError(f"image size {(h, w)} must be a multiple of 16 on both sides")
    torch.manual_seed(recipe.seed)
    model = Act(config).to(dev)
    opt = torch.optim.AdamW(model.parameters(), lr=recipe.lr, weight_decay=recipe.weight_decay)
    rng = np.random.default_rng(recipe.seed)
    step = 0
    history: list[dict] = []
    ckpt_path = out / "checkpoint.pt"
    ck = load_checkpoint(ckpt_path, dev) if resume else None
    if ck is not None:
        if ck["recipe"] != asdict(recipe) or ck["config"] != config.to_dict():
            raise ValueError(f"{ckpt_path}: was trained with another recipe or model config; use a new --out or --no-resume")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        step = ck["step"]
        rng.bit_generator.state = ck["sampler_rng"]
        torch.set_rng_state(ck["torch_rng"])
        history = ck["history"]
    norm = Normaliser(dataset.stats, dev)
    t0 = time.perf_counter()
    steps_run = 0
    model.train()
    while step < recipe.steps:
        rows = rng.integers(0, len(dataset), recipe.batch_size)
        b = make_batch(dataset, rows, config.chunk_size, norm, dev)
        pred, mu, logvar = model(b["image"], b["pose"], b["wrench"], b["actions"], b["pad"])
        loss, parts = act_loss(pred, b["actions"], b["pad"], mu, logvar, config.kl_weight)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), recipe.grad_clip)
        opt.step()
        step += 1
        steps_run += 1
        history.append({"step": step, **{k: round(v, 6) for k, v in parts.items()}})
        if progress is not None:
            progress(step, parts)
        if step % recipe.checkpoint_every == 0 or step == recipe.steps:
            extra = {
                "recipe": asdict(recipe),
                "optimizer": opt.state_dict(),
                "step": step,
                "sampler_rng": rng.bit_generator.state,
                "torch_rng": torch.get_rng_state(),
                "history": history,
            }
            save_checkpoint(ckpt_path, model, dataset.stats, extra)
        if stop_after is not None and steps_run >= stop_after:
            break
    wall = time.perf_counter() - t0
    summary = {
        "steps": step,
        "finished": step >= recipe.steps,
        "parameters": count_parameters(model),
        "device": str(dev),
        "wall_s_this_run": round(wall, 2),
        "steps_per_s_this_run": round(steps_run / wall, 3) if wall > 0 else None,
        "first_loss": history[0]["loss"] if history else None,
        "final_loss_mean_last_50": float(np.mean([h["loss"] for h in history[-50:]])) if history else None,
        "recipe": asdict(recipe),
        "dataset": dataset.info.get("source"),
    }
    if step >= recipe.steps:
        ticks = int(np.median([len(e.pose) for e in dataset.episodes]))
        save_checkpoint(out / "policy.pt", model, dataset.stats, {"summary": summary, "episode_ticks": ticks})
        write_train_summary(out / "train.json", {**summary, "history": history[:: max(1, len(history) // 500)]})
    return summary
