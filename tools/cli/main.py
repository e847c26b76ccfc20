"""The `hasten` command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from core.config import ACTOR_KINDS, RigConfig, SchedulerParams
from core.tasks import TASKS
from tools.cli.common import (
    LazyDefault,
    add_profile_options,
    bound_arg,
    given,
    methods_arg,
    offset_arg,
    positive_int,
    print_json,
    profile_from_args,
    resolve_lazy,
    speed_arg,
    speeds_arg,
    speeds_text,
    stdout_to_stderr,
)
from tools.cli.il import RECIPE_NAMES, add_parsers, cmd_bench_act

# `hasten --help` and `hasten <command> --help` import nothing heavy (no MuJoCo, pinocchio, torch,
# Zenoh): every command imports what it needs in its function (tests/test_layering.py checks).


def cmd_sim(args: argparse.Namespace) -> int:
    from core.sim.profile import flatten
    from core.sim.runs import run_speed

    profile = profile_from_args(args)
    if args.task == "all" or args.speeds is not None or args.seeds > 1:
        from tools.studies.playback_table import playback_table, table_md

        tasks = list(TASKS) if args.task == "all" else [args.task]
        result = playback_table(tasks, args.speeds or [args.speed], profile, args.seeds, quiet=args.json)
        print_json(result) if args.json else print(table_md(result))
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


def cmd_bench(args: argparse.Namespace) -> int:
    from tools.bench.sim import bench_sim, print_table

    result = bench_sim(**given(args, "repeats"))
    if args.json:
        print_json(result)
    else:
        print_table(result)
    return 0


def cmd_refine(args: argparse.Namespace) -> int:
    """In-process refinement on the simulator: the fast path for experiments (no Zenoh)."""
    import sys as _sys

    from core.refine import Demonstration, RefinementConfig, compare_methods, task_bound
    from core.sim.plant import arm_for
    from core.sim.playback import SimFollower
    from core.sim.teleop import demonstrate

    def config_for(task: str) -> RefinementConfig:
        bound = task_bound(task) if args.bound == "task" else args.bound
        return RefinementConfig(
            speeds=args.speeds, iterations=args.iters, gain=args.gain, bound=bound, methods=args.methods, heldout=args.heldout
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

        result = compare_methods(follower, demo, config_for(task), task, progress=progress)  # follower.label: sessions
        result.write(out / task)
        summary[task] = result.results
        if not args.json:
            print(result.table_md)
    if args.json:
        print(json.dumps(summary if len(tasks) > 1 else summary[tasks[0]]))
    return 0


def cmd_bench_robustness(args: argparse.Namespace) -> int:
    import tempfile

    from tools.studies.robustness import main as bench_robustness

    names = {"messages": "--messages", "rate": "--rate", "seeds": "--seeds", "rollout_seeds": "--rollout-seeds"}
    names["recorder_kills"] = "--recorder-kills"
    argv = [x for key, value in given(args, *names).items() for x in (names[key], str(value))]
    argv += ["--only", args.only] if args.only else []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out) if args.out else Path(tmp) / "robustness.json"
        argv += ["--json", str(out)]
        with stdout_to_stderr(args.json):  # its per-part results and progress
            code = bench_robustness(argv)
        if args.json:
            print_json(json.loads(out.read_text()) if out.exists() else {"exit_code": code})
    return code


def cmd_bench_step(args: argparse.Namespace) -> int:
    from tools.studies.step import bench_step, print_table

    result = bench_step()
    print_json(result) if args.json else print_table(result)
    return 0


def cmd_bench_peg_plant(args: argparse.Namespace) -> int:
    from tools.studies.peg_plant import bench_peg_plant, peg_plant_table

    result = bench_peg_plant()
    print_json(result) if args.json else print(peg_plant_table(result))
    return 0


def cmd_bench_hold(args: argparse.Namespace) -> int:
    from tools.studies.hold import bench_hold, hold_table

    result = bench_hold()
    print_json(result) if args.json else print(hold_table(result))
    return 0


def cmd_bench_servoj(args: argparse.Namespace) -> int:
    from tools.bench.servoj import bench_servoj, servoj_table

    with stdout_to_stderr(args.json):
        result = bench_servoj(**given(args, "duration_s", "repeats"))
    print_json(result) if args.json else print(servoj_table(result), end="")
    return 0


def cmd_bench_methods(args: argparse.Namespace) -> int:
    from tools.studies.methods import ablations_table, bench_ablations, bench_methods, methods_table

    tasks = {"tasks": (args.task,)} if args.task else {}
    bounds = {"bounds": (args.bound,)} if args.bound else {}
    with stdout_to_stderr(args.json):
        if args.ablations:
            result = bench_ablations(**tasks, **given(args, "demos", "heldout"))
        else:
            result = bench_methods(**tasks, **given(args, "demos", "heldout", "speeds", "methods", "at"), **bounds)
    print_json(result) if args.json else print((ablations_table if args.ablations else methods_table)(result))
    return 0


def cmd_bench_act_lerobot(args: argparse.Namespace) -> int:
    from tools.studies.act_lerobot import act_lerobot_table, bench_act_lerobot

    with stdout_to_stderr(args.json):
        result = bench_act_lerobot(args.dataset, **given(args, "steps", "batch", "held_out"))
    print_json(result) if args.json else print(act_lerobot_table(result))
    return 0


def cmd_bench_refine(args: argparse.Namespace) -> int:
    import inspect

    from tools.bench.refine import bench_refine

    repeats = args.repeats or inspect.signature(bench_refine).parameters["repeats"].default
    r = bench_refine(repeats=repeats)
    if args.json:
        print_json(r)
    else:
        print(
            f"I2RLC schedule (flat-erase, 2..10x, I=3): {r['schedule_wall_s']:.2f} s wall"
            f" for {r['schedule_sim_s']:.1f} s simulated = {r['realtime_factor']:.1f}x real time (in-process)"
        )
        print(f"DTW of two 3,000-sample trajectories: {r['dtw_3000_ms']:.1f} ms (median of {max(repeats, 3)})")
    return 0


def cmd_bench_zenoh(args: argparse.Namespace) -> int:
    from tools.bench.zenoh_bench import SECURITY_DURATION_S, bench_security, bench_zenoh, security_table

    if args.security:  # only the open / mtls comparison
        result = bench_security(duration_s=SECURITY_DURATION_S if args.duration is None else args.duration, repeats=args.repeats)
        print(json.dumps(result) if args.json else security_table(result))
        return 0
    duration = 60.0 if args.duration is None else args.duration
    result = bench_zenoh(duration_s=duration, repeats=args.repeats)
    if args.json:
        print(json.dumps(result))
    else:
        lat, loop = result["latency_us"], result["loop_period_us"]
        print(f"leader -> follower latency   p50 {lat['p50']:.0f} us   p99 {lat['p99']:.0f} us  (median of {args.repeats} runs)")
        print(
            f"follower 500 Hz loop period  p50 {loop['p50']:.0f} us   p99 {loop['p99']:.0f} us   p99.9 {loop['p999']:.0f} us"
            f"   missed deadlines {result['missed_deadlines']} of {result['loop_ticks']} over {duration:.0f} s"
        )
        st = result["stalled_recorder"]
        print(
            f"  recorder stopped 2 s         p50 {st['loop_period_us']['p50']:.0f} us   p99 {st['loop_period_us']['p99']:.0f} us"
            f"   p99.9 {st['loop_period_us']['p999']:.0f} us   during the stall: max {st['stall_max_us']:.0f} us,"
            f" missed {st['stall_missed']} of {st['stall_steps']}"
        )
        print(
            f"lockstep rig                 {result['lockstep_realtime_factor']:.1f}x real time recorded,"
            f" {result['lockstep_realtime_factor_unrecorded']:.1f}x unrecorded (peg-in-hole, no camera)"
        )
        print(
            f"recorder                     {result['recorder_msgs_per_s']:.0f} msgs/s, lost {result['recorder_lost']},"
            f" CPU {100 * result['recorder_cpu_share']:.0f} % of a core"
        )
        sec = result["security"]
        print(f"cost of security (open vs mtls through the host router, {sec['duration_s']:.0f} s loops, interleaved):")
        print(security_table(sec))
    return 0


def _overrides(args: argparse.Namespace) -> dict:
    from core.config import parse_set

    out = parse_set(getattr(args, "set", None) or [])
    if getattr(args, "task", None):
        out["rig.task"] = args.task
    return out


def _passthrough(args: argparse.Namespace) -> list[str]:
    """The overrides again, as arguments for the actor processes."""
    extra = ["--task", args.task] if getattr(args, "task", None) else []
    for item in getattr(args, "set", None) or []:
        extra += ["--set", item]
    return extra


def cmd_launch(args: argparse.Namespace) -> int:
    from actors.recorder import session_path
    from actors.supervisor import Supervisor, new_session_id
    from core.config import load_config

    config = load_config(args.config, _overrides(args), host=args.host)
    session = args.session or new_session_id(config.rig.out_dir)
    with stdout_to_stderr(args.json):  # the actors' own output
        code = Supervisor(config, args.host, session, _passthrough(args)).run()
    recorders = [a for a in config.actors_on(args.host) if a.kind == "recorder"]
    path = None
    if recorders:
        path = Path(recorders[0].params.path) if recorders[0].params.path else session_path(config.rig.out_dir, session)
    if args.json:
        from tools.cli.inspect_mcap import inspect_report

        written = path is not None and path.exists()
        summary = {"session": session, "exit_code": code, "recording": str(path) if path else None, "written": written}
        summary["inspect"] = inspect_report(path) if written else None
        print_json(summary)
    elif path is not None:
        print(f"session {session}: {path}" + ("" if path.exists() else " (not written)"))
        if path.exists() and not args.quiet:
            cmd_inspect(argparse.Namespace(file=str(path), json=False))
    return code


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job: a teleoperated demonstration in the simulator, refined with playback, IRLC and
    I2RLC through the actors, for one task or all three; with --with-policy also the IL pipeline."""
    from actors.supervisor import new_session_id
    from tools.cli.rig_runs import record_and_refine, use_profile

    profile = profile_from_args(args)  # checked here, before any actor starts
    use_profile(args.profile, args.plant)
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
    with stdout_to_stderr(args.json):  # the actors' progress and tables
        for task in tasks:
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
        if summary["exit_code"] == 0:
            print(f"recorded and refined: {out}/")
            if args.with_policy:
                from tools.cli.il_pipeline import with_policy

                summary["exit_code"], summary["policy"] = with_policy(args, out, tasks)
                if (out / "il_tables.md").exists():
                    summary["il_tables"] = str(out / "il_tables.md")
    if args.json:
        print_json(summary)
    return summary["exit_code"]


def cmd_actor(args: argparse.Namespace) -> int:
    import importlib

    from core.config import check_paths, load_config

    config = load_config(args.config, _overrides(args), paths=False)
    if args.name not in config.actors:
        raise ValueError(f"{args.config}: no actor named {args.name!r} (have: {', '.join(config.actors)})")
    check_paths(config, [args.name])  # the files it reads must exist here, where it runs
    module, cls = ACTOR_KINDS[config.actors[args.name].kind].entry.split(":")
    actor = getattr(importlib.import_module(module), cls)(args.name, config, args.session or "", args.launch or "")
    return actor.main()


def cmd_router(args: argparse.Namespace) -> int:
    from actors.router import run_router
    from core.config import load_config

    config = load_config(args.config, host=args.host, paths=False)
    if args.host not in config.hosts:
        raise ValueError(f"{args.config}: no host named {args.host!r} in [hosts] (have: {', '.join(config.hosts) or 'none'})")
    from core.config import check_key_files

    check_key_files(config, args.host)
    return run_router(config, args.host)


def cmd_reset(args: argparse.Namespace) -> int:
    """An operator clears the follower's protective stop, with the operator's own credentials."""
    import msgpack

    from actors.runtime import open_session
    from core.config import load_config
    from core.keys import RigKeys
    from core.network import Identity

    config = load_config(args.config, paths=False)
    host = args.host or (next(iter(config.hosts)) if len(config.hosts) == 1 else None)
    session = open_session(config, Identity("operator", args.operator), host)
    try:
        replies = list(session.get(RigKeys(config.rig.namespace).rpc("follower", "reset"), timeout=args.timeout))
    finally:
        session.close()
    if not replies:
        print("no reply: the follower is not running, or this identity may not reset (see the router's log)")
        return 1
    if replies[0].ok is None:
        print(f"refused: {msgpack.unpackb(replies[0].err.payload.to_bytes())}")
        return 1
    reply = msgpack.unpackb(replies[0].ok.payload.to_bytes())
    print("protective stop cleared" if reply.get("cleared") else "no protective stop was active: nothing changed")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    """A read-only live view of a running rig over Foxglove's WebSocket protocol (tools/view/live.py)."""
    from core.config import load_config
    from tools.view.live import run_view

    config = load_config(args.config, paths=False)
    host = args.host or (next(iter(config.hosts)) if len(config.hosts) == 1 else None)
    page_port = args.page_port if args.page else None
    return run_view(
        config, host=host, ws_host=args.bind, port=args.port, viewer=args.viewer, rate_hz=args.rate, page_port=page_port
    )


def cmd_doctor(args: argparse.Namespace) -> int:
    """Before a session on hardware: robot, controller, F/T, joints, leader bus, calibration, Zenoh, clocks."""
    from tools.lab.doctor import main as doctor_main

    return doctor_main(args.config, args.host, args.json)


def cmd_replay(args: argparse.Namespace) -> int:
    """A recording republished onto Zenoh with its timing (tools/cli/replay.py: what is sent, what never)."""
    from core.config import load_config
    from tools.cli.replay import replay, report_text

    config = load_config(args.config, paths=False)
    host = args.host or (next(iter(config.hosts)) if len(config.hosts) == 1 else None)
    report = replay(
        config,
        args.file,
        episode=args.episode,
        speed=args.speed,
        as_fast_as_possible=args.as_fast_as_possible,
        commands=args.commands,
        host=host,
        wait_s=args.wait,
    )
    print_json(report) if args.json else print(report_text(report))
    return 0


def cmd_inspect(args: argparse.Namespace) -> int:
    from tools.cli.inspect_mcap import inspect_report

    path = Path(args.file)
    if not path.exists():
        raise ValueError(f"{path}: no such file")
    report = inspect_report(path)
    if args.json:
        print_json(report)
        return 0
    print(f"{path}{'  (truncated: no footer; complete messages recovered)' if report['truncated'] else ''}")
    if len(report["parts"]) > 1:
        for part in report["parts"]:
            cut = "  (no footer: its recorder was killed)" if part["truncated"] else ""
            print(f"  part {part['path']}: {part['messages']} messages{cut}")
    width = max([len(c["topic"]) for c in report["channels"]] + [5])
    print(f"{'topic':<{width}}  {'count':>8}  {'rate Hz':>9}")
    for c in report["channels"]:
        print(f"{c['topic']:<{width}}  {c['count']:>8}  {c['rate_hz']:>9.2f}")
    for e in report["episodes"]:
        end = e["end_ns"]
        span = f"{(end - e['start_ns']) / 1e9:.2f} s" if end is not None else "unfinished"
        print(f"episode {e['kind']} {e['task']} speed {e.get('speed', 1)} {e.get('method', '')}: {span}")
    for e in report["aborted"]:
        print(f"aborted episode {e['episode']} {e['kind']} {e['task']} {e.get('method', '')} (run again as a later episode)")
    return 0


JSON_HELP = "print exactly one JSON object on stdout (its keys: docs/cli.md); progress goes to stderr"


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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hasten", description="Fast contact-rich demonstrations: IRLC/I2RLC and ACT.")
    sub = parser.add_subparsers(dest="command", required=True)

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
    sim.add_argument("--json", action="store_true", help=JSON_HELP)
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
    demo.add_argument("--with-policy", action="store_true", help="then rollouts -> dataset -> ACT training -> evaluation")
    demo.add_argument("--recipe", choices=RECIPE_NAMES, default="short", help="--with-policy: training recipe")
    demo.add_argument("--eval-rollouts", type=positive_int, default=5, help="--with-policy: rollouts per position")
    demo.add_argument("--json", action="store_true", help=JSON_HELP)
    sub.add_parser("sweep", help="IRLC vs I2RLC over a grid of plant parameters, through the actors (hasten sweep --help)")
    sub.add_parser("paper", help="a hasten demo run's tables beside the paper's, its claims tested (hasten paper RUN_DIR)")
    demo.set_defaults(func=cmd_demo)

    refine = sub.add_parser("refine", help="playback, IRLC and I2RLC of a task's demonstration, in-process on the simulator")
    _refine_options(refine)
    refine.add_argument(
        "--bound",
        type=bound_arg,
        default=(SchedulerParams.max_deviation_m, SchedulerParams.max_deviation_rad),
        help="max deviation from the demo's reference, M,RAD, or 'none' (the paper's); default: the scheduler's",
    )
    refine.add_argument("--methods", type=methods_arg, default=("playback", "irlc", "i2rlc", "lirlc"), help="(default: all four)")
    refine.add_argument(
        "--heldout", type=int, default=SchedulerParams.heldout, help="fresh-noise replays of each final (default %(default)s)"
    )
    refine.add_argument("--demo", type=int, default=0, help="which of the simulated operator's demonstrations (default 0)")
    refine.add_argument("--out", default="runs/refine", help="writes OUT/<task>/results.json and table.md")
    refine.add_argument("--json", action="store_true", help=JSON_HELP)
    refine.add_argument("--quiet", action="store_true", help="no per-iteration progress lines")
    refine.set_defaults(func=cmd_refine)

    launch = sub.add_parser("launch", help="start the actors a supervisor config assigns to this host")
    launch.add_argument("config")
    launch.add_argument("--host", help="only the actors with this host (default: all)")
    launch.add_argument("--task", choices=TASKS, help="override rig.task")
    launch.add_argument("--session", help="session id (default: a timestamp)")
    launch.add_argument("--quiet", action="store_true", help="do not print the recording's summary at the end")
    launch.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help='override a config value (TOML), e.g. rig.task="peg-in-hole"'
    )
    launch.add_argument("--json", action="store_true", help=JSON_HELP + " (a summary when the rig stops)")
    launch.set_defaults(func=cmd_launch)

    actor = sub.add_parser("actor", help="run one actor of a config in this process")
    actor.add_argument("name")
    actor.add_argument("--config", required=True)
    actor.add_argument("--task", choices=TASKS, help="override rig.task")
    actor.add_argument("--session", help="session id (recorder: runs/<id>/session.mcap)")
    actor.add_argument("--launch", help="the supervisor run this actor belongs to (a restarted recorder continues its recording)")
    actor.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config value (TOML)")
    actor.set_defaults(func=cmd_actor)

    router = sub.add_parser("router", help="run one host's Zenoh router of a config with [hosts] (the supervisor does)")
    router.add_argument("--config", required=True)
    router.add_argument("--host", required=True)
    router.set_defaults(func=cmd_router)

    reset = sub.add_parser("reset", help="clear the follower's protective stop, as a named operator")
    reset.add_argument("--config", required=True)
    reset.add_argument("--as", dest="operator", required=True, metavar="OPERATOR", help="one of [zenoh] operators")
    reset.add_argument("--host", help="the host this runs on (its router is used; default: the only host)")
    reset.add_argument("--timeout", type=float, default=5.0)
    reset.set_defaults(func=cmd_reset)

    view = sub.add_parser("view", help="a read-only live view of a running rig for Foxglove (its WebSocket protocol)")
    view.add_argument("--config", required=True)
    view.add_argument("--host", help="the host this runs on, on a rig with [hosts] (its router is used; default: the only host)")
    view.add_argument("--port", type=int, default=8765, help="the WebSocket port (default 8765)")
    view.add_argument("--bind", default="127.0.0.1", help="the address the WebSocket server listens on (default 127.0.0.1)")
    view.add_argument("--as", dest="viewer", metavar="VIEWER", help="one of [zenoh] viewers (mtls; default: the only one)")
    view.add_argument("--rate", type=float, default=50.0, help="most follower transforms/poses per second (default 50)")
    view.add_argument("--page", action="store_true", help="also serve a live browser page, for people without Foxglove")
    view.add_argument("--page-port", type=int, default=8080, help="the page's HTTP port, on --bind (default 8080)")
    view.set_defaults(func=cmd_view)

    doctor = sub.add_parser("doctor", help="before a session on hardware: what this machine reaches, and what is wrong")
    doctor.add_argument("--config", required=True)
    doctor.add_argument("--host", help="the host this runs on: its actors and its router (default: every actor, every host)")
    doctor.add_argument("--json", action="store_true", help=JSON_HELP)
    doctor.set_defaults(func=cmd_doctor)

    from tools.lab.keys import add_parser as add_keys_parser

    add_keys_parser(sub)

    rep = sub.add_parser("replay", help="republish a session MCAP onto Zenoh with its timing (never the follower's commands)")
    rep.add_argument("file", metavar="SESSION.mcap")
    rep.add_argument("--config", required=True, help="the recorded rig's config (its namespace, followers, network)")
    rep.add_argument("--episode", type=int, help="only this episode (its id), from its start marker to its end marker")
    pace = rep.add_mutually_exclusive_group()
    pace.add_argument("--speed", type=float, default=1.0, help="divide the recorded gaps by this (default 1)")
    pace.add_argument("--as-fast-as-possible", action="store_true", help="send in order without waiting")
    rep.add_argument("--commands", action="store_true", help="also the keys a follower obeys (sim followers only)")
    rep.add_argument("--host", help="the host this runs on, on a rig with [hosts] (default: the only host)")
    rep.add_argument("--wait", type=float, default=5.0, help="seconds to wait for subscribers first (default 5)")
    rep.add_argument("--json", action="store_true", help=JSON_HELP)
    rep.set_defaults(func=cmd_replay)

    insp = sub.add_parser("inspect", help="channels, episodes and truncation of a session MCAP")
    insp.add_argument("file")
    insp.add_argument("--json", action="store_true", help=JSON_HELP)
    insp.set_defaults(func=cmd_inspect)

    from tools.cli.recover import add_parser as add_recover_parser

    add_recover_parser(sub, JSON_HELP)

    from tools.exports.foxglove import add_parser as add_export_foxglove_parser

    export = sub.add_parser("export", help="a session MCAP in another tool's format (hasten export foxglove)")
    export_sub = export.add_subparsers(dest="export", required=True)
    add_export_foxglove_parser(export_sub, JSON_HELP)
    from tools.exports.video import add_parser as add_export_video_parser  # PyAV loads only when a video is written

    add_export_video_parser(export_sub, JSON_HELP)

    add_parsers(sub, JSON_HELP)

    bench = sub.add_parser("bench", help="benchmarks")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    # Repeats and sizes left out are the benchmark functions' own defaults.
    bench_sim_p = bench_sub.add_parser("sim", help="MuJoCo vs MuJoCo + FDCC + sensing, per scene")
    bench_sim_p.add_argument("--json", action="store_true", help=JSON_HELP)
    bench_sim_p.add_argument("--repeats", type=positive_int, help="(default: the benchmark's)")
    bench_sim_p.set_defaults(func=cmd_bench)
    bench_step_p = bench_sub.add_parser("step", help="free-space step response of the whole rig, per profile")
    bench_step_p.add_argument("--json", action="store_true", help=JSON_HELP)
    bench_step_p.set_defaults(func=cmd_bench_step)
    bench_peg_p = bench_sub.add_parser(
        "peg-plant", help="the peg's demonstration replayed in new sittings and shifted: the mount's give vs rigid"
    )
    bench_peg_p.add_argument("--json", action="store_true", help=JSON_HELP)
    bench_peg_p.set_defaults(func=cmd_bench_peg_plant)
    bench_hold_p = bench_sub.add_parser("hold", help="tool travel after the stream stops: hold in place vs the last target")
    bench_hold_p.add_argument("--json", action="store_true", help=JSON_HELP)
    bench_hold_p.set_defaults(func=cmd_bench_hold)
    bench_servoj_p = bench_sub.add_parser(
        "servoj", help="servoJ at 500 Hz through the UR emulator: bare ur_rtde loop vs the follower's loop, controller side"
    )
    bench_servoj_p.add_argument("--json", action="store_true", help=JSON_HELP)
    bench_servoj_p.add_argument("--duration", dest="duration_s", type=float, help="seconds per loop run (default 5)")
    bench_servoj_p.add_argument("--repeats", type=positive_int, help="runs of each loop, interleaved (default 5)")
    bench_servoj_p.set_defaults(func=cmd_bench_servoj)
    bench_methods_p = bench_sub.add_parser(
        "methods", help="playback, IRLC, I2RLC, LIRLC on several demonstrations, sphere vs task bound (in-process)"
    )
    bench_methods_p.add_argument("--task", choices=TASKS, help="one task (default: all three)")
    bench_methods_p.add_argument("--demos", type=positive_int, help="demonstrations per task (default 3)")
    bench_methods_p.add_argument("--heldout", type=positive_int, help="fresh-noise replays per final (default 3)")
    bench_methods_p.add_argument("--speeds", type=speeds_arg, help="refined speeds (default 2-10), e.g. 2-10,12,15")
    bench_methods_p.add_argument("--methods", type=methods_arg, help="(default: all four)")
    bench_methods_p.add_argument("--bound", choices=("sphere", "task"), help="one bound (default: both)")
    bench_methods_p.add_argument("--at", type=speed_arg, help="the speed the table reports (default: each method's top)")
    bench_methods_p.add_argument("--ablations", action="store_true", help="lirlc with each part off alone (erasing tasks)")
    bench_methods_p.add_argument("--json", action="store_true", help=JSON_HELP)
    bench_methods_p.set_defaults(func=cmd_bench_methods)
    bench_actlr_p = bench_sub.add_parser(
        "act-lerobot", help="LeRobot's own ACT vs hasten's ACT on one LeRobot dataset hasten wrote (held-out error)"
    )
    bench_actlr_p.add_argument("dataset", help="a LeRobot v3 dataset folder (hasten dataset --format lerobot)")
    bench_actlr_p.add_argument("--steps", type=positive_int, help="training steps of each (default 2000)")
    bench_actlr_p.add_argument("--batch", type=positive_int, help="(default 8)")
    bench_actlr_p.add_argument("--held-out", type=positive_int, help="last K episodes scored, not trained on (default 6)")
    bench_actlr_p.add_argument("--json", action="store_true", help=JSON_HELP)
    bench_actlr_p.set_defaults(func=cmd_bench_act_lerobot)
    bench_refine_p = bench_sub.add_parser("refine", help="I2RLC schedule wall vs simulated time, DTW cost")
    bench_refine_p.add_argument("--json", action="store_true", help=JSON_HELP)
    bench_refine_p.add_argument("--repeats", type=positive_int, help="(default: the benchmark's)")
    bench_refine_p.set_defaults(func=cmd_bench_refine)
    bench_zenoh_p = bench_sub.add_parser(
        "zenoh", help="latency, loop jitter, lockstep speed, recorder throughput, cost of security (open vs mtls)"
    )
    bench_zenoh_p.add_argument("--json", action="store_true", help=JSON_HELP)
    bench_zenoh_p.add_argument(
        "--duration", type=float, help="seconds of follower loop to measure (default 60; per run with --security: 10)"
    )
    bench_zenoh_p.add_argument("--repeats", type=positive_int, default=3)
    bench_zenoh_p.add_argument(
        "--security", action="store_true", help="only the cost of security: open vs mtls through the host router, interleaved"
    )
    bench_zenoh_p.set_defaults(func=cmd_bench_zenoh)
    rob = bench_sub.add_parser("robustness", help="fuzz every key (100k messages), kill -9 at random moments, data lost per kill")
    rob.add_argument("--messages", type=positive_int, help="fuzzed messages in the realtime runs (default 100000)")
    rob.add_argument("--rate", type=float, help="flood rate asked for, messages/s")
    rob.add_argument("--seeds", type=positive_int, help="refinements killed at random moments")
    rob.add_argument("--rollout-seeds", type=positive_int)
    rob.add_argument("--recorder-kills", type=positive_int)
    rob.add_argument("--only", choices=("fuzz", "kills"))
    rob.add_argument("--out", type=Path, help="also write the results to this file")
    rob.add_argument("--json", action="store_true", help=JSON_HELP)
    rob.set_defaults(func=cmd_bench_robustness)
    bench_act_p = bench_sub.add_parser("act", help="ACT chunk inference latency, training steps/s, parameters")
    bench_act_p.add_argument("--json", action="store_true", help=JSON_HELP)
    bench_act_p.add_argument("--repeats", type=positive_int, help="(default: the benchmark's)")
    bench_act_p.set_defaults(func=cmd_bench_act)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["sweep"]:  # its own parser (tools/studies/sweep.py): grid points run in worker processes
        from tools.studies.sweep import main as sweep_main

        return sweep_main(argv[1:])
    if argv[:1] == ["paper"]:  # a run's results beside the paper's (tools/studies/paper.py)
        from tools.studies.paper import main as paper_main

        return paper_main(argv[1:])
    args = resolve_lazy(build_parser().parse_args(argv))
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, ConnectionError) as exc:
        print(f"hasten: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
