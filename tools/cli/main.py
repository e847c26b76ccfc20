"""The `hasten` command line: one parser, built from each command group's module.

| module | commands |
|---|---|
| tools/cli/sim.py | `sim`, `refine`, `demo` (the main job) |
| tools/cli/rig.py | `launch`, `actor`, `router`, `reset`, `view`, `doctor`, `keys` |
| tools/cli/recording.py | `replay`, `inspect`, `recover`, `export foxglove|video` |
| tools/cli/il.py | `dataset`, `train`, `eval` |
| tools/cli/bench.py | `bench ...`: performance (rates, latencies, costs) |
| tools/cli/study.py | `study ...`: results tables (methods, plant checks, sweeps, the paper) |
| tools/cli/docs_tables.py | `docs tables [--check]`: the docs' results tables from docs/results/*.json |

`hasten --help` and `hasten <command> --help` import nothing heavy (no MuJoCo, pinocchio, torch,
Zenoh): every command imports what it needs in its function (tests/test_layering.py checks).
"""

from __future__ import annotations

import argparse
import os
import sys

from tools.cli import bench, docs_tables, il, recording, rig, sim, study
from tools.cli.common import resolve_lazy

JSON_HELP = "print exactly one JSON object on stdout (its keys: docs/cli.md); progress goes to stderr"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hasten", description="Fast contact-rich demonstrations: IRLC/I2RLC and ACT.")
    sub = parser.add_subparsers(dest="command", required=True)
    for group in (sim, rig, recording, il, bench, study, docs_tables):
        group.add_parsers(sub, JSON_HELP)
    return parser


def main(argv: list[str] | None = None) -> int:
    # Offscreen rendering without a display: MuJoCo picks its GL backend at its first import (an explicit MUJOCO_GL wins).
    os.environ.setdefault("MUJOCO_GL", "egl")
    args = resolve_lazy(build_parser().parse_args(sys.argv[1:] if argv is None else argv))
    try:
        return args.func(args)
    except (ValueError, FileNotFoundError, ConnectionError) as exc:
        print(f"hasten: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # a command of several stages ends as a whole; what finished stays
        print(f"\nhasten: interrupted{f' ({exc})' if str(exc) else ''}; what had finished is kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
