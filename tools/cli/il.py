"""The imitation-learning commands: `hasten dataset`, `hasten train`, `hasten eval`, `hasten bench act`."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from core.act.recipes import RECIPE_HELP, RECIPES
from core.config import FollowerParams, PolicyParams
from core.sim.profile import DEFAULT_PROFILE, RigProfile, get_profile
from tools.cli.common import add_profile_options, given, offset_arg, positive_int, print_json, profile_from_args

EXTRA_TICKS = 10  # an evaluation rollout runs the training episodes' length plus this many ticks
EVAL_TASKS = ("peg-in-hole", "flat-erase")


def _bar(done: int, total: int, text: str) -> None:
    bar = "#" * int(30 * done / total)
    print(f"\r{bar:<30} {done:>6}/{total} {text}", end="" if done < total else "\n", file=sys.stderr, flush=True)


def cmd_dataset(args: argparse.Namespace) -> int:
    from tools.cli.dataset import build_dataset, save_dataset

    ticks: list = []
    ds = build_dataset([Path(p) for p in args.sessions], camera=args.camera, method=args.method, speed=args.speed, ticks=ticks)
    out = save_dataset(ds, Path(args.out), args.format, ticks)
    h, w = ds.image_shape
    skipped = ds.info["skipped_protective_stop"]
    frames = sum(len(e.pose) for e in ds.episodes)  # what the files hold (LeRobot's total_frames)
    if args.json:
        print_json(
            {
                "out": str(out),
                "episodes": len(ds.episodes),
                "frames": frames,
                "samples": len(ds),
                "skipped_protective_stop": skipped,
                "image_width": w,
                "image_height": h,
                "camera": ds.info["camera"],
                "tasks": ds.info["tasks"],
                "sources": ds.info["source"],
            }
        )
        return 0
    print(
        f"dataset {out}/: {len(ds.episodes)} episodes ({skipped} skipped: protective stop), {frames} frames"
        f" ({len(ds)} training samples: every frame but each episode's last, which has no next action),"
        f" images {w}x{h}, tasks {', '.join(ds.info['tasks'])}"
    )
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from core.act.train import train
    from core.io.datasets import load_dataset
    from core.io.lerobot import is_lerobot, read_lerobot

    ds = read_lerobot(args.dataset) if is_lerobot(args.dataset) else load_dataset(args.dataset)
    recipe = RECIPES[args.recipe]
    changes = {k: v for k, v in (("steps", args.steps), ("seed", args.seed), ("batch_size", args.batch_size)) if v is not None}
    recipe = replace(recipe, **changes)
    t0 = time.perf_counter()
    last = [t0]

    def progress(step: int, parts: dict) -> None:
        now = time.perf_counter()
        if now - last[0] > 1.0 or step == recipe.steps:
            last[0] = now
            rate = step / (now - t0) if now > t0 else 0.0
            _bar(step, recipe.steps, f"loss {parts['loss']:.4f} (L1 {parts['l1']:.4f}, KL {parts['kl']:.4f})  {rate:.1f} steps/s")

    summary = train(ds, args.out, recipe, resume=not args.no_resume, progress=progress)
    policy = Path(args.out) / "policy.pt"
    if args.json:
        print_json({**summary, "policy": str(policy) if summary["finished"] else None})
    elif summary["finished"]:
        print(
            f"\ntrained {summary['steps']} steps ({summary['parameters']:,} parameters, {summary['device']}):"
            f" loss {summary['first_loss']:.4f} -> {summary['final_loss_mean_last_50']:.4f}; {policy}"
        )
    return 0


def evaluate(
    checkpoint: str | Path,
    task: str,
    offsets: list[tuple[float, float]] | None,
    rollouts: int,
    mode: str = PolicyParams.mode,
    m: float = PolicyParams.ensemble_m,
    seed: int = 0,
    quiet: bool = False,
    extra_ticks: int = EXTRA_TICKS,
    profile: RigProfile | str = DEFAULT_PROFILE,
) -> dict:
    """`offsets`: (dx, dy) in metres, of the start pose (peg-in-hole) or of the board and its line
    (flat-erase); None: the paper's (peg: the trained start and 3 cm either side in y; erasing: the
    seven line patterns)."""
    from core.act.policy import Policy, PolicyRunner
    from core.sim.evaluate import (
        ERASE_PATTERNS,
        ERASE_SEEN,
        demo_duration_s,
        demo_time_to_insert,
        run_policy_rollout,
        summarise,
    )

    policy = Policy.load(checkpoint)
    runner = PolicyRunner(policy, mode=mode, m=m)
    # As long as the episodes it learnt from, plus 0.2 s: past the demonstrated horizon an ACT policy
    # has seen nothing (on the board it starts a second pass along the line).
    ticks = extra_ticks + (policy.episode_ticks or 100)
    if task == "peg-in-hole":
        chosen = offsets if offsets is not None else [(0.0, y) for y in (-0.03, 0.0, 0.03)]
        positions = {_position_key(o): o for o in chosen}
    elif task == "flat-erase":
        patterns = {k: (0.0, y) for k, y in ERASE_PATTERNS.items()} if offsets is None else dict(enumerate(offsets, 1))
        seen = {k: "?" if offsets is not None else "S" if k in ERASE_SEEN else "U" for k in patterns}
        positions = {f"pattern {k} ({seen[k]}) {_position_key(o)}": o for k, o in patterns.items()}
    else:
        raise ValueError(f"hasten eval: task {task!r} is not evaluated (peg-in-hole or flat-erase)")
    results: dict = {}
    total, done = len(positions) * rollouts, 0
    for key, off in positions.items():
        results[key] = []
        for _ in range(rollouts):
            rollout_seed = seed * 100_000 + done
            if task == "peg-in-hole":
                res = run_policy_rollout(
                    runner, task, (0.0, 0.0), off, ticks, rollout_seed, episode_ticks=policy.episode_ticks, profile=profile
                )
            else:
                res = run_policy_rollout(
                    runner, task, off, (0.0, 0.0), ticks, rollout_seed, episode_ticks=policy.episode_ticks, profile=profile
                )
            results[key].append(res)
            done += 1
            if not quiet:
                what = f"inserted {res.success}" if res.success is not None else f"erased {res.erased_fraction:.2f}"
                _bar(done, total, f"{key}: {what}")
    demo_s, demo_in = demo_time_to_insert(profile) if task == "peg-in-hole" else (demo_duration_s(task, profile), None)
    report = summarise(task, results, demo_s, demo_in)
    report["episode_ticks"] = policy.episode_ticks
    report["rollout_ticks"] = ticks
    report["profile"] = get_profile(profile).name
    return report


def _position_key(offset: tuple[float, float]) -> str:
    """A position's key in the report: its y offset (`+0.030`), or `DX,DY` when it moves in x too."""
    dx, dy = offset
    return f"{dy:+.3f}" if dx == 0 else f"{dx:+.3f},{dy:+.3f}"


def eval_table_md(report: dict) -> str:
    """The paper's IL tables for one run (peg: success and RMS force per position; erasing: rate per pattern)."""
    pos = report["positions"]
    keys = list(pos)
    if report["task"] == "peg-in-hole":
        lines = [
            "| position (y offset of the start) | " + " | ".join(keys) + " |",
            "|---|" + "---|" * len(keys),
            "| success rate | " + " | ".join(f"{100 * pos[k]['success_rate']:.0f} %" for k in keys) + " |",
            "| RMS force [N] | " + " | ".join("{:.2f} ± {:.2f}".format(*pos[k]["rms_force_n"]) for k in keys) + " |",
            "| time to insert [s] | " + " | ".join(f"{pos[k]['duration_s']}" for k in keys) + " |",
        ]
        if all("rms_force_episode_n" in pos[k] for k in keys):
            cells = " | ".join("{:.2f} ± {:.2f}".format(*pos[k]["rms_force_episode_n"]) for k in keys)
            lines.insert(4, f"| RMS force, first {report.get('episode_ticks', '')} ticks [N] | {cells} |")
        demo_t = report.get("demo_time_to_insert_s")
        lines.append(f"\nThe demonstration ({report['demo_duration_s']} s) inserted the peg after {demo_t} s.")
    else:
        lines = [
            "| pattern | " + " | ".join(k.split(" +")[0].split(" -")[0] for k in keys) + " |",
            "|---|" + "---|" * len(keys),
            "| erased [%] | "
            + " | ".join(f"{100 * pos[k]['erased_fraction'][0]:.0f} ± {100 * pos[k]['erased_fraction'][1]:.0f}" for k in keys)
            + " |",
        ]
        if all("path_dtw_xy_mm" in pos[k] for k in keys):
            lines.append(
                "| path vs the line's demo, DTW XY [mm] | "
                + " | ".join("{:.1f} ± {:.1f}".format(*pos[k]["path_dtw_xy_mm"]) for k in keys)
                + " |"
            )
    return "\n".join(lines) + "\n"


def cmd_eval(args: argparse.Namespace) -> int:
    report = evaluate(
        args.checkpoint,
        args.task,
        args.offset,
        args.rollouts,
        args.mode,
        args.m,
        args.seed,
        quiet=args.json,
        extra_ticks=args.extra_ticks,
        profile=profile_from_args(args),
    )
    if args.json:
        print_json(report)
    else:
        print(eval_table_md(report))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=1))
    return 0


def bench_act(repeats: int = 200, train_steps: int = 20) -> dict:
    """Chunk inference latency (batch 1) and training steps per second of the default model."""
    import torch

    from core.act.model import Act, ActConfig, act_loss, count_parameters

    torch.manual_seed(0)
    config = ActConfig()
    model = Act(config)
    h, w = config.image_size
    img, pose, wrench = torch.rand(1, 3, h, w), torch.randn(1, 6), torch.randn(1, 6)
    model.eval()
    lat = []
    with torch.inference_mode():
        for _ in range(10):
            model(img, pose, wrench)
        for _ in range(repeats):
            t = time.perf_counter()
            model(img, pose, wrench)
            lat.append(time.perf_counter() - t)
    model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    b = 16
    bi, bp, bw = torch.rand(b, 3, h, w), torch.randn(b, 6), torch.randn(b, 6)
    ba, pad = torch.randn(b, config.chunk_size, 6), torch.zeros(b, config.chunk_size, dtype=torch.bool)
    times = []
    for _ in range(train_steps + 3):
        t = time.perf_counter()
        pred, mu, lv = model(bi, bp, bw, ba, pad)
        loss, _ = act_loss(pred, ba, pad, mu, lv, config.kl_weight)
        opt.zero_grad()
        loss.backward()
        opt.step()
        times.append(time.perf_counter() - t)
    lat_ms = np.array(lat) * 1000
    return {
        "chunk_latency_ms_median": round(float(np.median(lat_ms)), 3),
        "chunk_latency_ms_p99": round(float(np.percentile(lat_ms, 99)), 3),
        "train_steps_per_s": round(1.0 / float(np.median(times[3:])), 3),
        "train_batch_size": b,
        "parameters": count_parameters(model),
        "threads": torch.get_num_threads(),
        "device": "cpu",
        "image": f"{w}x{h}",
        "chunk_size": config.chunk_size,
    }


def cmd_bench_act(args: argparse.Namespace) -> int:
    r = bench_act(**given(args, "repeats"))
    if args.json:
        print_json(r)
    else:
        print(
            f"ACT chunk inference ({r['image']} image, chunk {r['chunk_size']}, batch 1, {r['threads']} threads):"
            f" median {r['chunk_latency_ms_median']:.2f} ms, p99 {r['chunk_latency_ms_p99']:.2f} ms (target <= 15 ms)"
        )
        print(f"training: {r['train_steps_per_s']:.2f} steps/s at batch {r['train_batch_size']}; {r['parameters']:,} parameters")
    return 0


def add_parsers(sub, json_help: str) -> None:
    ds = sub.add_parser("dataset", help="recorded rollout episodes (MCAP) -> ACT training data")
    ds.add_argument("sessions", nargs="+", help="MCAP files with rollout episodes")
    ds.add_argument("--out", required=True, help="dataset folder (data.npz, stats.json, info.json)")
    ds.add_argument("--camera", default=FollowerParams.camera, help="the follower camera's name (default %(default)s)")
    ds.add_argument("--method", help="only rollouts of this method (e.g. i2rlc)")
    ds.add_argument("--speed", type=positive_int, help="only rollouts at this speed")
    ds.add_argument(
        "--format",
        choices=["npz", "lerobot"],
        default="npz",
        help="npz: hasten's data.npz; lerobot: a LeRobot v3.0 dataset, which `hasten train` also reads (default %(default)s)",
    )
    ds.add_argument("--json", action="store_true", help=json_help)
    ds.set_defaults(func=cmd_dataset)

    tr = sub.add_parser("train", help="train ACT on a dataset (checkpoints, resumes, seeded)")
    tr.add_argument("dataset")
    tr.add_argument("--out", required=True, help="folder for checkpoint.pt (latest) and policy.pt (final)")
    tr.add_argument("--recipe", choices=list(RECIPES), default="default", help=RECIPE_HELP)
    tr.add_argument("--steps", type=positive_int, help="(default: the recipe's)")
    tr.add_argument("--batch-size", type=positive_int, help="(default: the recipe's)")
    tr.add_argument("--seed", type=int, help="(default: the recipe's)")
    tr.add_argument("--no-resume", action="store_true", help="start over even if OUT/checkpoint.pt exists")
    tr.add_argument("--json", action="store_true", help=json_help)
    tr.set_defaults(func=cmd_train)

    ev = sub.add_parser("eval", help="roll a trained policy out in the simulator")
    ev.add_argument("checkpoint")
    ev.add_argument("--task", choices=EVAL_TASKS, default="peg-in-hole")
    ev.add_argument(
        "--offset",
        type=offset_arg,
        action="append",
        help="DX,DY in m, repeatable (peg: of the start; erasing: of the board and its line);"
        " default: the paper's positions (peg: y -0.03, 0, +0.03; erasing: the seven line patterns)",
    )
    ev.add_argument("--rollouts", type=positive_int, default=20, help="per position (default %(default)s)")
    ev.add_argument("--mode", choices=["ensemble", "queue"], default=PolicyParams.mode)
    ev.add_argument(
        "--m", type=float, default=PolicyParams.ensemble_m, help="temporal ensembling coefficient (default %(default)s)"
    )
    ev.add_argument("--seed", type=int, default=0)
    add_profile_options(ev)
    ev.add_argument(
        "--extra-ticks",
        type=int,
        default=EXTRA_TICKS,
        help="rollout length = the training episodes' + this many 50 Hz ticks (default %(default)s)",
    )
    ev.add_argument("--out", help="also write the JSON report here")
    ev.add_argument("--json", action="store_true", help=json_help)
    ev.set_defaults(func=cmd_eval)
