"""The paper's published figures (shared/paper/i2rlc-paper.tex), for side-by-side tables.

DTW in mm per speed 3x..10x (its Table "Playback, IRLC and I2RLC trajectory error comparison") and
the peg-in-hole RMS contact force in N (its Table "RMS contact force comparison").
"""

from __future__ import annotations

PAPER_SPEEDS = (3, 4, 5, 6, 7, 8, 9, 10)

PAPER_DTW_MM: dict[str, dict[str, tuple[float, ...]]] = {
    "flat-erase": {
        "playback": (4.319, 4.918, 5.128, 5.359, 5.432, 5.496, 5.603, 5.545),
        "irlc": (1.064, 1.251, 1.007, 0.855, 0.697, 0.652, 0.612, 0.615),
        "i2rlc": (0.585, 0.511, 0.479, 0.536, 0.483, 0.539, 0.447, 0.419),
    },
    "curved-erase": {
        "playback": (5.599, 5.666, 5.355, 6.755, 5.762, 6.016, 6.624, 6.005),
        "irlc": (2.103, 1.765, 1.460, 1.765, 1.239, 1.092, 1.193, 1.035),
        "i2rlc": (2.157, 1.733, 1.423, 1.140, 1.012, 0.923, 0.785, 0.817),
    },
    "peg-in-hole": {
        "playback": (1.000, 0.878, 0.784, 0.725, 0.689, 0.672, 0.663, 0.634),
        "irlc": (0.253, 0.234, 0.241, 0.154, 0.176, 0.179, 0.242, 0.156),
        "i2rlc": (0.283, 0.225, 0.210, 0.199, 0.167, 0.110, 0.127, 0.085),
    },
}

PAPER_PEG_RMS_FORCE_N: dict[str, tuple[float, ...]] = {
    "irlc": (5.69, 5.73, 5.80, 5.87, 6.05, 6.44, 6.88, 5.95),
    "i2rlc": (5.59, 5.60, 5.56, 5.78, 5.50, 5.95, 5.59, 5.54),
}

# Calibration targets of the plant: playback DTW within these ratios of the paper's (docs/simulated-rig.md).
PLAYBACK_RATIO_BOUNDS: dict[str, tuple[float, float]] = {
    "flat-erase": (0.5, 2.0),
    "curved-erase": (0.5, 2.0),
    "peg-in-hole": (0.3, 3.0),
}


def paper_dtw(task: str, method: str, speed: int) -> float | None:
    """The paper's DTW (mm) of `method` on `task` at `speed`, None outside 3x..10x."""
    if speed not in PAPER_SPEEDS:
        return None
    return PAPER_DTW_MM[task][method][PAPER_SPEEDS.index(speed)]
