"""`hasten sim`, `hasten refine` and `hasten demo`: a task played, refined in-process, or recorded and
refined through the actors (the main job)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from core.act.recipes import RECIPE_HELP, RECIPES
from core.config import FollowerParams, RigConfig, SchedulerParams
from core.tasks import TASKS
from tools.cli.common import (
    LazyDefault,
    add_profile_options,
    add_router_port_option,
    bound_arg,
    methods_arg,
    offset_arg,
    positive_int,
    print_json,
    profile_from_args,
    speed_arg,
    speeds_arg,
    speeds_text,
    stdout_to_stderr,
)


def cmd_sim(args: argparse.Namespace) -> int:
    from core.sim.profile import flatten
    from core.sim.runs import run_speed

    profile = profile_from_args(args)
    if args.task == "all" or args.speeds is not None or args.seeds > 1:
        from core.sim.profile import DEFAULT_PROFILE
        from tools.studies.playback_table import playback_table, results_file, table_md

        tasks = list(TASKS) if args.task == "all" else [args.task]
        result = playback_table(tasks, args.speeds or [args.speed], profile, args.seeds, quiet=args.json)
        print_json(result) if args.json else print(table_md(result))
        if args.results:
            words = ["hasten sim", f"--task {args.task}", f"--speeds {speeds_text(args.speeds)}" if args.speeds else ""]
            words += [f"--seeds {args.seeds}" if args.seeds > 1 else ""]
            words += [f"--profile {args.profile}" if args.profile != DEFAULT_PROFILE else ""]
            words += [f"--plant {kv}" for kv in args.plant]
            args.results.write_text(json.dumps(results_file(result, " ".join(w for w in words if w)), indent=1) + "\n")
        return 0
    run = run_speed(args.task, args.speed, args.offset, profile=profile, force_limit_n=args.force_limit, render=bool(args.render))
    run.report["profile_parameters"] = flatten(profile)
    if args.render:
        from PIL import Image

        Path(args.render).parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(run.final_image).save(args.render)
    if args.json:
        print(json.dumps(run.report))
    else:
        width = max(len(k) for k in run.report)
        for key, value in run.report.items():
            print(f"{key:<{width}}  {value}")
        if args.render:
            print(f"{'image':<{width}}  {args.render}")
    return 0


def cmd_refine(args: argparse.Namespace) -> int:
    """In-process refinement on the simulator: the fast path for experiments (no Zenoh)."""
    import sys as _sys

    from actors.refine_files import write_refinement
    from core.refine import Demonstration, LeadConfig, RefinementConfig, SessionClock, compare_methods, task_bound
    from core.sim.plant import arm_for
    from core.sim.playback import SimFollower
    from core.sim.teleop import demonstrate

    def config_for(task: str) -> RefinementConfig:
        bound = task_bound(task) if args.bound == "task" else args.bound
        return RefinementConfig(
            speeds=args.speeds,
            iterations=args.iters,
            gain=args.gain,
            bound=bound,
            methods=args.methods,
            heldout=args.heldout,
            lead=LeadConfig(adaptive=args.lirlc_adaptive),
        )

    config_for(TASKS[0])  # a bad combination fails here, before any demonstration
    tasks = list(TASKS) if args.task == "all" else [args.task]
    out = Path(args.out)
    summary = {}
    profile = profile_from_args(args)
    for task in tasks:
        follower = SimFollower(arm_for(task, (0.0, 0.0), profile))  # the follower's one control tick, in-process
        ref, demo_exec = demonstrate(follower, profile, demo_index=args.demo)
        demo = Demonstration(reference=ref, measured=demo_exec.measured, forces=demo_exec.forces)

        def progress(it, task=task) -> None:
            if args.quiet:
                return
            stop = "  PROTECTIVE STOP" if it.protective_stop else ""
            print(
                f"[{task}] {it.method:>8} {it.speed:>2}x iteration {it.iteration:>2}: DTW {it.dtw_mm:7.3f} mm{stop}",
                file=_sys.stderr,
            )

        clock = SessionClock(profile.ft.reset_duration_s)  # the sittings' time: the plant's resets between playbacks
        result = compare_methods(follower, demo, config_for(task), task, progress=progress, clock=clock)
        write_refinement(result, out / task)
        summary[task] = result.results
        if not args.json:
            print(result.table_md)
    if args.json:
        print(json.dumps(summary if len(tasks) > 1 else summary[tasks[0]]))
    else:
        print(written_md(out))
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job: a teleoperated demonstration in the simulator, refined with playback, IRLC and
    I2RLC through the actors, for one task or all three; with --with-policy also the IL pipeline."""
    from actors.supervisor import new_session_id
    from tools.cli.rig_runs import record_and_refine, use_profile

    profile = profile_from_args(args)  # checked here, before any actor starts
    window = [] if args.lockstep_window is None else [f"actors.follower.lockstep_window={args.lockstep_window}"]
    use_profile(args.profile, args.plant, window, router_port=args.router_port)
    out_dir = RigConfig.out_dir
    out = Path(args.out) if args.out else Path(out_dir) / new_session_id(out_dir)
    tasks = list(TASKS) if args.task == "all" else [args.task]
    if args.with_policy and "flat-erase" in tasks:
        from tools.cli.il_pipeline import ERASE_SPEED

        if ERASE_SPEED not in args.speeds:
            raise ValueError(
                f"--with-policy rolls flat-erase's refined reference out at {ERASE_SPEED}x (the paper's IL speed): "
                f"--speeds {','.join(map(str, args.speeds))} must include {ERASE_SPEED}"
            )
    recorded = [p for p in [out / "session.mcap", *(out / t / "session.mcap" for t in tasks)] if p.exists()]
    if recorded:
        raise ValueError(f"{recorded[0]} exists: recordings are never overwritten; give hasten demo a new --out")
    summary: dict = {"out": str(out), "profile": profile.name, "tasks": {}, "policy": None, "il_tables": None, "exit_code": 0}
    print(
        f"hasten demo: {', '.join(tasks)} recorded in the simulator and refined through the actors"
        f" (about {DEMO_MINUTES_PER_TASK} min a task at the default settings on a 2-core machine); output in {out}/",
        file=sys.stderr,
    )
    with stdout_to_stderr(args.json):  # the actors' progress and tables
        for task in tasks:
            started = time.monotonic()
            task_dir = out / task
            demo_mcap = out / "session.mcap" if len(tasks) == 1 else task_dir / "session.mcap"
            code = record_and_refine(
                task, task_dir, demo_mcap, out, args.speeds, args.iters, args.gain, bound_shape=args.bound_shape
            )
            results = task_dir / "results.json"
            summary["tasks"][task] = {
                "session": str(demo_mcap),
                "refine_recording": str(task_dir / "refine.mcap"),
                "references": str(task_dir / "references.npz"),
                "results": json.loads(results.read_text()) if results.exists() else None,
            }
            if code != 0:
                summary["exit_code"] = code
                break
            # (the scheduler has printed this task's tables)
            print(f"{task}: recorded and refined in {_minutes(time.monotonic() - started)}", file=sys.stderr)
        if summary["exit_code"] == 0:
            print(written_md(out))
            if args.with_policy:
                from tools.cli.il_pipeline import with_policy

                summary["exit_code"], summary["policy"] = with_policy(args, out, tasks)
                if (out / "il_tables.md").exists():
                    summary["il_tables"] = str(out / "il_tables.md")
    if args.json:
        print_json(summary)
    return summary["exit_code"]


# Measured: `hasten demo --task all` (default settings) took 52, 54 and 32 s for flat-erase, curved-erase
# and peg-in-hole on the 2-core development machine (docs/results/demo-time.json).
DEMO_MINUTES_PER_TASK = "1.5 to 2"
WRITTEN = {
    "session.mcap": "the demonstration as recorded (hasten inspect, hasten export foxglove)",
    "refine.mcap": "every playback of the refinement, as the actors exchanged it",
    "results.json": "DTW, contact force, held-out figures per method and speed",
    "table.md": "the tables printed above",
    "references.npz": "the refined references (rollouts: hasten demo --with-policy)",
    "finals.npz": "each method's final executions (the plots)",
    "checkpoint": "the refinement's checkpoint, a file per playback (a killed run resumes from it)",
    "refine-journal.json": "every playback done, in order (a killed run resumes from it)",
    "learning_curves.png": "DTW per iteration, per method (plot)",
    "logs": "the actors' logs, one JSON line per event",
}


def _minutes(seconds: float) -> str:
    return f"{int(seconds // 60)} min {int(seconds % 60)} s" if seconds >= 60 else f"{seconds:.0f} s"


def written_md(out: Path) -> str:
    """What a demo wrote under `out`, one line a file or folder, with what each is."""
    lines = [f"wrote {out}/:"]
    for path in sorted(p for p in out.rglob("*") if p.parent == out or p.parent.parent == out):
        if path.parent.name == "logs" or (path.is_dir() and path.name not in WRITTEN):
            continue
        rel = path.relative_to(out).as_posix() + ("/" if path.is_dir() else "")
        what = WRITTEN.get(path.name) or ("a plot: paths or forces at one speed" if path.suffix == ".png" else "")
        lines.append(f"  {rel:<34} {what}".rstrip())
    return "\n".join(lines)


def _force_limit() -> float:
    from core.safety import SafetyLimits

    return SafetyLimits().force_limit_n


def _refine_options(p: argparse.ArgumentParser) -> None:
    """The refinement's options of `hasten demo` and `hasten refine`; defaults: the scheduler's (core/config.py)."""
    p.add_argument("--task", choices=[*TASKS, "all"], default=RigConfig.task)
    default_speeds = list(SchedulerParams.speeds)
    speeds_help = f"e.g. 2-10 or 2,4,6 (default {speeds_text(default_speeds)})"
    p.add_argument("--speeds", type=speeds_arg, default=default_speeds, help=speeds_help)
    p.add_argument(
        "--iters", type=positive_int, default=SchedulerParams.iterations, help="iterations per speed, I (default %(default)s)"
    )
    p.add_argument("--gain", type=float, default=SchedulerParams.gain, help="learning gain l (default %(default)s)")
    add_profile_options(p)


def add_parsers(sub: argparse._SubParsersAction, json_help: str) -> None:
    sim = sub.add_parser("sim", help="play a task's demonstration N-fold faster through FDCC in MuJoCo")
    sim.add_argument("--task", choices=[*TASKS, "all"], default=RigConfig.task)
    sim.add_argument("--speed", type=speed_arg, default=1, help="speed-up factor n (>= 1; fractional: resampled on SE(3))")
    sim.add_argument("--speeds", type=speeds_arg, help="several speeds, e.g. 3-10: the playback table beside the paper's")
    sim.add_argument("--seeds", type=positive_int, default=1, help="plant/operator seeds 0..N-1; the table shows medians")
    add_profile_options(sim)
    sim.add_argument("--offset", type=offset_arg, default=RigConfig.offset, help="task position offset DX,DY in metres")
    sim.add_argument(
        "--force-limit",
        type=float,
        default=LazyDefault(_force_limit, "the follower's safety.force_limit_n"),
        help="protective stop threshold, N (default: %(default)s)",
    )
    sim.add_argument("--json", action="store_true", help=json_help)
    sim.add_argument(
        "--results", type=Path, help="with --speeds or --seeds: also write the docs results file (docs/results/calibration.json)"
    )
    sim.add_argument("--render", metavar="FILE.png", help="save the final front-camera image")
    sim.set_defaults(func=cmd_sim)

    demo = sub.add_parser("demo", help="main job: record a demonstration in simulation, refine it over the actors")
    _refine_options(demo)
    demo.add_argument("--out", help=f"output folder (default {RigConfig.out_dir}/<id>)")
    demo.add_argument(
        "--bound-shape",
        choices=("sphere", "task"),
        default=SchedulerParams.bound_shape,
        help="the refined reference's bound: the 30 mm sphere or the task-shaped one (default %(default)s)",
    )
    demo.add_argument(
        "--lockstep-window",
        type=positive_int,
        help="ticks the refinement keeps in flight (1: tick by tick; the results are the same;"
        f" default {FollowerParams.lockstep_window})",
    )
    demo.add_argument("--with-policy", action="store_true", help="then rollouts -> dataset -> ACT training -> evaluation")
    demo.add_argument("--recipe", choices=list(RECIPES), default="short", help="--with-policy: training recipe; " + RECIPE_HELP)
    demo.add_argument("--eval-rollouts", type=positive_int, default=5, help="--with-policy: rollouts per position")
    add_router_port_option(demo, starts_rig=True, default=0)
    demo.add_argument("--json", action="store_true", help=json_help)
    demo.set_defaults(func=cmd_demo)

    refine = sub.add_parser("refine", help="playback, IRLC and I2RLC of a task's demonstration, in-process on the simulator")
    _refine_options(refine)
    refine.add_argument(
        "--bound",
        type=bound_arg,
        default="task"
        if SchedulerParams.bound_shape == "task"
        else (SchedulerParams.max_deviation_m, SchedulerParams.max_deviation_rad),
        help="'task' (the task's own shape), max deviation from the demo's reference M,RAD (a sphere), or 'none'"
        f" (the paper's); default: the scheduler's ({SchedulerParams.bound_shape})",
    )
    refine.add_argument("--methods", type=methods_arg, default=SchedulerParams.methods, help="(default: all four)")
    refine.add_argument(
        "--heldout", type=int, default=SchedulerParams.heldout, help="fresh-noise replays of each final (default %(default)s)"
    )
    refine.add_argument(
        "--lirlc-adaptive",
        action="store_true",
        default=SchedulerParams.lirlc_adaptive,
        help="LIRLC's adaptive schedule: the playbacks per stage from each one's error (docs/refinement.md)",
    )
    refine.add_argument("--demo", type=int, default=0, help="which of the simulated operator's demonstrations (default 0)")
    refine.add_argument("--out", default="runs/refine", help="writes OUT/<task>/results.json and table.md")
    refine.add_argument("--json", action="store_true", help=json_help)
    refine.add_argument("--quiet", action="store_true", help="no per-iteration progress lines")
    refine.set_defaults(func=cmd_refine)
