"""`hasten bench`: performance benchmarks (rates, latencies, costs), medians and ratios measured side by side in one run.

Studies whose output is a results table (method comparisons, plant checks, sweeps) are `hasten study` (tools/cli/study.py)."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

from core.refine.settings import METHODS
from core.tasks import TASKS
from tools.cli.common import command_as_typed, given, positive_int, print_json, stdout_to_stderr
from tools.cli.il import cmd_bench_act


def cmd_bench(args: argparse.Namespace) -> int:
    from tools.bench.sim import bench_sim, print_table

    result = bench_sim(**given(args, "repeats"))
    if args.json:
        print_json(result)
    else:
        print_table(result)
    return 0


def cmd_bench_servoj(args: argparse.Namespace) -> int:
    from tools.bench.servoj import bench_servoj, results_file, servoj_table

    with stdout_to_stderr(args.json):
        result = bench_servoj(**given(args, "duration_s", "repeats"))
    print_json(result) if args.json else print(servoj_table(result), end="")
    write_results(args, "servoj", ("repeats", "duration_s"), lambda command: results_file(result, command))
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


def write_results(args: argparse.Namespace, bench: str, options: tuple[str, ...], make: Callable[[str], dict]) -> None:
    """With `--results FILE`: the docs results file `make(command)` gives, `command` being
    `hasten bench BENCH` with the `options` (dests) the user gave, as they typed them."""
    if args.results:
        args.results.write_text(json.dumps(make(command_as_typed(args, f"hasten bench {bench}", options)), indent=1) + "\n")


def cmd_bench_studies(args: argparse.Namespace) -> int:
    from tools.bench.studies import bench_studies, results_file, studies_table

    with stdout_to_stderr(args.json):
        result = bench_studies(**given(args, "points", "repeats"))
    write_results(args, "studies", ("points", "repeats"), lambda command: results_file(result, command))
    if args.json:
        print_json(result)
    else:
        print(studies_table(result), end="")
        print(f"every run's result.json equal to the first local run's: {result['identical_results']}")
        print(f"two-node cluster started in {result['cluster_start_s']} s (not in the walls)")
    return 0 if result["identical_results"] else 1


def cmd_bench_hostile(args: argparse.Namespace) -> int:
    from tools.bench.hostile import bench_hostile, hostile_table, results_file

    with stdout_to_stderr(args.json):
        result = bench_hostile(**given(args, "seconds", "repeats"))
    write_results(args, "hostile", ("seconds", "repeats"), lambda command: results_file(result, command))
    print_json(result) if args.json else print(hostile_table(result), end="")
    return 0


def cmd_bench_lockstep(args: argparse.Namespace) -> int:
    from tools.bench.lockstep import bench_lockstep, lockstep_table

    with stdout_to_stderr(args.json):
        result = bench_lockstep(**given(args, "task", "repeats", "methods"))
    from tools.bench.lockstep import results_file

    write_results(args, "lockstep", ("task", "repeats"), lambda command: results_file(result, command))
    if args.json:
        print_json(result)
    else:
        print(lockstep_table(result), end="")
        same = "identical" if result["identical_to_window_1"] else "DIFFERENT"
        print(f"results.json and finals.npz of every actor run vs the first window-1 run: {same}")
        print(f"actor results equal to in-process: {result['same_as_in_process']}")
        print("profile (first run of each):", json.dumps(result["profile"]))
    return 0


def cmd_bench_zenoh(args: argparse.Namespace) -> int:
    from tools.bench.zenoh_bench import SECURITY_DURATION_S, bench_security, bench_zenoh, security_table

    if args.latency:  # only the command latency, without and with camera frames
        from tools.bench.zenoh_bench import bench_latency_frames

        r = bench_latency_frames(args.repeats)
        if args.json:
            print(json.dumps(r))
        else:
            a, b = r["latency_us"], r["latency_with_frames_us"]
            print(f"leader -> follower latency   p50 {a['p50']:.0f} us   p99 {a['p99']:.0f} us  (median of {args.repeats} runs)")
            print(f"  while camera frames flow     p50 {b['p50']:.0f} us   p99 {b['p99']:.0f} us  ({r['frames']}, other key)")
        return 0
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
        fl = result["latency_with_frames_us"]
        print(f"  while camera frames flow     p50 {fl['p50']:.0f} us   p99 {fl['p99']:.0f} us  ({result['frames']}, other key)")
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


def add_parsers(sub: argparse._SubParsersAction, json_help: str) -> None:
    bench = sub.add_parser("bench", help="performance benchmarks: rates, latencies, costs (studies: hasten study)")
    bench_sub = bench.add_subparsers(dest="bench", required=True)
    from tools.cli.study import add_methods_parser

    add_methods_parser(bench_sub, json_help, "bench")  # the method comparison over seeds (also `hasten study methods`)
    # Repeats and sizes left out are the benchmark functions' own defaults.
    bench_sim_p = bench_sub.add_parser("sim", help="MuJoCo vs MuJoCo + FDCC + sensing, per scene")
    bench_sim_p.add_argument("--json", action="store_true", help=json_help)
    bench_sim_p.add_argument("--repeats", type=positive_int, help="(default: the benchmark's)")
    bench_sim_p.set_defaults(func=cmd_bench)
    bench_servoj_p = bench_sub.add_parser(
        "servoj", help="servoJ at 500 Hz through the UR emulator: bare ur_rtde loop vs the follower's loop, controller side"
    )
    bench_servoj_p.add_argument("--json", action="store_true", help=json_help)
    bench_servoj_p.add_argument("--duration", dest="duration_s", type=float, help="seconds per loop run (default 5)")
    bench_servoj_p.add_argument("--repeats", type=positive_int, help="runs of each loop, interleaved (default 5)")
    bench_servoj_p.add_argument("--results", type=Path, help="also write the docs results file (docs/results/servoj.json)")
    bench_servoj_p.set_defaults(func=cmd_bench_servoj, parser=bench_servoj_p)
    bench_refine_p = bench_sub.add_parser("refine", help="I2RLC schedule wall vs simulated time, DTW cost")
    bench_refine_p.add_argument("--json", action="store_true", help=json_help)
    bench_refine_p.add_argument("--repeats", type=positive_int, help="(default: the benchmark's)")
    bench_refine_p.set_defaults(func=cmd_bench_refine)
    bench_zenoh_p = bench_sub.add_parser(
        "zenoh", help="latency, loop jitter, lockstep speed, recorder throughput, cost of security (open vs mtls)"
    )
    bench_zenoh_p.add_argument("--json", action="store_true", help=json_help)
    bench_zenoh_p.add_argument(
        "--duration", type=float, help="seconds of follower loop to measure (default 60; per run with --security: 10)"
    )
    bench_zenoh_p.add_argument("--repeats", type=positive_int, default=3)
    bench_zenoh_p.add_argument(
        "--security", action="store_true", help="only the cost of security: open vs mtls through the host router, interleaved"
    )
    bench_zenoh_p.add_argument(
        "--latency",
        action="store_true",
        help="only the command latency, without and with camera frames on another key",
    )
    bench_zenoh_p.set_defaults(func=cmd_bench_zenoh)
    bench_lock_p = bench_sub.add_parser(
        "lockstep", help="the same refinement in-process and through the actors (window 1, default window, no recorder)"
    )
    bench_lock_p.add_argument("--json", action="store_true", help=json_help)
    bench_lock_p.add_argument("--task", choices=TASKS, help="(default flat-erase)")
    bench_lock_p.add_argument("--repeats", type=positive_int, help="interleaved runs of each path (default 3)")
    bench_lock_p.add_argument("--methods", nargs="+", choices=METHODS, help="refined besides playback (default i2rlc)")
    bench_lock_p.add_argument(
        "--results", type=Path, help="also write the docs results file (e.g. docs/results/bench-lockstep.json)"
    )
    bench_lock_p.set_defaults(func=cmd_bench_lockstep, parser=bench_lock_p)
    bench_studies_p = bench_sub.add_parser(
        "studies", help="one study on this machine and on a two-node Ray cluster (ray start): wall, overhead per point"
    )
    bench_studies_p.add_argument("--json", action="store_true", help=json_help)
    bench_studies_p.add_argument("--points", type=positive_int, help="in-process refinements in the study (default 12)")
    bench_studies_p.add_argument("--repeats", type=positive_int, help="interleaved runs of each engine (default 3)")
    bench_studies_p.add_argument("--results", type=Path, help="also write the docs results file")
    bench_studies_p.set_defaults(func=cmd_bench_studies, parser=bench_studies_p)
    bench_hostile_p = bench_sub.add_parser(
        "hostile", help="the realtime follower's loop under hostile payloads (stalls) and a malformed flood"
    )
    bench_hostile_p.add_argument("--json", action="store_true", help=json_help)
    bench_hostile_p.add_argument("--seconds", type=float, help="per payload class and repeat (default 2)")
    bench_hostile_p.add_argument("--repeats", type=positive_int, help="interleaved rounds of every class (default 3)")
    bench_hostile_p.add_argument("--results", type=Path, help="also write the docs results file")
    bench_hostile_p.set_defaults(func=cmd_bench_hostile, parser=bench_hostile_p)
    bench_act_p = bench_sub.add_parser("act", help="ACT chunk inference latency, training steps/s, parameters")
    bench_act_p.add_argument("--json", action="store_true", help=json_help)
    bench_act_p.add_argument("--repeats", type=positive_int, help="(default: the benchmark's)")
    bench_act_p.set_defaults(func=cmd_bench_act)
