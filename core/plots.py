"""The refinement plots a person would rather look at than read: learning curves (the paper's
figure), executed XY paths at the top speed against the demonstration, contact force over time."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402

from core.refine import Iteration  # noqa: E402
from core.se3 import PoseTrajectory  # noqa: E402

COLORS = {"playback": "#888888", "irlc": "#d62728", "i2rlc": "#1f77b4", "lirlc": "#2ca02c"}
LABELS = {"playback": "playback", "irlc": "IRLC", "i2rlc": "I2RLC", "lirlc": "LIRLC"}


def learning_curves(results: dict, path: Path) -> None:
    """DTW after each playback (an execution of the arm: the budget a lab pays) up to each method's top speed."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    for method in ("irlc", "i2rlc", "lirlc"):
        curves = results["methods"].get(method, {}).get("curve_dtw_mm", {})
        if not curves:
            continue
        top = max(curves, key=float)
        curve = curves[top]
        ax.plot(range(1, len(curve) + 1), curve, marker="o", ms=3, color=COLORS[method], label=f"{LABELS[method]} (to {top}x)")
        for stop in results["methods"][method].get("protective_stops", []):
            if method == "irlc" and str(stop["speed"]) == top:
                ax.axvline(stop["iteration"], color=COLORS[method], ls=":", lw=1)
                ax.text(stop["iteration"], ax.get_ylim()[1] * 0.9, " protective stop", color=COLORS[method], fontsize=8)
    ax.set_xlabel("playbacks (executions of the arm)")
    ax.set_ylabel("DTW [mm]")
    ax.set_title(f"{results['task']}: learning curves to the top speed")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def paths_xy(desired: PoseTrajectory, finals: dict[str, Iteration], speed: int, task: str, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(5.6, 4.6), dpi=120)
    ax.plot(
        desired.positions[:, 0] * 1000,
        desired.positions[:, 1] * 1000,
        color="black",
        lw=2.5,
        alpha=0.35,
        label="demonstration (desired)",
    )
    for method, it in finals.items():
        p = it.measured.positions * 1000
        ax.plot(p[:, 0], p[:, 1], color=COLORS[method], lw=1.2, label=f"{LABELS[method]} ({it.dtw_mm:.2f} mm)")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{task}: executed paths at {speed}x, final iteration")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def contact_force(finals: dict[str, Iteration], speed: int, task: str, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6.4, 3.4), dpi=120)
    for method, it in finals.items():
        if it.forces is None or len(it.forces) == 0:
            continue
        f = (it.forces**2).sum(1) ** 0.5
        t = [k / it.reference.rate_hz for k in range(len(f))]
        ax.plot(t, f, color=COLORS[method], lw=1.0, label=f"{LABELS[method]} (RMS {it.rms_force_n:.2f} N)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("|F| [N]")
    ax.set_title(f"{task}: contact force at {speed}x, final iteration")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_plots(results: dict, demo_measured: PoseTrajectory, finals: dict[tuple[str, int], Iteration], out: Path) -> list[Path]:
    """learning_curves.png, paths_<N>x.png and force_<N>x.png for the top speed N."""
    top = max(results["speeds"])
    at_top = {m: finals[(m, top)] for m in ("playback", "irlc", "i2rlc", "lirlc") if (m, top) in finals}
    files = [out / "learning_curves.png", out / f"paths_{top}x.png", out / f"force_{top}x.png"]
    learning_curves(results, files[0])
    paths_xy(demo_measured.at_speed(top), at_top, top, results["task"], files[1])
    contact_force(at_top, top, results["task"], files[2])
    return files
