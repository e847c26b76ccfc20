"""Refinement of accelerated demonstrations: playback, IRLC, I2RLC (paper §III-B/C, Algorithm 1) and LIRLC.

By responsibility: `settings` (every setting and its default, defined once: `RefinementConfig`,
`LeadConfig`, `TaskBound`), `update` (the update maths), `bounds` (how far a reference may move),
`sessions` (which playback an execution is: `Playback`, its sitting and sitting time), `methods`
(playback, IRLC, I2RLC, LIRLC and their schedules), `sittings` (a reference in another sitting: the
calibration hold and the adaptation), `comparison` (`compare_methods`, held-out
replays, results tables). Every public name is here, so `from core.refine import X` reads the same
whatever module X lives in. Names load on first use: `core.refine.settings` is light (the config and
`hasten --help` read its defaults) while the maths needs pinocchio. Pure: no files (a refinement's
files: actors/refine_files.py).
"""

from __future__ import annotations

import importlib
from typing import Any

_HOMES = {
    "settings": (
        "CALIBRATION_S",
        "LABELS",
        "METHODS",
        "SPEEDS",
        "SPHERE_BOUND",
        "TASK_BOUND_SHAPES",
        "Bound",
        "LeadConfig",
        "RefinementConfig",
        "TaskBound",
        "as_speed",
        "task_bound",
    ),
    "bounds": ("back_off", "bounded", "contact_normals", "limit_deviation", "limit_shaped"),
    "comparison": ("RefinementResult", "compare_methods", "heldout", "planned_playbacks", "results_table_md"),
    "methods": (
        "Demonstration",
        "Execute",
        "ExecutionLike",
        "Iteration",
        "i2rlc",
        "i2rlc_stages",
        "irlc",
        "lirlc",
        "matched_irlc_iterations",
        "playback",
    ),
    "sessions": (
        "CALIBRATION",
        "DEMO_SESSION",
        "HELDOUT",
        "NEW_SITTING",
        "UNADAPTED",
        "Playback",
        "SessionClock",
        "replay_of",
        "sensor_session",
    ),
    "sittings": ("SittingOffset", "adapt", "calibration_hold", "rest_offset"),
    "update": (
        "correction_of",
        "irlc_update",
        "lead_update",
        "measure_lag",
        "resample_correction",
        "subsample_to",
        "with_correction",
    ),
}
_HOME_OF = {name: module for module, names in _HOMES.items() for name in names}
__all__ = sorted(_HOME_OF)


def __getattr__(name: str) -> Any:
    module = _HOME_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'core.refine' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"core.refine.{module}"), name)
    globals()[name] = value  # once loaded, an ordinary attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
