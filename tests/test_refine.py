"""IRLC / I2RLC refinement in core/: the update, warm starts, and learning on a plant with lag."""

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import pytest
from scipy.linalg import expm, logm

from core.refine import (
    Demonstration,
    Playback,
    RefinementConfig,
    i2rlc,
    irlc,
    irlc_update,
    matched_irlc_iterations,
    playback,
    subsample_to,
)
from core.se3 import PoseTrajectory


def random_traj(n: int, seed: int) -> PoseTrajectory:
    rng = np.random.default_rng(seed)
    rots = np.array([pin.exp3(w) for w in rng.normal(scale=0.4, size=(n, 3))])
    return PoseTrajectory(rng.normal(scale=0.2, size=(n, 3)), rots)


def homogeneous(traj: PoseTrajectory, t: int) -> np.ndarray:
    return traj.pose(t).homogeneous


def test_update_matches_the_formula_computed_with_matrix_log_and_exp():
    ref, meas, des = random_traj(8, 1), random_traj(8, 2), random_traj(8, 3)
    out = irlc_update(ref, meas, des, 0.4)
    for t in range(8):
        expected = homogeneous(ref, t) @ expm(0.4 * np.real(logm(np.linalg.inv(homogeneous(meas, t)) @ homogeneous(des, t))))
        assert np.abs(homogeneous(out, t) - expected).max() < 1e-9


def test_update_is_the_identity_when_the_error_is_zero():
    ref, des = random_traj(10, 4), random_traj(10, 5)
    out = irlc_update(ref, des, des, 0.4)
    assert np.abs(out.positions - ref.positions).max() < 1e-12
    assert np.abs(out.rotations - ref.rotations).max() < 1e-12


def test_update_rejects_mismatched_lengths_and_bad_gains():
    with pytest.raises(ValueError, match="equal lengths"):
        irlc_update(random_traj(5, 0), random_traj(4, 0), random_traj(5, 0), 0.4)
    with pytest.raises(ValueError, match="gain"):
        irlc_update(random_traj(5, 0), random_traj(5, 0), random_traj(5, 0), 1.5)
    with pytest.raises(ValueError, match="speeds"):
        RefinementConfig(speeds=[1, 2])


@dataclass
class Run:
    measured: PoseTrajectory
    forces: np.ndarray
    protective_stop: bool = False


class LagPlant:
    """A tracking loop that lags: y_t = a r_t + (1 - a) y_{t-1} (positions; rotations followed)."""

    def __init__(self, a: float = 0.5) -> None:
        self.a = a
        self.calls: list[int] = []

    def __call__(self, ref: PoseTrajectory, playback: Playback | None = None) -> Run:
        self.calls.append(len(ref))
        y = np.empty_like(ref.positions)
        y[0] = ref.positions[0]
        for t in range(1, len(ref)):
            y[t] = self.a * ref.positions[t] + (1 - self.a) * y[t - 1]
        return Run(PoseTrajectory(y, ref.rotations.copy(), ref.rate_hz), np.zeros((len(ref), 3)))


def arc_demo(n: int = 600) -> Demonstration:
    s = np.linspace(0, 1, n)
    s = s**3 * (10 - 15 * s + 6 * s**2)
    ang = np.pi / 2 * s
    pts = np.stack([0.1 * np.cos(ang), 0.1 * np.sin(ang), 0.1 + 0 * s], 1)
    traj = PoseTrajectory(pts, np.repeat(np.eye(3)[None], n, 0))
    return Demonstration(reference=traj, measured=traj)


def aligned_error_mm(it, demo: Demonstration) -> float:
    """RMS of measured minus desired sample by sample: the error the update acts on."""
    desired = demo.measured.downsample(it.speed).positions
    return float(np.sqrt(((it.measured.positions - desired) ** 2).sum(1).mean())) * 1000


def test_irlc_lowers_the_error_iteration_by_iteration_on_a_lagging_plant():
    demo = arc_demo()
    its = list(irlc(LagPlant(), demo, speed=10, iterations=6, gain=0.4))
    errors = [aligned_error_mm(it, demo) for it in its]
    assert all(b < a for a, b in zip(errors, errors[1:], strict=False)), errors
    assert errors[-1] < 0.1 * errors[0]
    # A pure lag keeps the path's shape, so its DTW starts small; leading the reference first
    # distorts the shape (DTW up), then the learning brings it back down.
    assert its[-1].dtw_mm < its[1].dtw_mm


def test_i2rlc_warm_starts_each_stage_from_the_previous_last_reference():
    plant = LagPlant()
    demo = arc_demo(601)
    its = list(i2rlc(plant, demo, max_speed=5, iterations=3, gain=0.4))
    assert [(it.speed, it.iteration) for it in its] == [(n, i) for n in range(2, 6) for i in range(1, 4)]
    assert plant.calls == [601 // n for n in range(2, 6) for _ in range(3)]
    for prev, first in zip(its[2::3], its[3::3], strict=False):  # last of stage n-1, first of stage n
        expected = subsample_to(prev.reference, len(first.reference))
        assert np.array_equal(first.reference.positions, expected.positions)
    # The warm start keeps the first execution at a new speed far better than starting from scratch.
    scratch = next(irlc(plant, demo, speed=5, iterations=1, gain=0.4))
    assert aligned_error_mm(its[9], demo) < 0.6 * aligned_error_mm(scratch, demo)


def test_playback_and_matched_budget():
    plant = LagPlant()
    speeds = [2, 5, 10]
    assert [it.speed for it in playback(plant, arc_demo(), speeds)] == speeds
    assert matched_irlc_iterations(10, 3) == 27  # I2RLC's executions to finish stage 10


def test_protective_stop_ends_the_method_at_that_speed():
    class Stops(LagPlant):
        def __call__(self, ref, playback=None):
            run = super().__call__(ref)
            run.protective_stop = len(self.calls) == 2
            return run

    its = list(irlc(Stops(), arc_demo(), speed=4, iterations=5, gain=0.4))
    assert len(its) == 2 and its[-1].protective_stop


def test_compare_methods_gives_the_results_shape_and_the_tables():
    from core.refine import SessionClock, compare_methods, results_table_md

    config = RefinementConfig(speeds=[2, 3, 4], iterations=2, methods=("playback", "irlc", "i2rlc"))  # the paper's three
    result = compare_methods(LagPlant(), arc_demo(), config, "arc", clock=SessionClock(5.0))
    res = result.results
    assert sorted(result.finals) == sorted((m, n) for m in ("playback", "irlc", "i2rlc") for n in (2, 3, 4))
    assert res["speeds"] == [2, 3, 4] and res["iterations"] == 2 and res["gain"] == 0.4
    for name in ("playback", "irlc", "i2rlc"):
        assert set(res["methods"][name]["dtw_mm"]) == {"2", "3", "4"}
    assert len(res["methods"]["irlc"]["curve_dtw_mm"]["4"]) == 2 * 3  # matched budget
    assert len(res["methods"]["i2rlc"]["curve_dtw_mm"]["4"]) == 2 * 3  # stages 2, 3, 4
    table = results_table_md(res)
    assert "| playback |" in table and "| I2RLC |" in table and "Protective stops: none" in table


def test_refine_command_on_the_simulator_cuts_the_playback_error(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.cli",
            "refine",
            "--task",
            "flat-erase",
            "--speeds",
            "2-4",
            "--iters",
            "2",
            "--json",
            "--quiet",
            "--out",
            str(tmp_path),
        ],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    m = res["methods"]
    assert m["irlc"]["dtw_mm"]["4"] < 0.6 * m["playback"]["dtw_mm"]["4"]
    assert m["i2rlc"]["dtw_mm"]["4"] < 0.6 * m["playback"]["dtw_mm"]["4"]
    assert (tmp_path / "flat-erase" / "results.json").exists() and (tmp_path / "flat-erase" / "table.md").exists()


def test_hasten_demo_records_refines_and_plots(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = tmp_path / "demo"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "tools.cli",
            "demo",
            "--task",
            "peg-in-hole",
            "--speeds",
            "2-3",
            "--iters",
            "2",
            "--out",
            str(out),
        ],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=400,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    assert "| playback |" in run.stdout  # the tables are printed
    assert (out / "session.mcap").exists()
    task = out / "peg-in-hole"
    res = json.loads((task / "results.json").read_text())
    assert res["speeds"] == [2, 3] and res["iterations"] == 2
    for name in ("learning_curves.png", "paths_3x.png", "force_3x.png", "table.md", "refine.mcap"):
        assert (task / name).stat().st_size > 0, name


def test_limit_deviation_bounds_the_refined_reference():
    from core.refine import limit_deviation

    anchor = random_traj(6, 7)
    moved = PoseTrajectory(
        anchor.positions + np.array([0.1, 0.0, 0.0]), np.array([pin.exp3(np.array([0, 0, 1.0])) @ r for r in anchor.rotations])
    )
    out = limit_deviation(moved, anchor, 0.03, 0.3)
    assert np.allclose(np.linalg.norm(out.positions - anchor.positions, axis=1), 0.03)
    for r, a in zip(out.rotations, anchor.rotations, strict=True):
        assert np.linalg.norm(pin.log3(r @ a.T)) == pytest.approx(0.3)
    assert np.array_equal(limit_deviation(anchor, anchor, 0.03, 0.3).positions, anchor.positions)


def test_a_checkpoint_replays_what_it_saved_one_file_per_execution(tmp_path):
    """CheckpointedExecute writes each execution as it completes (a file each: rewriting one file of
    all of them was quadratic) and a new one over the same folder replays them without executing;
    a write that a kill interrupted (a .tmp.npz left behind) is not taken for an execution."""
    from actors.refine_files import CheckpointedExecute
    from core.follower import Execution
    from core.refine import Playback

    ran = []

    def execute(reference, playback):
        ran.append(playback)
        forces = np.full((len(reference), 3), float(playback.session))
        return Execution(reference, forces, float(playback.session), playback.replay == 2, None, {"erased": 0.5})

    ref = PoseTrajectory(np.linspace([0, 0, 0.1], [0.1, 0, 0.1], 20), np.repeat(np.eye(3)[None], 20, 0))
    plays = [Playback("irlc", 2, 1, session=s, replay=r) for s, r in ((0, 0), (1, 0), (1, 2))]
    first = CheckpointedExecute(execute, tmp_path / "checkpoint")
    results = [first(ref, p) for p in plays]
    assert len(ran) == 3 and len(list((tmp_path / "checkpoint").glob("*.npz"))) == 3
    (tmp_path / "checkpoint" / "half-written.tmp.npz").write_bytes(b"PK\x03\x04 cut")
    again = CheckpointedExecute(execute, tmp_path / "checkpoint")
    replayed = [again(ref, p) for p in plays]
    assert len(ran) == 3 and again.replayed == 3  # nothing executed again
    for a, b in zip(results, replayed, strict=True):
        assert np.array_equal(a.measured.positions, b.measured.positions) and np.array_equal(a.forces, b.forces)
        assert a.protective_stop == b.protective_stop and b.outcome == {"erased": 0.5}
    again(ref, Playback("irlc", 2, 1, session=2))  # a new one runs
    assert len(ran) == 4
