"""What every `hasten` command shares: argument types (one parser per format, e.g. offsets are
`DX,DY` in metres everywhere, read by `core.tasks.parse_offset`), defaults taken from where they are
defined, and the `--json` contract: exactly one JSON object on stdout, everything else on stderr.

Imports nothing heavy: `hasten --help` loads this module.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from collections.abc import Callable, Iterator
from typing import Any

from core.tasks import parse_offset


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def offset_arg(text: str) -> tuple[float, float]:
    """`--offset DX,DY` (metres), the same format and checks as `rig.offset = [dx, dy]` in a config."""
    try:
        return parse_offset(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--offset: {exc}") from None


def _speed_value(x: str) -> int | float:
    v = float(x)
    if not (v == v and v != float("inf")):
        raise ValueError(x)
    return int(v) if v.is_integer() else v


def speeds_arg(text: str) -> list[int | float]:
    """--speeds: ranges of integers and single speeds, which may be fractional: 2-10, 2,2.5,3,12,15,
    2-10,12,15 (sorted, each once)."""
    try:
        speeds: set[int | float] = set()
        for item in text.split(","):
            if "-" in item:
                lo, hi = (int(x) for x in item.split("-"))
                if lo > hi:
                    raise ValueError(item)
                speeds.update(range(lo, hi + 1))
            else:
                speeds.add(_speed_value(item))
        return sorted(speeds)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--speeds wants 2-10, 2,2.5,4,12 or 2-10,12,15, got {text!r}") from None


def speed_arg(text: str) -> int | float:
    """--speed: a speed-up >= 1, integer or fractional (7.5)."""
    try:
        v = _speed_value(text)
    except ValueError:
        v = 0
    if not v >= 1:
        raise argparse.ArgumentTypeError(f"--speed wants a number >= 1 (e.g. 10 or 7.5), got {text!r}")
    return v


def bound_arg(text: str):
    """--bound: M,RAD (a sphere), 'task' (each task's own shape, core.refine.task_bound: returned as
    "task", resolved per task), 'task:NORMAL,TANGENT,FREE' (metres, every task) or 'none'."""
    from core.refine import TaskBound

    if text.lower() == "none":
        return None
    if text.lower() == "task":
        return "task"
    try:
        if text.lower().startswith("task:"):
            normal, tangent, free = (float(x) for x in text[5:].split(","))
            return TaskBound(normal_m=normal, tangent_m=tangent, free_m=free)
        m, rad = (float(x) for x in text.split(","))
    except ValueError as exc:
        raise argparse.ArgumentTypeError(
            f"--bound wants M,RAD (e.g. 0.03,0.3), task, task:NORMAL,TANGENT,FREE or none, got {text!r} ({exc})"
        ) from None
    return m, rad


def methods_arg(text: str) -> tuple[str, ...]:
    from core.refine import METHODS

    methods = tuple(m.strip() for m in text.split(",") if m.strip())
    unknown = [m for m in methods if m not in METHODS]
    if unknown or not methods:
        raise argparse.ArgumentTypeError(f"--methods wants some of {','.join(METHODS)}, got {text!r}")
    return methods


def speeds_text(speeds: tuple[int, ...] | list[int]) -> str:
    """How `--help` shows a default list of speeds (the `speeds_arg` format)."""
    s = list(speeds)
    return f"{s[0]}-{s[-1]}" if s == list(range(s[0], s[-1] + 1)) else ",".join(map(str, s))


class LazyDefault:
    """A default that lives in a module too heavy for `--help` (pinocchio, torch): resolved by
    `resolve_lazy` after parsing, shown as `text` in the help."""

    def __init__(self, get: Callable[[], Any], text: str) -> None:
        self.get, self.text = get, text

    def __repr__(self) -> str:
        return self.text

    __str__ = __repr__


def resolve_lazy(args: argparse.Namespace) -> argparse.Namespace:
    for key, value in vars(args).items():
        if isinstance(value, LazyDefault):
            setattr(args, key, value.get())
    return args


def given(args: argparse.Namespace, *names: str) -> dict[str, Any]:
    """The options among `names` the user gave (None = not given): the callee keeps its own defaults."""
    return {n: getattr(args, n) for n in names if getattr(args, n, None) is not None}


def command_as_typed(args: argparse.Namespace, prefix: str, options: tuple[str, ...] | list[str]) -> str:
    """`prefix` and the `options` (dests) the user gave, as they typed them (a results file's command):
    lists comma-joined, numbers as ranges where they are speeds; flags that are off left out."""
    flags = {a.dest: a.option_strings[-1] for a in args.parser._actions if a.option_strings}  # noqa: SLF001

    def typed(value: object) -> str:
        if isinstance(value, (list, tuple)):
            if value and all(isinstance(v, (int, float)) for v in value):
                return speeds_text(list(value))
            return ",".join(map(str, value))
        return f"{value:g}" if isinstance(value, float) else str(value)

    words = [f"{flags[k]}" if v is True else f"{flags[k]} {typed(v)}" for k, v in given(args, *options).items() if v is not False]
    return " ".join([prefix, *words])


@contextlib.contextmanager
def stdout_to_stderr(active: bool = True) -> Iterator[None]:
    """While active, everything written to stdout (this process's and its children's: the actors'
    tables and progress) goes to stderr, so that `--json` leaves exactly one object on stdout."""
    if not active:
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved, 1)
        os.close(saved)


def print_json(obj: Any) -> None:
    """The one JSON object a `--json` command prints."""
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def config_overrides(args: argparse.Namespace) -> dict:
    """A config's overrides from the command line: every `--set KEY=VALUE` and `--task`."""
    from core.config import parse_set

    out = parse_set(getattr(args, "set", None) or [])
    if getattr(args, "task", None):
        out["rig.task"] = args.task
    return out


def add_router_port_option(p: argparse.ArgumentParser, starts_rig: bool, default: int | None = None) -> None:
    """`--router-port N`: the port of the rig's own router (`[zenoh] embedded_router`). A command that
    starts a rig listens there (0: a port free now, printed), so rigs of one config share a machine;
    one that joins a running rig (view, replay, reset) connects there."""
    given = "the config's" if default is None else "a free one" if default == 0 else str(default)
    what = f"listen on (0: a free one, printed; default: {given})" if starts_rig else f"connect to (default: {given})"
    p.add_argument("--router-port", type=int, default=default, metavar="N", help=f"the rig router's port to {what}")


def router_port_set(config_path: str, port: int) -> str:
    """The `--set` item that puts the config's embedded router on `port` (its address kept)."""
    from core.config import load_config
    from core.network import endpoint_with_port

    endpoint = load_config(config_path, paths=False).zenoh.embedded_router
    if not endpoint:
        raise ValueError(
            f"{config_path}: --router-port needs [zenoh] embedded_router (a rig with [hosts] sets router_port per host)"
        )
    return f'zenoh.embedded_router="{endpoint_with_port(endpoint, port)}"'


def with_router_port(args: argparse.Namespace) -> argparse.Namespace:
    """`args` with `--router-port` turned into a `--set` item (the actors a supervisor starts get it too)."""
    if getattr(args, "router_port", None) is not None:
        args.set = [*(getattr(args, "set", None) or []), router_port_set(args.config, args.router_port)]
    return args


def add_profile_options(p: argparse.ArgumentParser) -> None:
    """`--profile NAME` and `--plant KEY=VALUE` (the simulated plant, core/sim/profile.py)."""
    from core.sim.profile import DEFAULT_PROFILE, PROFILES

    p.add_argument(
        "--profile",
        choices=list(PROFILES),
        default=DEFAULT_PROFILE,
        help="simulated plant (default %(default)s; docs/simulated-rig.md)",
    )
    p.add_argument(
        "--plant",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a profile parameter, e.g. ft.bias_force_std_n=2.0 (repeatable)",
    )


def profile_from_args(args: argparse.Namespace):
    """The RigProfile the options name; a bad override is an error naming it."""
    from core.config import parse_set
    from core.sim.profile import get_profile

    try:
        return get_profile(args.profile, parse_set(args.plant))
    except ValueError as exc:
        raise SystemExit(f"hasten: --plant: {exc}") from None
