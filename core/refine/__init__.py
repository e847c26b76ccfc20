"""Refinement of accelerated demonstrations: playback, IRLC, I2RLC (paper §III-B/C, Algorithm 1) and LIRLC.

By responsibility: `update` (the update maths), `bounds` (how far a reference may move), `sessions`
(which sitting each playback is in), `methods` (playback, IRLC, I2RLC, LIRLC and their schedules),
`comparison` (`compare_methods`, held-out replays, results tables). The public names of each are
here, so `from core.refine import X` reads the same whatever module X lives in. Pure: no files (a
refinement's files: actors/refine_files.py).
"""

from core.refine.bounds import (
    TASK_BOUND_SHAPES,
    Bound,
    TaskBound,
    back_off,
    bounded,
    contact_normals,
    limit_deviation,
    limit_shaped,
    task_bound,
)
from core.refine.comparison import (
    LABELS,
    METHODS,
    RefinementConfig,
    RefinementResult,
    compare_methods,
    heldout,
    results_table_md,
)
from core.refine.methods import (
    Demonstration,
    Execute,
    ExecutionLike,
    Iteration,
    LeadConfig,
    as_speed,
    i2rlc,
    i2rlc_stages,
    irlc,
    lirlc,
    matched_irlc_iterations,
    playback,
)
from core.refine.sessions import DEMO_SESSION, HELDOUT, NEW_SITTING, Playback, SessionClock, replay_of, sensor_session
from core.refine.update import (
    correction_of,
    irlc_update,
    lead_update,
    measure_lag,
    resample_correction,
    subsample_to,
    with_correction,
)

__all__ = [
    "DEMO_SESSION",
    "HELDOUT",
    "LABELS",
    "METHODS",
    "NEW_SITTING",
    "TASK_BOUND_SHAPES",
    "Bound",
    "Demonstration",
    "Execute",
    "ExecutionLike",
    "Iteration",
    "LeadConfig",
    "Playback",
    "RefinementConfig",
    "RefinementResult",
    "SessionClock",
    "TaskBound",
    "as_speed",
    "back_off",
    "bounded",
    "compare_methods",
    "contact_normals",
    "correction_of",
    "heldout",
    "i2rlc",
    "i2rlc_stages",
    "irlc",
    "irlc_update",
    "lead_update",
    "limit_deviation",
    "limit_shaped",
    "lirlc",
    "matched_irlc_iterations",
    "measure_lag",
    "playback",
    "replay_of",
    "resample_correction",
    "results_table_md",
    "sensor_session",
    "subsample_to",
    "task_bound",
    "with_correction",
]
