"""The refinement plots a person would rather look at than read: learning curves (the paper's
figure), executed XY paths at the top speed against the demonstration, contact force over time.
Drawn after a run from the files it wrote (results.json, finals.npz: actors/refine_files.py), so
whatever ran the refinement (the scheduler actor, `hasten refine`) need not plot."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from core.refine.settings import LABELS, METHODS  # noqa: E402
from core.timing import REFERENCE_RATE_HZ  # noqa: E402

COLORS = {"playback": "#888888", "irlc": "#d62728", "i2rlc": "#1f77b4", "lirlc": "#2ca02c"}


def learning_curves(results: dict, path: Path) -> None:
    """DTW after each playback (an execution of the arm: the budget a lab pays) up to each method's top speed."""
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=120)
    for method in METHODS[1:]:  # the iterative ones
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


def paths_xy(desired: np.ndarray, finals: dict[str, dict], speed: float, task: str, path: Path) -> None:
    """`desired` (T, 3) and each method's final {"p": measured (T, 3), "dtw_mm"} at `speed`."""
    fig, ax = plt.subplots(figsize=(5.6, 4.6), dpi=120)
    ax.plot(desired[:, 0] * 1000, desired[:, 1] * 1000, color="black", lw=2.5, alpha=0.35, label="demonstration (desired)")
    for method, final in finals.items():
        p = final["p"] * 1000
        ax.plot(p[:, 0], p[:, 1], color=COLORS[method], lw=1.2, label=f"{LABELS[method]} ({final['dtw_mm']:.2f} mm)")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"{task}: executed paths at {speed}x, final iteration")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def contact_force(finals: dict[str, dict], speed: float, task: str, path: Path) -> None:
    """Each method's final {"f": forces (T, 3), "rms_force_n"} at `speed`, over playback time."""
    fig, ax = plt.subplots(figsize=(6.4, 3.4), dpi=120)
    for method, final in finals.items():
        if len(final["f"]) == 0:
            continue
        f = (final["f"] ** 2).sum(1) ** 0.5
        t = np.arange(len(f)) / REFERENCE_RATE_HZ
        ax.plot(t, f, color=COLORS[method], lw=1.0, label=f"{LABELS[method]} (RMS {final['rms_force_n']:.2f} N)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("|F| [N]")
    ax.set_title(f"{task}: contact force at {speed}x, final iteration")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_plots(out: Path) -> list[Path]:
    """learning_curves.png, paths_<N>x.png and force_<N>x.png for the top speed N, from the
    results.json and finals.npz a refinement wrote to `out`."""
    from actors.refine_files import FINALS, load_finals

    results = json.loads((out / "results.json").read_text())
    finals = load_finals(out / FINALS)
    top = max(results["speeds"])
    at_top = {
        m: {**finals[(m, top)], "dtw_mm": float(finals[(m, top)]["s"][0]), "rms_force_n": float(finals[(m, top)]["s"][1])}
        for m in COLORS
        if (m, top) in finals
    }
    files = [out / "learning_curves.png", out / f"paths_{top}x.png", out / f"force_{top}x.png"]
    learning_curves(results, files[0])
    desired = next((f["d"] for f in at_top.values() if "d" in f), np.zeros((0, 3)))
    paths_xy(desired, at_top, top, results["task"], files[1])
    contact_force(at_top, top, results["task"], files[2])
    return files
