"""`hasten demo --with-policy`: after recording and refining, the paper's IL pipeline (§IV-D).

peg-in-hole: 30 noisy rollouts at 10x of the I2RLC, the IRLC and (where it was refined) the LIRLC
reference (recorded through the actors), a dataset and an ACT policy per method, each evaluated at the
start position it was trained on and 3 cm either side.
flat-erase: the demonstrated line (pattern 4) plus two more demonstrations at patterns 2 and 6 (the
board moved 3 cm either way), each refined with I2RLC up to 6x; 20 noisy rollouts of each at 6x,
one dataset, one policy, evaluated on all seven patterns (three seen, four unseen). The same again
with LIRLC's references up to 6x (schedule 2, 4, 6), where the refinement ran it: same rollouts,
same recipe, same evaluation, so the two policies differ in the refinement alone.
curved-erase has no IL part, as in the paper.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from core.rollouts import ERASE_ROLLOUTS, RolloutConfig
from core.tasks import format_offset
from tools.cli.common import profile_from_args
from tools.cli.il import _bar, eval_table_md, evaluate
from tools.cli.rig_runs import ROOT_DEPLOY, record_and_refine, run_rig

ERASE_SPEED = ERASE_ROLLOUTS.speed  # the erasing IL's speed: refined up to it, rolled out at it


def _train(dataset_dir: Path, policy_dir: Path, recipe_name: str) -> dict:
    from core.act.recipes import RECIPES
    from core.act.train import train
    from core.io.datasets import load_dataset

    ds = load_dataset(dataset_dir)
    recipe = RECIPES[recipe_name]
    t0 = time.perf_counter()

    def progress(step: int, parts: dict) -> None:
        if step % 20 == 0 or step == recipe.steps:
            rate = step / (time.perf_counter() - t0)
            _bar(step, recipe.steps, f"train loss {parts['loss']:.3f} (L1 {parts['l1']:.3f})  {rate:.1f} steps/s")

    return train(ds, policy_dir, recipe, progress=progress)


def _rollouts(
    task: str,
    references: Path,
    rollouts: RolloutConfig,
    mcap: Path,
    out: Path,
    label: str,
    offset: tuple[float, float] = (0.0, 0.0),
) -> int:
    """`rollouts` of `references` through sim-rollouts.toml, recorded to `mcap`."""
    s = "actors.rollouts."
    noise = rollouts.noise
    sets = [
        f'rig.task="{task}"',
        f"rig.offset={format_offset(offset)}",
        f'actors.recorder.path="{mcap}"',
        f'{s}references="{references}"',
        f'{s}out="{mcap.parent / mcap.stem}"',
        f'{s}method="{rollouts.method}"',
        f"{s}speed={rollouts.speed}",
        f"{s}count={rollouts.count}",
        f"{s}seed={rollouts.seed}",
        f"{s}noise_m={noise.sigma_m}",
        f"{s}noise_rad={noise.sigma_rad}",
        f"{s}noise_cutoff_hz={noise.cutoff_hz}",
        f"{s}start_noise_m={noise.start_sigma_m}",
        f"{s}fade_fraction={noise.fade_fraction}",
    ]
    return run_rig(ROOT_DEPLOY / "sim-rollouts.toml", sets, out, label)


def _refined(references: Path, method: str, speed: int = 0) -> bool:
    """Whether `references` holds `method`'s final at `speed` (0: any)."""
    from actors.refine_files import load_reference

    try:
        load_reference(references, method, speed)
    except (ValueError, FileNotFoundError):
        return False
    return True


def _learn(args: argparse.Namespace, task: str, method: str, mcaps: list[Path], task_dir: Path) -> dict:
    """One method's rollouts -> `dataset_<method>` -> ACT `policy_<method>` -> `eval_<method>.json`."""
    from core.io.datasets import save_dataset
    from tools.cli.dataset import build_dataset

    ds = build_dataset(mcaps, method=method)
    save_dataset(ds, task_dir / f"dataset_{method}")
    print(f"[{task} {method}] dataset: {len(ds.episodes)} episodes, {len(ds)} samples", flush=True)
    _train(task_dir / f"dataset_{method}", task_dir / f"policy_{method}", args.recipe)
    rep = evaluate(
        task_dir / f"policy_{method}" / "policy.pt", task, None, args.eval_rollouts, profile=profile_from_args(args)
    )  # --plant too
    (task_dir / f"eval_{method}.json").write_text(json.dumps(rep, indent=1))
    return rep


def peg(args: argparse.Namespace, out: Path, task_dir: Path) -> dict:
    reports = {}
    for method in ("i2rlc", "irlc", "lirlc"):
        if method == "lirlc" and not _refined(task_dir / "references.npz", method):
            continue  # a refinement without lirlc (--methods)
        mcap = task_dir / f"rollouts_{method}.mcap"
        peg_rollouts = RolloutConfig(method=method)  # the paper's: 30 at the top speed
        code = _rollouts("peg-in-hole", task_dir / "references.npz", peg_rollouts, mcap, out, f"peg-in-hole {method}")
        if code != 0:
            raise RuntimeError(f"rollouts of {method} failed (exit {code})")
        reports[method] = _learn(args, "peg-in-hole", method, [mcap], task_dir)
    return reports


def erase(args: argparse.Namespace, out: Path, task_dir: Path) -> dict:
    from core.sim.evaluate import ERASE_PATTERNS, ERASE_SEEN

    methods = ["i2rlc"] + (["lirlc"] if _refined(task_dir / "references.npz", "lirlc") else [])
    speeds = list(range(2, ERASE_SPEED + 1))
    reports = {}
    for method in methods:
        mcaps = []
        for pattern in ERASE_SEEN:
            offset = (0.0, ERASE_PATTERNS[pattern])
            label = f"flat-erase pattern {pattern} {method}"
            pdir = task_dir if offset == (0.0, 0.0) else task_dir / f"pattern{pattern}"
            demo = pdir / "session.mcap"
            if pdir == task_dir and not demo.exists():
                demo = out / "session.mcap"  # pattern 4: the main job's demonstration (one task: in `out`)
            references, record = pdir / "references.npz", not demo.exists()
            if method == "lirlc":
                # LIRLC's main schedule (2, 4, 7, 10) has no 6x final: its own, to 6x, of the same
                # demonstration I2RLC refined (the two policies then differ in the refinement alone)
                pdir = pdir / "lirlc-6x"
                references, record = pdir / "references.npz", False
            if not _refined(references, method, ERASE_SPEED):
                code = record_and_refine(
                    "flat-erase", pdir, demo, out, speeds, args.iters, args.gain, offset, (method,), label, record=record
                )
                if code != 0:
                    raise RuntimeError(f"{label}: recording or refinement failed (exit {code})")
            mcap = pdir / f"rollouts_pattern{pattern}_{method}.mcap"
            erase_rollouts = dataclasses.replace(ERASE_ROLLOUTS, method=method)
            code = _rollouts("flat-erase", references, erase_rollouts, mcap, out, label, offset)
            if code != 0:
                raise RuntimeError(f"{label}: rollouts failed (exit {code})")
            mcaps.append(mcap)
        reports[method] = _learn(args, "flat-erase", method, mcaps, task_dir)
    return reports


def il_tables_md(reports: dict) -> str:
    lines = []
    if "flat-erase" in reports:
        lines += ["## Erased-area rate with ACT [%] (S: seen pattern, U: unseen)", ""]
        for method, rep in reports["flat-erase"].items():
            lines += [f"**{method.upper()}-trained**", "", eval_table_md(rep), ""]
    if "peg-in-hole" in reports:
        lines += ["## Peg-in-hole with ACT: success and RMS contact force (start 3 cm either side unseen)", ""]
        for method, rep in reports["peg-in-hole"].items():
            lines += [f"**{method.upper()}-trained**", "", eval_table_md(rep)]
    return "\n".join(lines)


def with_policy(args: argparse.Namespace, out: Path, tasks: list[str]) -> tuple[int, dict]:
    """The IL pipeline for `tasks`; (exit code, {task: {method: the `hasten eval` report}})."""
    reports: dict = {}
    try:
        for task in tasks:
            if task == "peg-in-hole":
                reports[task] = peg(args, out, out / task)
            elif task == "flat-erase":
                reports[task] = erase(args, out, out / task)
            else:
                print(f"[{task}] no imitation-learning part (the paper trains on flat-erase and peg-in-hole)", flush=True)
    except (RuntimeError, ValueError, FileNotFoundError) as exc:
        print(f"hasten demo --with-policy: {exc}", file=sys.stderr)
        return 1, reports
    tables = il_tables_md(reports)
    (out / "il_tables.md").write_text(tables)
    print(tables)
    print(f"imitation learning: {out}/il_tables.md")
    return 0, reports
