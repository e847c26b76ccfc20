"""`hasten recover FILE.mcap [-o OUT.mcap] [--force] [--json]`: a complete, indexed MCAP from a
truncated one (a recorder killed mid-write, or stopped by a full disk); core/io/mcap_recover.py.

Exit codes, as the official `mcap recover`'s: 0 nothing lost (the input was complete, or ended on
a record boundary), 3 lossy (cut in the middle of a record: that record's bytes are dropped), 1
nothing recoverable (not MCAP, or cut inside its header), or the output could not be written; 2 a
bad argument (no such input, OUT exists without --force, OUT is the input).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tools.cli.common import print_json

JSON_HELP = "print exactly one JSON object on stdout (its keys: docs/cli.md); progress goes to stderr"

DESCRIPTION = """\
Reads FILE.mcap with the streaming reader up to its first incomplete record and writes everything
before it (schemas, channels, messages with their log/publish times, sequences and bytes, metadata,
attachments) to OUT with a summary, indexes and footer, so that any MCAP reader opens it. FILE is
never written to. One file at a time: a recording of several parts (session.mcap, session.1.mcap,
... written by a restarted recorder) is recovered part by part; hasten inspect and hasten dataset
already read a cut part as it is.

exit codes: 0 nothing lost (complete input, or cut on a record boundary), 3 lossy (cut inside a
record: its bytes are dropped), 1 nothing recoverable (not MCAP, cut inside its header) or OUT
could not be written, 2 bad arguments."""


def add_parser(subparsers, json_help: str = JSON_HELP) -> argparse.ArgumentParser:
    """`hasten recover` on `subparsers` (the `add_subparsers()` of tools/cli/main.py's parser)."""
    p = subparsers.add_parser(
        "recover",
        help="a complete, indexed MCAP from a truncated one (one part of a recording at a time)",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", help="the MCAP to recover (one part: session.mcap, or session.N.mcap)")
    p.add_argument("-o", "--out", help="where to write (default: FILE with .recovered.mcap, e.g. session.recovered.mcap)")
    p.add_argument("--force", action="store_true", help="overwrite OUT if it exists (never the input)")
    p.add_argument("--json", action="store_true", help=json_help)
    p.set_defaults(func=cmd_recover)
    return p


def _error(args: argparse.Namespace, code: int, message: str) -> int:
    print(f"hasten recover: error: {message}", file=sys.stderr, flush=True)
    if args.json:
        print_json({"input": str(args.file), "exit_code": code, "error": message})
    return code


def cmd_recover(args: argparse.Namespace) -> int:
    from core.io.mcap_recover import EXIT_NOTHING, NotRecoverable, default_output, recover

    src = Path(args.file)
    dst = Path(args.out) if args.out else default_output(src)
    try:
        report = recover(src, dst, overwrite=args.force)
    except NotRecoverable as exc:
        return _error(args, EXIT_NOTHING, str(exc))
    except (FileNotFoundError, FileExistsError, ValueError) as exc:
        return _error(args, 2, str(exc))
    except OSError as exc:  # reading the input or writing OUT (e.g. that disk is full too)
        return _error(args, EXIT_NOTHING, f"{exc.filename or dst}: {exc.strerror or exc}")
    if args.json:
        print_json(report.to_dict())
        return report.exit_code
    if report.footer:
        how = "complete (it had its footer)"
    elif report.lossy and report.truncated_mid_record:
        how = f"lossy: cut inside a record at byte {report.recovered_bytes}, {report.dropped_bytes} bytes dropped"
    elif report.truncated_mid_record:
        how = "recovered: cut inside its summary (rebuilt), every message kept"
    else:
        how = "recovered: no footer, cut after a complete record, nothing lost"
    if report.corrupt_chunks:
        how += f"; {report.corrupt_chunks} corrupt chunk(s) skipped"
    print(f"{src} -> {dst}: {how}")
    topics = report.messages_per_topic
    width = max([len(t) for t in topics] + [5])
    print(f"{'topic':<{width}}  {'messages':>9}")
    for topic in sorted(topics):
        print(f"{topic:<{width}}  {topics[topic]:>9}")
    extra = f", {report.metadata} metadata, {report.attachments} attachments"
    print(f"{'total':<{width}}  {report.messages:>9}{extra}")
    return report.exit_code


def main(argv: list[str] | None = None) -> int:
    """`python -m tools.cli.recover FILE ...`: the same command, standalone."""
    parser = argparse.ArgumentParser(prog="hasten")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["recover", *(sys.argv[1:] if argv is None else argv)])
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
