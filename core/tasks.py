"""The task names and the task-offset format, without the simulator (the config and the CLI need
them; `core/sim/scenes.py` builds the scenes).

An offset moves a task's fixtures (or, for the policy, its start pose) by (dx, dy) metres in the
base frame. It is written one way everywhere: `[dx, dy]` in a TOML config, `DX,DY` on the command
line (`--offset 0.03,0`), both read by `parse_offset`.
"""

from __future__ import annotations

import math

TASKS = ("flat-erase", "curved-erase", "peg-in-hole")
HOLE_DEPTH_M = 0.040  # the peg's hole (core/sim/scenes.py builds it; the task bound guards its walls)
MAX_TASK_OFFSET_M = 0.10  # the scenes are laid out for fixtures within +-10 cm of the nominal centre


def parse_offset(value: str | list | tuple, limit_m: float | None = MAX_TASK_OFFSET_M) -> tuple[float, float]:
    """`"DX,DY"` (the CLI) or `[dx, dy]` (a config) in metres -> (dx, dy); ValueError when malformed,
    not finite or beyond `limit_m` on either axis (None: no limit)."""
    text = value if isinstance(value, str) else None
    try:
        parts = text.split(",") if text is not None else list(value)
        if len(parts) != 2:
            raise ValueError
        dx, dy = (float(x) for x in parts)
    except (TypeError, ValueError):
        raise ValueError(f"an offset is DX,DY in metres (e.g. 0.03,0; in a config [0.03, 0.0]), got {value!r}") from None
    if not (math.isfinite(dx) and math.isfinite(dy)):
        raise ValueError(f"offset {value!r} must be finite")
    if limit_m is not None and max(abs(dx), abs(dy)) > limit_m:
        raise ValueError(f"offset {value!r} must be within +-{limit_m:.2f} m on each axis")
    return dx, dy


def format_offset(offset: tuple[float, float]) -> str:
    """The TOML form of an offset, for `--set rig.offset=...`."""
    return f"[{float(offset[0])!r}, {float(offset[1])!r}]"
