"""`hasten study`: measurements whose output is a results table: the method comparison, the plant's
method-free checks, the hold, LeRobot's ACT beside hasten's, robustness, sweeps of the plant, a run
beside the paper, the imitation-learning tables of a run."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from core.refine.settings import SPEEDS, RefinementConfig
from core.tasks import TASKS
from tools.cli.common import (
    command_as_typed,
    given,
    methods_arg,
    positive_int,
    print_json,
    speed_arg,
    speeds_arg,
    speeds_text,
    stdout_to_stderr,
)
from tools.studies.engine import StudyError, add_engine_arguments


def cmd_study_robustness(args: argparse.Namespace) -> int:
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


def cmd_study_step(args: argparse.Namespace) -> int:
    from tools.studies.step import bench_step, print_table, results_file

    result = bench_step()
    print_json(result) if args.json else print_table(result)
    if args.results:
        args.results.write_text(json.dumps(results_file(result, "hasten study step"), indent=1, ensure_ascii=False) + "\n")
    return 0


def cmd_study_peg_plant(args: argparse.Namespace) -> int:
    from tools.studies.peg_plant import bench_peg_plant, peg_plant_table, results_file

    result = bench_peg_plant()
    print_json(result) if args.json else print(peg_plant_table(result))
    if args.results:
        args.results.write_text(json.dumps(results_file(result, "hasten study peg-plant"), indent=1, ensure_ascii=False) + "\n")
    return 0


def cmd_study_hold(args: argparse.Namespace) -> int:
    from tools.studies.hold import bench_hold, hold_table, results_file

    result = bench_hold()
    print_json(result) if args.json else print(hold_table(result))
    if args.results:
        args.results.write_text(json.dumps(results_file(result, "hasten study hold"), indent=1) + "\n")
    return 0


def cmd_study_sittings(args: argparse.Namespace) -> int:
    from tools.studies.sittings import bench_sittings, results_file, sittings_table

    with stdout_to_stderr(args.json):
        result = bench_sittings(**given(args, "demos"))
    print_json(result) if args.json else print(sittings_table(result))
    if args.results:
        command = "hasten study sittings" + (f" --demos {args.demos}" if args.demos else "")
        args.results.write_text(json.dumps(results_file(result, command), indent=1) + "\n")
    return 0


def cmd_study_methods(args: argparse.Namespace) -> int:
    from tools.studies.methods import (
        ablations_results_file,
        ablations_table,
        bench_ablations,
        bench_methods,
        methods_table,
        results_file,
    )

    tasks = {"tasks": (args.task,)} if args.task else {}
    if args.first_demo is not None and (args.ablations or args.first_demo < 0):
        print(f"hasten study methods: --first-demo {args.first_demo}: must be >= 0, and not with --ablations", file=sys.stderr)
        return 2
    with stdout_to_stderr(args.json):
        if args.ablations:
            result = bench_ablations(**tasks, **given(args, "demos", "heldout", "out", "ray", "parallel"))
        else:
            try:
                result = bench_methods(
                    **tasks,
                    **given(args, "demos", "first_demo", "heldout", "speeds", "arms", "methods", "at", "out", "ray", "parallel"),
                )
            except (StudyError, ValueError) as exc:
                print(f"hasten study methods: {exc}", file=sys.stderr)
                return 2
    print_json(result) if args.json else print((ablations_table if args.ablations else methods_table)(result))
    if args.results and args.ablations:
        command = command_as_typed(args, f"hasten {args.command_name} methods", ("task", "demos", "heldout", "ablations"))
        command += " --out runs/<name>" if args.out else ""
        args.results.write_text(json.dumps(ablations_results_file(result, command), indent=1, ensure_ascii=False) + "\n")
    elif args.results:
        options = ("task", "demos", "first_demo", "heldout", "speeds", "arms", "methods", "at")
        command = command_as_typed(args, f"hasten {args.command_name} methods", options)
        command += " --out runs/<name>" if args.out else ""
        args.results.write_text(json.dumps(results_file(result, command), indent=1) + "\n")
    return 1 if result.get("failed") else 0


def add_methods_parser(sub: argparse._SubParsersAction, json_help: str, command_name: str = "study") -> None:
    """`hasten study methods`, also `hasten bench methods`: one parser, one command."""
    from tools.studies.method_arms import ARMS, DEFAULT_ARMS, PEG_ARMS

    p = sub.add_parser(
        "methods",
        help="the refinement methods over demonstrations 0..N-1, in arms (bounds, the paper's protocol, adaptive), in-process",
    )
    p.add_argument("--task", choices=TASKS, help="one task (default: all three)")
    p.add_argument(
        "--demos", type=positive_int, help="demonstrations per task, operator and plant seeds 0..N-1 (default 10; --ablations 3)"
    )
    p.add_argument(
        "--first-demo",
        type=int,
        help="the first demonstration (default 0): K..K+N-1, e.g. 10 for a development set the tables never use",
    )
    p.add_argument("--heldout", type=positive_int, help=f"fresh-noise replays per final (default {RefinementConfig.heldout})")
    p.add_argument("--speeds", type=speeds_arg, help=f"refined speeds (default {speeds_text(list(SPEEDS))}), e.g. 2-10,12,15")
    p.add_argument(
        "--arms",
        type=lambda text: tuple(a for a in text.split(",") if a),
        help=f"of {', '.join(ARMS)} (default {','.join(DEFAULT_ARMS)}; the peg's {','.join(PEG_ARMS)})",
    )
    p.add_argument("--methods", type=methods_arg, help="only these of each arm's methods")
    p.add_argument("--at", type=speed_arg, help="the speed the table reports (default: each method's top)")
    p.add_argument("--ablations", action="store_true", help="lirlc with each part off alone (erasing tasks)")
    p.add_argument("--out", type=Path, help="keep each run's results here, and resume from them")
    p.add_argument(
        "--results",
        type=Path,
        help="also write the docs results file (docs/results/methods-<task>.json; --ablations: ablations.json)",
    )
    add_engine_arguments(p)
    p.add_argument("--json", action="store_true", help=json_help)
    p.set_defaults(func=cmd_study_methods, parser=p, command_name=command_name)


def cmd_study_act_lerobot(args: argparse.Namespace) -> int:
    from tools.studies.act_lerobot import act_lerobot_table, bench_act_lerobot

    with stdout_to_stderr(args.json):
        result = bench_act_lerobot(args.dataset, **given(args, "steps", "batch", "held_out"))
    print_json(result) if args.json else print(act_lerobot_table(result))
    return 0


def add_parsers(sub: argparse._SubParsersAction, json_help: str) -> None:
    study = sub.add_parser("study", help="studies whose output is a results table (method comparison, plant checks, sweeps)")
    study_sub = study.add_subparsers(dest="study", required=True)
    bench_step_p = study_sub.add_parser("step", help="free-space step response of the whole rig, per profile")
    bench_step_p.add_argument("--json", action="store_true", help=json_help)
    bench_step_p.add_argument("--results", type=Path, help="also write the docs results file (docs/results/step.json)")
    bench_step_p.set_defaults(func=cmd_study_step)
    bench_peg_p = study_sub.add_parser(
        "peg-plant", help="the peg's demonstration replayed in new sittings and shifted: the mount's give vs rigid"
    )
    bench_peg_p.add_argument("--json", action="store_true", help=json_help)
    bench_peg_p.add_argument("--results", type=Path, help="also write the docs results file (docs/results/peg-plant.json)")
    bench_peg_p.set_defaults(func=cmd_study_peg_plant)
    bench_hold_p = study_sub.add_parser("hold", help="tool travel after the stream stops: hold in place vs the last target")
    bench_hold_p.add_argument("--json", action="store_true", help=json_help)
    bench_hold_p.add_argument("--results", type=Path, help="also write the docs results file (docs/results/hold.json)")
    bench_hold_p.set_defaults(func=cmd_study_hold)
    add_methods_parser(study_sub, json_help)
    sittings_p = study_sub.add_parser(
        "sittings",
        help="how a scene reset leaves the arm in a sitting; LIRLC's final in its own sitting and new ones (adapted, as it is)",
    )
    sittings_p.add_argument("--demos", type=positive_int, help="demonstrations per erasing task (default 3)")
    sittings_p.add_argument("--json", action="store_true", help=json_help)
    sittings_p.add_argument("--results", type=Path, help="also write the docs results file (docs/results/sittings.json)")
    sittings_p.set_defaults(func=cmd_study_sittings)
    bench_actlr_p = study_sub.add_parser(
        "act-lerobot", help="LeRobot's own ACT vs hasten's ACT on one LeRobot dataset hasten wrote (held-out error)"
    )
    bench_actlr_p.add_argument("dataset", help="a LeRobot v3 dataset folder (hasten dataset --format lerobot)")
    bench_actlr_p.add_argument("--steps", type=positive_int, help="training steps of each (default 2000)")
    bench_actlr_p.add_argument("--batch", type=positive_int, help="(default 8)")
    bench_actlr_p.add_argument("--held-out", type=positive_int, help="last K episodes scored, not trained on (default 6)")
    bench_actlr_p.add_argument("--json", action="store_true", help=json_help)
    bench_actlr_p.set_defaults(func=cmd_study_act_lerobot)
    rob = study_sub.add_parser("robustness", help="fuzz every key (100k messages), kill -9 at random moments, data lost per kill")
    rob.add_argument("--messages", type=positive_int, help="fuzzed messages in the realtime runs (default 100000)")
    rob.add_argument("--rate", type=float, help="flood rate asked for, messages/s")
    rob.add_argument("--seeds", type=positive_int, help="refinements killed at random moments")
    rob.add_argument("--rollout-seeds", type=positive_int)
    rob.add_argument("--recorder-kills", type=positive_int)
    rob.add_argument("--only", choices=("fuzz", "kills"))
    rob.add_argument("--out", type=Path, help="also write the results to this file")
    rob.add_argument("--json", action="store_true", help=json_help)
    rob.set_defaults(func=cmd_study_robustness)

    from tools.studies import imitation, paper, sweep, tune  # light imports: their parsers only

    tune_p = sub.add_parser("tune", help="search LIRLC's gain, schedule and bound for held-out DTW per playback (Optuna; --ray)")
    tune.add_arguments(tune_p)
    tune_p.set_defaults(func=tune.run)

    sweep_p = study_sub.add_parser("sweep", help="IRLC vs I2RLC over a grid of plant parameters, through the actors")
    sweep.add_arguments(sweep_p)
    sweep_p.set_defaults(func=sweep.run)
    paper_p = study_sub.add_parser("paper", help="a hasten demo run's tables beside the paper's, its claims tested")
    paper.add_arguments(paper_p)
    paper_p.set_defaults(func=paper.run)
    imitation_p = study_sub.add_parser("imitation", help="a hasten demo --with-policy run's IL tables (refinement, policies)")
    imitation.add_arguments(imitation_p)
    imitation_p.set_defaults(func=imitation.run)
