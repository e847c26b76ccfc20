"""The commands on recordings: `hasten replay`, `inspect`, `recover`, `export foxglove|video`."""

from __future__ import annotations

import argparse
from pathlib import Path

from tools.cli.common import add_router_port_option, config_overrides, print_json, with_router_port


def cmd_replay(args: argparse.Namespace) -> int:
    """A recording republished onto Zenoh with its timing (tools/cli/replay.py: what is sent, what never)."""
    from core.config import load_config
    from tools.cli.replay import replay, report_text

    config = load_config(args.config, config_overrides(with_router_port(args)), paths=False)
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


def add_parsers(sub: argparse._SubParsersAction, json_help: str) -> None:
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
    rep.add_argument("--json", action="store_true", help=json_help)
    add_router_port_option(rep, starts_rig=False)
    rep.set_defaults(func=cmd_replay)

    insp = sub.add_parser("inspect", help="channels, episodes and truncation of a session MCAP")
    insp.add_argument("file")
    insp.add_argument("--json", action="store_true", help=json_help)
    insp.set_defaults(func=cmd_inspect)

    from tools.cli.recover import add_parser as add_recover_parser

    add_recover_parser(sub, json_help)

    from tools.exports.foxglove import add_parser as add_export_foxglove_parser

    export = sub.add_parser("export", help="a session MCAP in another tool's format (hasten export foxglove)")
    export_sub = export.add_subparsers(dest="export", required=True)
    add_export_foxglove_parser(export_sub, json_help)
    from tools.exports.video import add_parser as add_export_video_parser  # PyAV loads only when a video is written

    add_export_video_parser(export_sub, json_help)
