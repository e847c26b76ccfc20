"""`hasten study act-lerobot DATASET`: LeRobot's own ACT and hasten's ACT trained on one LeRobot v3 dataset
that hasten wrote, side by side in one run: same training episodes, steps, batch size, learning rate,
chunk and transformer size; the backbones differ (LeRobot: torchvision's ResNet-18, untrained, 11 M
parameters; hasten: its small CNN) and so do the inputs (LeRobot's ACT reads `observation.state` and the
camera; hasten's also the wrench).

Both are scored the same way on the last `held_out` episodes, kept out of training: the next commanded
position (action[t+1]) predicted from frame t, mean absolute error of its translation in mm, every
`eval_every`-th frame; beside it the do-nothing policy (hold the current pose). An offline figure: it
says each model learned the commands, not that a rollout succeeds (`hasten eval` rolls hasten's out).

LeRobot's side runs in its own venv (`tools/exports/lerobot_env.py`), through `tools/exports/check_lerobot.py --train-act`.
"""

from __future__ import annotations

import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from core.act.data import Dataset, Stats, pose_from_features
from core.act.model import ActConfig
from core.act.policy import Observation, Policy
from core.act.train import Recipe, train
from core.io.lerobot import read_lerobot
from tools.exports.lerobot_env import ROOT, ensure


def hasten_act(root: Path, steps: int, batch: int, lr: float, chunk: int, held_out: int, eval_every: int, seed: int) -> dict:
    ds = read_lerobot(root)
    train_eps, test_eps = ds.episodes[: len(ds.episodes) - held_out], ds.episodes[len(ds.episodes) - held_out :]
    origin = ds.stats.rotation_origin
    subset = Dataset(train_eps, Stats.compute(train_eps, origin), ds.info)
    recipe = Recipe(steps=steps, batch_size=batch, lr=lr, checkpoint_every=steps, seed=seed)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        summary = train(subset, out, recipe, ActConfig(image_size=ds.image_shape, chunk_size=chunk), resume=False)
        train_s = time.perf_counter() - t0
        policy = Policy.load(Path(out) / "policy.pt")
    # the same frames LeRobot's side scores: every eval_every-th of the held-out episodes back to back
    frames = [(e, t) for e in test_eps for t in range(len(e.pose))]
    err, hold = [], []
    for e, t in frames[::eval_every]:
        if t + 1 >= len(e.action):
            continue
        position, rotation = pose_from_features(e.pose[t], origin)
        a = policy.chunk(Observation(image=e.image[t], position=position, rotation=rotation, wrench=e.wrench[t]))[0]
        err.append(np.abs(a[:3] - e.action[t + 1][:3]).mean())
        hold.append(np.abs(e.pose[t][:3] - e.action[t + 1][:3]).mean())
    return {
        "train_episodes": len(train_eps),
        "steps": steps,
        "parameters": summary.get("parameters"),
        "train_s": train_s,
        "held_out_frames": len(err),
        "held_out_translation_l1_mm": 1000 * float(np.mean(err)),
        "hold_pose_translation_l1_mm": 1000 * float(np.mean(hold)),
    }


def lerobot_act(root: Path, steps: int, batch: int, lr: float, chunk: int, held_out: int, eval_every: int, seed: int) -> dict:
    py = ensure()
    cmd = [str(py), str(ROOT / "tools/exports/check_lerobot.py"), str(root), "--train-act", "--steps", str(steps)]
    cmd += ["--batch", str(batch), "--lr", str(lr), "--chunk", str(chunk), "--held-out", str(held_out)]
    cmd += ["--eval-every", str(eval_every), "--seed", str(seed)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0 or not r.stdout.strip():
        raise RuntimeError(f"LeRobot's ACT on {root} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def bench_act_lerobot(
    root: str | Path,
    steps: int = 2000,
    batch: int = 8,
    lr: float = 1e-4,
    chunk: int = 50,
    held_out: int = 6,
    eval_every: int = 10,
    seed: int = 0,
) -> dict:
    root = Path(root)
    kw = dict(steps=steps, batch=batch, lr=lr, chunk=chunk, held_out=held_out, eval_every=eval_every, seed=seed)
    lr_side = lerobot_act(root, **kw)
    ha_side = hasten_act(root, **kw)
    return {
        "dataset": str(root),
        "settings": kw,
        "lerobot": lr_side,
        "hasten": ha_side,
        "l1_ratio_lerobot_over_hasten": lr_side["held_out_translation_l1_mm"] / ha_side["held_out_translation_l1_mm"],
        "train_time_ratio_lerobot_over_hasten": lr_side["train_s"] / ha_side["train_s"],
    }


def act_lerobot_table(r: dict) -> str:
    rows = [
        "| | LeRobot ACT (ResNet-18) | hasten ACT (small CNN) |",
        "|---|---|---|",
        f"| parameters | {r['lerobot']['parameters']:,} | {r['hasten']['parameters'] or 0:,} |",
        f"| training ({r['settings']['steps']} steps, batch {r['settings']['batch']}) | {r['lerobot']['train_s']:.0f} s "
        f"| {r['hasten']['train_s']:.0f} s |",
        f"| held-out next-position error, mm | {r['lerobot']['held_out_translation_l1_mm']:.2f} "
        f"| {r['hasten']['held_out_translation_l1_mm']:.2f} |",
        f"| holding the pose instead, mm | {r['lerobot']['hold_pose_translation_l1_mm']:.2f} "
        f"| {r['hasten']['hold_pose_translation_l1_mm']:.2f} |",
    ]
    return "\n".join(rows)
