"""The `hasten` command line."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from core.sim.scenes import TASKS


def _offset(text: str) -> tuple[float, float]:
    try:
        dx, dy = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--offset wants DX,DY in metres (e.g. 0.03,0), got {text!r}") from None
    return dx, dy


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def cmd_sim(args: argparse.Namespace) -> int:
    from core.sim.runs import run_speed

    run = run_speed(args.task, args.speed, args.offset, force_limit_n=args.force_limit, render=bool(args.render))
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

    result = bench_sim(repeats=args.repeats)
    if args.json:
        print(json.dumps(result))
    else:
        print_table(result)
    return 0


def _speeds(text: str) -> list[int]:
    try:
        if "-" in text:
            lo, hi = (int(x) for x in text.split("-"))
            return list(range(lo, hi + 1))
        return [int(x) for x in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--speeds wants 2-10 or 2,4,6, got {text!r}") from None


def _bound(text: str) -> tuple[float, float] | None:
    if text.lower() == "none":
        return None
    try:
        m, rad = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--bound wants M,RAD (e.g. 0.03,0.3) or none, got {text!r}") from None
    return m, rad


def cmd_refine(args: argparse.Namespace) -> int:
    """In-process refinement on the simulator: the fast path for experiments (no Zenoh)."""
    import sys as _sys

    from core.refine import Demonstration, RefinementConfig, compare_methods, results_table_md, save_references
    from core.sim.demos import demo_reference
    from core.sim.env import SimArm
    from core.sim.playback import SimFollower
    from core.sim.scenes import build_scene

    config = RefinementConfig(speeds=args.speeds, iterations=args.iters, gain=args.gain, bound=args.bound)
    tasks = list(TASKS) if args.task == "all" else [args.task]
    out = Path(args.out)
    summary = {}
    for task in tasks:
        scene = build_scene(task)
        follower = SimFollower(SimArm(scene))
        ref = demo_reference(scene)
        demo = Demonstration(reference=ref, measured=follower.execute(ref).measured)

        def progress(it, task=task) -> None:
            stop = "  PROTECTIVE STOP" if it.protective_stop else ""
            print(
                f"[{task}] {it.method:>8} {it.speed:>2}x iteration {it.iteration:>2}: DTW {it.dtw_mm:7.3f} mm{stop}",
                file=_sys.stderr,
            )

        finals: dict = {}

        def keep_final(it, progress=progress, finals=finals) -> None:
            finals[(it.method, it.speed)] = it.reference  # the last one per method and speed is the final
            if not args.quiet:
                progress(it)

        results = compare_methods(follower.execute, demo, config, task, progress=keep_final)
        (out / task).mkdir(parents=True, exist_ok=True)
        save_references(out / task / "references.npz", finals)
        (out / task / "results.json").write_text(json.dumps(results, indent=1))
        table = results_table_md(results)
        (out / task / "table.md").write_text(table)
        summary[task] = results
        if not args.json:
            print(table)
    if args.json:
        print(json.dumps(summary if len(tasks) > 1 else summary[tasks[0]]))
    return 0


def cmd_bench_robustness(args: argparse.Namespace) -> int:
    from tools.bench.robustness import main as bench_robustness

    argv = ["--messages", str(args.messages), "--rate", str(args.rate), "--seeds", str(args.seeds)]
    argv += ["--rollout-seeds", str(args.rollout_seeds), "--recorder-kills", str(args.recorder_kills)]
    argv += ["--only", args.only] if args.only else []
    argv += ["--json", str(args.json)] if args.json else []
    return bench_robustness(argv)


def cmd_bench_refine(args: argparse.Namespace) -> int:
    from tools.bench.refine import bench_refine

    r = bench_refine(repeats=args.repeats)
    if args.json:
        print(json.dumps(r))
    else:
        print(
            f"I2RLC schedule (flat-erase, 2..10x, I=3): {r['schedule_wall_s']:.2f} s wall"
            f" for {r['schedule_sim_s']:.1f} s simulated = {r['realtime_factor']:.1f}x real time (in-process)"
        )
        print(f"DTW of two 3,000-sample trajectories: {r['dtw_3000_ms']:.1f} ms (median of {max(args.repeats, 3)})")
    return 0


def cmd_bench_zenoh(args: argparse.Namespace) -> int:
    from tools.bench.zenoh_bench import bench_zenoh

    result = bench_zenoh(duration_s=args.duration, repeats=args.repeats)
    if args.json:
        print(json.dumps(result))
    else:
        lat, loop = result["latency_us"], result["loop_period_us"]
        print(f"leader -> follower latency   p50 {lat['p50']:.0f} us   p99 {lat['p99']:.0f} us  (median of {args.repeats} runs)")
        print(
            f"follower 500 Hz loop period  p50 {loop['p50']:.0f} us   p99 {loop['p99']:.0f} us   p99.9 {loop['p999']:.0f} us"
            f"   missed deadlines {result['missed_deadlines']} of {result['loop_ticks']} over {args.duration:.0f} s"
        )
        print(f"lockstep rig                 {result['lockstep_realtime_factor']:.1f}x real time (peg-in-hole, no camera)")
        print(
            f"recorder                     {result['recorder_msgs_per_s']:.0f} msgs/s, lost {result['recorder_lost']},"
            f" CPU {100 * result['recorder_cpu_share']:.0f} % of a core"
        )
    return 0


ACTOR_CLASSES = {
    "follower": "actors.follower:FollowerActor",
    "leader": "actors.leader:LeaderActor",
    "recorder": "actors.recorder:RecorderActor",
    "scheduler": "actors.scheduler:SchedulerActor",
    "policy": "actors.policy:PolicyActor",
}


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
    from actors.supervisor import Supervisor, new_session_id
    from core.config import load_config

    config = load_config(args.config, _overrides(args))
    session = args.session or new_session_id(config.rig.out_dir)
    code = Supervisor(config, args.host, session, _passthrough(args)).run()
    recorders = [a for a in config.actors_on(args.host) if a.kind == "recorder"]
    if recorders:
        from actors.recorder import session_path

        path = Path(recorders[0].params.path) if recorders[0].params.path else session_path(config.rig.out_dir, session)
        print(f"session {session}: {path}" + ("" if path.exists() else " (not written)"))
        if path.exists() and not args.quiet:
            cmd_inspect(argparse.Namespace(file=str(path), json=False))
    return code


ROOT_DEPLOY = Path(__file__).resolve().parents[1] / "deploy"


def run_rig(config_path: Path, sets: list[str], out: Path, label: str) -> int:
    """One supervisor run of a deploy config with overrides, its actors' logs under out/logs/."""
    from actors.supervisor import Supervisor
    from core.config import load_config, parse_set

    log = out / "logs" / f"{label.replace(' ', '-')}-{config_path.stem}.jsonl"
    print(f"[{label}] {config_path.name} (actor logs: {log})", flush=True)
    config = load_config(config_path, parse_set(sets))
    extra = [x for item in sets for x in ("--set", item)]
    code = Supervisor(config, None, out.name, extra, log_path=log).run()
    if code != 0:
        print(f"hasten: {config_path.name} for {label} failed (exit {code}); see {log}", file=sys.stderr)
    return code


def record_and_refine(
    task: str, task_dir: Path, demo_mcap: Path, out: Path, speeds: list[int], iters: int, gain: float,
    offset: tuple[float, float] = (0.0, 0.0), methods: tuple[str, ...] = ("playback", "irlc", "i2rlc"), label: str = "",
) -> int:  # fmt: skip
    """A teleoperated demonstration (sim-teleop.toml) refined over the actors (sim-refine.toml)."""
    task_dir.mkdir(parents=True, exist_ok=True)
    rig = [f'rig.task="{task}"', f"rig.offset=[{offset[0]}, {offset[1]}]"]
    methods_toml = "[" + ", ".join(f'"{m}"' for m in methods) + "]"
    runs = [
        (ROOT_DEPLOY / "sim-teleop.toml", [*rig, f'actors.recorder.path="{demo_mcap}"']),
        (
            ROOT_DEPLOY / "sim-refine.toml",
            [
                *rig,
                f'actors.recorder.path="{task_dir / "refine.mcap"}"',
                f'actors.scheduler.session="{demo_mcap}"',
                f'actors.scheduler.out="{task_dir}"',
                "actors.scheduler.speeds=[" + ", ".join(str(n) for n in speeds) + "]",
                f"actors.scheduler.iterations={iters}",
                f"actors.scheduler.gain={gain}",
                f"actors.scheduler.methods={methods_toml}",
            ],
        ),
    ]
    for config_path, sets in runs:
        code = run_rig(config_path, sets, out, label or task)
        if code != 0:
            return code
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job: a teleoperated demonstration in the simulator, refined with playback, IRLC and
    I2RLC through the actors, for one task or all three; with --with-policy also the IL pipeline."""
    from actors.supervisor import new_session_id

    out = Path(args.out) if args.out else Path("runs") / new_session_id("runs")
    tasks = list(TASKS) if args.task == "all" else [args.task]
    recorded = [p for p in [out / "session.mcap", *(out / t / "session.mcap" for t in tasks)] if p.exists()]
    if recorded:
        raise ValueError(f"{recorded[0]} exists: recordings are never overwritten; give hasten demo a new --out")
    for task in tasks:
        task_dir = out / task
        demo_mcap = out / "session.mcap" if len(tasks) == 1 else task_dir / "session.mcap"
        code = record_and_refine(task, task_dir, demo_mcap, out, args.speeds, args.iters, args.gain)
        if code != 0:
            return code
        # (the scheduler has printed this task's tables)
    print(f"recorded and refined: {out}/")
    if args.with_policy:
        from tools.il_pipeline import with_policy

        return with_policy(args, out, tasks)
    return 0


def cmd_actor(args: argparse.Namespace) -> int:
    import importlib

    from core.config import load_config

    config = load_config(args.config, _overrides(args))
    if args.name not in config.actors:
        raise ValueError(f"{args.config}: no actor named {args.name!r} (have: {', '.join(config.actors)})")
    module, cls = ACTOR_CLASSES[config.actors[args.name].kind].split(":")
    actor = getattr(importlib.import_module(module), cls)(args.name, config, args.session or "", args.launch or "")
    return actor.main()


def cmd_inspect(args: argparse.Namespace) -> int:
    from tools.inspect_mcap import inspect_report

    path = Path(args.file)
    if not path.exists():
        raise ValueError(f"{path}: no such file")
    report = inspect_report(path)
    if args.json:
        print(json.dumps(report))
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hasten", description="Fast contact-rich demonstrations: IRLC/I2RLC and ACT.")
    sub = parser.add_subparsers(dest="command", required=True)

    sim = sub.add_parser("sim", help="play a task's demonstration N-fold faster through FDCC in MuJoCo")
    sim.add_argument("--task", choices=TASKS, default="flat-erase")
    sim.add_argument("--speed", type=_positive_int, default=1, help="speed-up factor n (downsampling)")
    sim.add_argument("--offset", type=_offset, default=(0.0, 0.0), help="task position offset DX,DY in metres")
    sim.add_argument("--force-limit", type=float, default=50.0, help="protective stop threshold, N")
    sim.add_argument("--json", action="store_true", help="print one JSON object")
    sim.add_argument("--render", metavar="FILE.png", help="save the final front-camera image")
    sim.set_defaults(func=cmd_sim)

    demo = sub.add_parser("demo", help="main job: record a demonstration in simulation, refine it over the actors")
    demo.add_argument("--task", choices=[*TASKS, "all"], default="flat-erase")
    demo.add_argument("--out", help="output folder (default runs/<id>)")
    demo.add_argument("--speeds", type=_speeds, default=list(range(2, 11)), help="e.g. 2-10 (default) or 2,4,6")
    demo.add_argument("--iters", type=_positive_int, default=3, help="iterations per speed (I)")
    demo.add_argument("--gain", type=float, default=0.4, help="learning gain l")
    demo.add_argument("--with-policy", action="store_true", help="then rollouts -> dataset -> ACT training -> evaluation")
    demo.add_argument("--recipe", choices=["default", "short", "tiny"], default="short", help="--with-policy: training recipe")
    demo.add_argument("--eval-rollouts", type=_positive_int, default=5, help="--with-policy: rollouts per position")
    demo.set_defaults(func=cmd_demo)

    refine = sub.add_parser("refine", help="playback, IRLC and I2RLC of a task's demonstration, in-process on the simulator")
    refine.add_argument("--task", choices=[*TASKS, "all"], default="flat-erase")
    refine.add_argument("--speeds", type=_speeds, default=list(range(2, 11)), help="e.g. 2-10 (default) or 2,4,6")
    refine.add_argument("--iters", type=_positive_int, default=3, help="iterations per speed (I)")
    refine.add_argument("--gain", type=float, default=0.4, help="learning gain l")
    refine.add_argument(
        "--bound",
        type=_bound,
        default=(0.03, 0.3),
        help="max deviation from the demo's reference, M,RAD, or 'none' (the paper's)",
    )
    refine.add_argument("--out", default="runs/refine", help="writes OUT/<task>/results.json and table.md")
    refine.add_argument("--json", action="store_true")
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
    launch.set_defaults(func=cmd_launch)

    actor = sub.add_parser("actor", help="run one actor of a config in this process")
    actor.add_argument("name")
    actor.add_argument("--config", required=True)
    actor.add_argument("--task", choices=TASKS, help="override rig.task")
    actor.add_argument("--session", help="session id (recorder: runs/<id>/session.mcap)")
    actor.add_argument("--launch", help="the supervisor run this actor belongs to (a restarted recorder continues its recording)")
    actor.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config value (TOML)")
    actor.set_defaults(func=cmd_actor)

    insp = sub.add_parser("inspect", help="channels, episodes and truncation of a session MCAP")
    insp.add_argument("file")
    insp.add_argument("--json", action="store_true")
    insp.set_defaults(func=cmd_inspect)

    from tools.il import add_parsers, cmd_bench_act

    add_parsers(sub, TASKS, _positive_int)

    bench = sub.add_parser("bench", help="benchmarks")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    bench_sim_p = bench_sub.add_parser("sim", help="MuJoCo vs MuJoCo + FDCC + sensing, per scene")
    bench_sim_p.add_argument("--json", action="store_true")
    bench_sim_p.add_argument("--repeats", type=_positive_int, default=5)
    bench_sim_p.set_defaults(func=cmd_bench)
    bench_refine_p = bench_sub.add_parser("refine", help="I2RLC schedule wall vs simulated time, DTW cost")
    bench_refine_p.add_argument("--json", action="store_true")
    bench_refine_p.add_argument("--repeats", type=_positive_int, default=3)
    bench_refine_p.set_defaults(func=cmd_bench_refine)
    bench_zenoh_p = bench_sub.add_parser("zenoh", help="latency, loop jitter, lockstep speed, recorder throughput")
    bench_zenoh_p.add_argument("--json", action="store_true")
    bench_zenoh_p.add_argument("--duration", type=float, default=60.0, help="seconds of follower loop to measure")
    bench_zenoh_p.add_argument("--repeats", type=_positive_int, default=3)
    bench_zenoh_p.set_defaults(func=cmd_bench_zenoh)
    rob = bench_sub.add_parser("robustness", help="fuzz every key (100k messages), kill -9 at random moments, data lost per kill")
    rob.add_argument("--messages", type=_positive_int, default=100_000, help="fuzzed messages in the realtime runs")
    rob.add_argument("--rate", type=float, default=8000.0, help="flood rate asked for, messages/s")
    rob.add_argument("--seeds", type=_positive_int, default=6, help="refinements killed at random moments")
    rob.add_argument("--rollout-seeds", type=_positive_int, default=2)
    rob.add_argument("--recorder-kills", type=_positive_int, default=5)
    rob.add_argument("--only", choices=("fuzz", "kills"))
    rob.add_argument("--json", type=Path, help="also write the results to this file")
    rob.set_defaults(func=cmd_bench_robustness)
    bench_act_p = bench_sub.add_parser("act", help="ACT chunk inference latency, training steps/s, parameters")
    bench_act_p.add_argument("--json", action="store_true")
    bench_act_p.add_argument("--repeats", type=_positive_int, default=200)
    bench_act_p.set_defaults(func=cmd_bench_act)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError) as exc:
        print(f"hasten: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
