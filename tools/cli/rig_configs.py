"""Supervisor configs derived from deploy/: a deploy config with overrides, written as TOML.

Tests, benchmarks and studies run rigs of their own (another namespace and router port, a tmp
out_dir, fewer actors, a parameter changed); they start from the deploy config they vary, so a change
to deploy/ reaches them all:

    derive_config("sim-refine", tmp_path / "rig.toml", namespace="test/x", port=port,
                  actors=["follower"], changes={"rig.task": "peg-in-hole"})
"""

from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


def deploy_config(name: str) -> dict[str, Any]:
    """The TOML table of deploy/<name>.toml (`name` with or without `.toml`)."""
    path = DEPLOY / (name if name.endswith(".toml") else f"{name}.toml")
    return tomllib.loads(path.read_text())


def derived_table(
    base: str,
    *,
    namespace: str | None = None,
    port: int | None = None,
    clock: str | None = None,
    out_dir: str | Path | None = None,
    actors: Iterable[str] | None = None,
    remove: Iterable[str] = (),
    changes: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """deploy/<base>.toml with, in this order: only the `actors` named kept, in the order named (None:
    all, in the base's order); each dotted
    key of `remove` deleted (a value back to its default, or a whole table); each dotted key of
    `changes` given its value (tables on the way made; a dict value is a whole table). `namespace`, `port` (the
    embedded router's, on 127.0.0.1), `clock` and `out_dir` are `changes` of rig.* and zenoh.*.
    A supervisor's `exit_with` or an actor's `wait_for` naming an actor no longer there is dropped
    with it."""
    data = copy.deepcopy(deploy_config(base))
    if actors is not None:
        keep = list(actors)
        missing = [a for a in keep if a not in data.get("actors", {})]
        if missing:
            raise KeyError(f"deploy/{base}: no actor {missing}")
        data["actors"] = {name: data["actors"][name] for name in keep}  # the supervisor starts them in this order
    for dotted in remove:
        *parents, last = dotted.split(".")
        node = data
        for part in parents:
            node = node[part]
        del node[last]
    items: dict[str, Any] = {}
    for key, value in (
        ("rig.namespace", namespace),
        ("rig.clock", clock),
        ("rig.out_dir", None if out_dir is None else str(out_dir)),
        ("zenoh.embedded_router", None if port is None else f"tcp/127.0.0.1:{port}"),
    ):
        if value is not None:
            items[key] = value
    items.update(changes or {})
    for dotted, value in items.items():
        *parents, last = dotted.split(".")
        node = data
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = copy.deepcopy(dict(value)) if isinstance(value, Mapping) else value
    present = {*data.get("actors", {})}
    supervisor = data.get("supervisor", {})
    if supervisor.get("exit_with") and supervisor["exit_with"] not in present:
        del supervisor["exit_with"]
    for table in data.get("actors", {}).values():
        if "wait_for" in table:
            table["wait_for"] = [a for a in table["wait_for"] if a in present]
    return data


def derive_config(base: str, path: Path, **overrides: Any) -> Path:
    """`derived_table(base, **overrides)` written to `path` (its folder made); returns `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(toml_text(derived_table(base, **overrides)))
    return path


# --- a TOML writer for what configs hold ----------------------------------------------------------
def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (str, Path)):
        s = str(v)
        return '"' + s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {v!r} as TOML")


def _key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "-_" for c in k) else _value(k)


def toml_text(data: Mapping[str, Any]) -> str:
    """`data` as TOML: each table's values, then its subtables under their dotted headers."""
    lines: list[str] = []

    def table(node: Mapping[str, Any], prefix: tuple[str, ...]) -> None:
        values = {k: v for k, v in node.items() if not isinstance(v, Mapping)}
        if prefix and (values or not any(isinstance(v, Mapping) for v in node.values())):
            lines.extend([""] if lines else [])
            lines.append(f"[{'.'.join(_key(p) for p in prefix)}]")
        lines.extend(f"{_key(k)} = {_value(v)}" for k, v in values.items())
        for k, v in node.items():
            if isinstance(v, Mapping):
                table(v, (*prefix, k))

    table(data, ())
    return "\n".join(lines) + "\n"
