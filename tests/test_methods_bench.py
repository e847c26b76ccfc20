"""The method bench's tables (tools/studies/methods.py): figures per demonstration, bootstrap
intervals over demonstrations, ratios, the check against the naive playback."""

from __future__ import annotations

import pytest

from tools.studies.methods import bootstrap_ci, first_within, methods_table, per_seed, ratios, results_file, summarise


def _method(held: float, new: float, erased: float, curve: list[float], speeds: list[int], stops: int = 0) -> dict:
    return {
        "dtw_mm": {"10": curve[-1]},
        "rms_force_n": {"10": 5.0},
        "heldout_dtw_mm": {"10": {"mean": held, "sd": 0.01}},
        "heldout_new_sitting_dtw_mm": {"10": {"mean": new, "sd": 0.1}},
        "heldout_new_sitting_unadapted_dtw_mm": {"10": {"mean": 3 * new, "sd": 0.1}},
        "heldout_erased_fraction": {"10": {"mean": erased, "sd": 0.0}},
        "curve_dtw_mm": {"10": curve},
        "curve_speeds": speeds,
        "playbacks_to_top_speed": len(curve),
        "protective_stops": [{"speed": 10, "iteration": 1, "update": 1}] * stops,
    }


def _run(demo: int, lirlc: float, i2rlc: float, erased_lirlc: float) -> dict:
    methods = {
        "playback": {
            "dtw_mm": {"10": 6.0},
            "heldout_dtw_mm": {"10": {"mean": 6.0, "sd": 0.1}},
            "heldout_erased_fraction": {"10": {"mean": 0.60, "sd": 0.0}},
            "playbacks_to_top_speed": 1,
        },
        "i2rlc": _method(i2rlc, 1.5 * i2rlc, 0.90, [2.0, 1.6, 1.4], [10, 10, 10]),
        "lirlc": _method(lirlc, 1.2 * lirlc, erased_lirlc, [3.0, 1.4, 1.2, 1.0], [7, 7, 10, 10]),
    }
    return {
        "task": "flat-erase",
        "arm": "task",
        "demo": demo,
        "wall_s": 1.0,
        "results": {"methods_run": ["playback", "i2rlc", "lirlc"], "speeds": list(range(2, 11)), "methods": methods},
    }


def test_the_bench_summarises_over_demonstrations_with_intervals_and_per_seed():
    runs = [_run(0, 0.8, 1.2, 0.95), _run(1, 1.0, 1.1, 0.50), _run(2, 0.9, 1.3, 0.97)]
    summary = summarise(runs)
    row = summary["flat-erase/task/lirlc"]
    assert row["heldout_dtw_mm"]["mean"] == pytest.approx(0.9) and row["heldout_dtw_mm"]["n"] == 3
    lo, hi = row["heldout_dtw_mm"]["ci95"]
    assert 0.8 <= lo < 0.9 < hi <= 1.0  # within the range of the demonstrations, around the mean
    assert row["new_sitting_dtw_mm"]["mean"] == pytest.approx(1.08)
    # the first playback at 10x within 1.5 mm: the curve's third (the first two were at 7x)
    assert row["playbacks_to_1_5_mm"]["mean"] == 3 and summary["flat-erase/task/i2rlc"]["playbacks_to_1_5_mm"]["mean"] == 3
    result = {"summary": summary, "per_seed": per_seed(runs), "demos": 3, "heldout": 3, "runs": runs}
    r = ratios(result, "flat-erase", "task/lirlc", "task/i2rlc")
    assert r["n"] == 3 and r["at_most_0_8"] == 2 and r["per_demo"]["1"] == pytest.approx(1.0 / 1.1)
    table = methods_table(result)
    # demonstration 1's LIRLC erased less than its naive playback's 0.60
    assert "erased less than the naive playback (held out, > 1 point): flat-erase/task/lirlc on demos 1" in table
    saved = results_file(result, "hasten bench methods --task flat-erase")
    assert saved["tables"]["per-seed"]["columns"] == ["task / arm / method", "demo 0", "demo 1", "demo 2"]
    assert saved["erased_below_playback"]["flat-erase"]["flat-erase/task/lirlc"] == [1]


def test_bootstrap_interval_and_first_within():
    lo, hi = bootstrap_ci([1.0] * 5)
    assert lo == hi == 1.0
    lo, hi = bootstrap_ci(list(range(10)))
    assert 2.0 < lo < 4.5 < hi < 7.0
    m = {"curve_dtw_mm": {"10": [2.0, 1.6]}, "curve_speeds": [10, 10]}
    assert first_within(m, "10", 1.5) is None
    assert first_within({"dtw_mm": {"10": 1.2}}, "10", 1.5) == 1  # the naive playback: one playback


def test_the_bench_runs_a_development_set_from_first_demo_and_its_arms_name_their_bound(tmp_path):
    """--first-demo 12: demonstration 12 (operator and plant seed 12), its column named so; the arm
    `unguided` is the task bound without its guided part."""
    from core.refine.settings import task_bound
    from tools.studies.method_arms import ARMS
    from tools.studies.methods import BOUNDS, bench_methods

    result = bench_methods(("flat-erase",), demos=1, first_demo=12, heldout=1, speeds=[2], arms=("adaptive",), out=tmp_path)
    assert [r["demo"] for r in result["runs"]] == [12] and list(result["per_seed"]["flat-erase/adaptive/lirlc"]) == ["12"]
    assert results_file(result, "hasten bench methods")["tables"]["per-seed"]["columns"] == ["task / arm / method", "demo 12"]
    assert BOUNDS[ARMS["unguided"].bound]("peg-in-hole") == task_bound("peg-in-hole", guided_depth_m=None)
    assert task_bound("peg-in-hole").guided_depth_m is not None
