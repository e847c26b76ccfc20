"""Check a dataset written by hasten (`hasten dataset --format lerobot`, the dataset writer actor) with
LeRobot's own code: its `LeRobotDataset` loader, and (`--train-act`) its ACT policy trained on it.

Runs in the separate LeRobot venv (`python -m tools.exports.lerobot_env` makes it; hasten's venv has no lerobot):

    .venv-lerobot/bin/python tools/exports/check_lerobot.py DIR [--episodes N] [--frames N]
    .venv-lerobot/bin/python tools/exports/check_lerobot.py DIR --train-act [--steps N] [--held-out K]

torchvision: the venv's torchvision (0.28.0) has compiled ops built for another torch, and importing it
fails on them; everything LeRobot uses of it is pure Python (ResNet-18, FrozenBatchNorm2d,
IntermediateLayerGetter, transforms), so `import_torchvision` imports it without registering those ops.
torchvision 0.28 no longer has `io.VideoReader`, which LeRobot 0.4.4's "pyav" video backend decodes with,
so it is put back over PyAV the way torchvision's pyav backend worked (seek to the keyframe before a time,
then yield {"pts": seconds, "data": uint8 CHW tensor}). Everything else (info.json, the parquet files,
episode boundaries, timestamp -> frame lookup with its tolerance, action_is_pad, ACT, its normalisation
and loss) is LeRobot's own code.

Prints one JSON line; exits 1 if a check fails.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import types


def import_torchvision() -> types.ModuleType:
    try:
        import torchvision
    except RuntimeError:  # "operator torchvision::nms does not exist": its ops were built for another torch
        for name in [m for m in sys.modules if m == "torchvision" or m.startswith("torchvision.")]:
            del sys.modules[name]
        sys.modules["torchvision._meta_registrations"] = types.ModuleType("torchvision._meta_registrations")
        import torchvision
    if not hasattr(torchvision.io, "VideoReader"):
        torchvision.io.VideoReader = _PyAVVideoReader
    torchvision.set_video_backend = lambda backend: None  # 0.28 refuses "pyav"; decoding is ours anyway
    return torchvision


class _PyAVVideoReader:
    def __init__(self, path: str, stream: str = "video") -> None:
        import av

        self.container = av.open(path)
        self.stream = self.container.streams.video[0]

    def seek(self, ts: float, keyframes_only: bool = True) -> _PyAVVideoReader:
        self.container.seek(int(ts / self.stream.time_base), stream=self.stream, backward=True, any_frame=False)
        return self

    def __iter__(self):
        import numpy as np
        import torch

        for frame in self.container.decode(self.stream):
            rgb = np.ascontiguousarray(frame.to_ndarray(format="rgb24").transpose(2, 0, 1))
            yield {"pts": float(frame.pts * self.stream.time_base), "data": torch.from_numpy(rgb)}


def check_loader(args: argparse.Namespace) -> dict:
    import lerobot
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    probe = LeRobotDataset(repo_id="local/hasten", root=args.root, video_backend="pyav")
    fps = probe.fps
    ds = LeRobotDataset(
        repo_id="local/hasten",
        root=args.root,
        video_backend="pyav",
        delta_timestamps={"action": [i / fps for i in range(args.chunk)]},
    )
    ends = [int(x) for x in ds.meta.episodes["dataset_to_index"]]
    last = ds[ends[0] - 1]  # the first episode's last frame: its future actions are padding
    first = ds[0]
    cam = ds.meta.video_keys[0]
    report = {
        "lerobot": getattr(lerobot, "__version__", "?"),
        "len": len(ds),
        "num_episodes": ds.num_episodes,
        "fps": fps,
        "camera": cam,
        "image_shape": list(first[cam].shape),
        "task": first["task"],
        "pad_at_first_end": int(last["action_is_pad"].sum()),
        "state_shape": list(first["observation.state"].shape),
        "action_shape": list(first["action"].shape),
    }
    ok = (args.episodes is None or ds.num_episodes == args.episodes) and (args.frames is None or len(ds) == args.frames)
    ok = ok and report["pad_at_first_end"] == args.chunk - 1 and not bool(first["action_is_pad"][0])
    report["ok"] = bool(ok)
    return report


def train_act(args: argparse.Namespace) -> dict:
    """LeRobot's ACTPolicy, configured from the dataset's own features as LeRobot's training example does,
    trained on all but the last `held_out` episodes; then its first predicted action on every held-out
    frame against the recorded one, beside holding the current pose (the do-nothing policy)."""
    import numpy as np
    import torch
    from lerobot.configs.types import FeatureType
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.datasets.utils import dataset_to_policy_features
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy
    from lerobot.policies.factory import make_pre_post_processors

    torch.manual_seed(args.seed)
    meta = LeRobotDatasetMetadata("local/hasten", root=args.root)
    features = dataset_to_policy_features(meta.features)
    outputs = {k: f for k, f in features.items() if f.type is FeatureType.ACTION}
    inputs = {k: f for k, f in features.items() if k not in outputs}
    cfg = ACTConfig(
        input_features=inputs,
        output_features=outputs,
        device="cpu",
        chunk_size=args.chunk,
        n_action_steps=args.chunk,
        pretrained_backbone_weights=None,  # nothing may be downloaded
        # the transformer of hasten's ACT (core/act/model.ActConfig); the backbone stays LeRobot's ResNet-18
        dim_model=args.dim_model,
        dim_feedforward=4 * args.dim_model,
        n_heads=8,
        n_encoder_layers=4,
        n_vae_encoder_layers=4,
        optimizer_lr=args.lr,
        optimizer_lr_backbone=args.lr,
    )
    policy = ACTPolicy(cfg)
    pre, post = make_pre_post_processors(cfg, dataset_stats=meta.stats)
    n_eps = meta.total_episodes
    train_eps = list(range(n_eps - args.held_out))
    test_eps = list(range(n_eps - args.held_out, n_eps))
    delta = {"action": [i / meta.fps for i in cfg.action_delta_indices]}
    train = LeRobotDataset("local/hasten", root=args.root, episodes=train_eps, delta_timestamps=delta, video_backend="pyav")
    loader = torch.utils.data.DataLoader(
        train, batch_size=args.batch, shuffle=True, drop_last=True, generator=torch.Generator().manual_seed(args.seed)
    )
    optim = torch.optim.AdamW(policy.get_optim_params(), lr=cfg.optimizer_lr, weight_decay=cfg.optimizer_weight_decay)
    losses: list[float] = []
    l1: list[float] = []
    t0 = time.perf_counter()
    policy.train()
    while len(losses) < args.steps:
        for batch in loader:
            loss, parts = policy.forward(pre(batch))
            loss.backward()
            optim.step()
            optim.zero_grad()
            losses.append(float(loss.detach()))
            l1.append(float(parts["l1_loss"]))
            if len(losses) >= args.steps:
                break
    train_s = time.perf_counter() - t0
    report: dict = {
        "train_episodes": len(train_eps),
        "train_frames": len(train),
        "steps": len(losses),
        "batch": args.batch,
        "chunk": args.chunk,
        "parameters": sum(p.numel() for p in policy.parameters()),
        "inputs": sorted(inputs),
        "l1_first10": float(np.mean(l1[:10])),
        "l1_last10": float(np.mean(l1[-10:])),
        "loss_first10": float(np.mean(losses[:10])),
        "loss_last10": float(np.mean(losses[-10:])),
        "train_s": train_s,
    }
    if test_eps:
        # scored on the next commanded pose, action[t+1] (hasten's ACT predicts from t+1 on, LeRobot's from t)
        test = LeRobotDataset(
            "local/hasten",
            root=args.root,
            episodes=test_eps,
            delta_timestamps={"action": [0.0, 1 / meta.fps]},
            video_backend="pyav",
        )
        policy.eval()
        err, hold = [], []
        with torch.no_grad():
            for i in range(0, len(test), args.eval_every):
                frame = test[i]
                if bool(frame["action_is_pad"][1]):
                    continue
                obs = {k: v for k, v in frame.items() if k.startswith("observation.")}
                chunk = policy.predict_action_chunk(pre(obs))  # normalised (1, chunk, 6)
                action = post(chunk[:, 1]).numpy().reshape(-1)
                truth = frame["action"][1].numpy()
                err.append(np.abs(action - truth)[:3].mean())
                hold.append(np.abs(frame["observation.state"].numpy() - truth)[:3].mean())
        report |= {
            "held_out_episodes": len(test_eps),
            "held_out_frames": len(err),
            "held_out_translation_l1_mm": 1000 * float(np.mean(err)),
            "hold_pose_translation_l1_mm": 1000 * float(np.mean(hold)),
        }
    report["ok"] = bool(np.isfinite(losses).all() and report["l1_last10"] < report["l1_first10"])
    return report


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("root")
    p.add_argument("--episodes", type=int, help="expected episode count")
    p.add_argument("--frames", type=int, help="expected frame count")
    p.add_argument("--chunk", type=int, default=10, help="action chunk (delta_timestamps / ACT's chunk_size)")
    p.add_argument("--train-act", action="store_true", help="train LeRobot's ACT on the dataset instead")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--dim-model", type=int, default=128, help="ACT's width (hasten's; LeRobot's 512 is slow on a CPU)")
    p.add_argument("--held-out", type=int, default=0, help="last K episodes kept out of training and scored")
    p.add_argument("--eval-every", type=int, default=5, help="score every Nth held-out frame")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    import_torchvision()
    report = train_act(args) if args.train_act else check_loader(args)
    print(json.dumps(report))
    return 0 if report["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
