"""The sweep's grid and summary, the paper comparison's claims, the playback table's calibration check."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from rig import ROOT

from core.paper import PAPER_SPEEDS, paper_dtw
from tools.studies.paper import claims
from tools.studies.sweep import grid_points, parse_grid, summarise


def test_grid_is_checked_by_name_and_expanded():
    grid = parse_grid(["ft.bias_force_std_n=0,1,2", "servo.lag_s=0,0.03"])
    assert grid == [("ft.bias_force_std_n", [0.0, 1.0, 2.0]), ("servo.lag_s", [0.0, 0.03])]
    points = grid_points(grid)
    assert len(points) == 6 and points[1] == {"ft.bias_force_std_n": 0.0, "servo.lag_s": 0.03}
    with pytest.raises(ValueError, match="servo.lagg"):
        parse_grid(["servo.lagg=0,1"])
    with pytest.raises(ValueError, match="must be in"):
        parse_grid(["servo.lag_s=0,5"])  # outside the profile's documented range
    with pytest.raises(ValueError, match="one or two"):
        parse_grid(["seed=0,1", "servo.lag_s=0", "ft.bias_force_std_n=1"])


def _results(irlc: float, i2rlc: float, e_irlc: float, e_i2rlc: float, stops: int = 0) -> dict:
    def method(d, e):
        return {"dtw_mm": {"10": d}, "rms_force_n": {"10": 4.0}, "erased_fraction": {"10": e}, "protective_stops": []}

    m = {"playback": method(5.0, 0.4), "irlc": method(irlc, e_irlc), "i2rlc": method(i2rlc, e_i2rlc)}
    m["i2rlc"]["protective_stops"] = [{"speed": 10, "iteration": 1, "update": 1}] * stops
    return {"methods": m}


def test_sweep_summary_is_the_median_advantage_of_i2rlc():
    s = summarise([_results(1.5, 1.0, 0.90, 0.99), _results(1.2, 1.4, 0.95, 0.93), _results(2.0, 1.1, 0.80, 0.97)], 10)
    assert s["seeds"] == 3
    assert s["irlc"]["dtw_mm"] == 1.5 and s["i2rlc"]["dtw_mm"] == 1.1
    assert s["advantage_dtw_mm"] == pytest.approx(0.4)  # medians: 1.5 - 1.1
    assert s["advantage_erased"] == pytest.approx(0.97 - 0.90)


def test_claims_are_judged_as_the_paper_states_them():
    speeds = {str(n): 1.0 for n in PAPER_SPEEDS}
    base = {"dtw_mm": dict(speeds), "rms_force_n": dict(speeds), "erased_fraction": {"10": 0.5}, "protective_stops": []}
    irlc = json.loads(json.dumps(base)) | {"erased_fraction": {"10": 0.90}}
    i2rlc = json.loads(json.dumps(base)) | {"erased_fraction": {"10": 0.97}}
    for k, n in enumerate(PAPER_SPEEDS):
        i2rlc["dtw_mm"][str(n)] = 0.5 if k < 6 else 1.5  # ahead at 6 of 8 speeds
    c = claims("flat-erase", {"methods": {"playback": base, "irlc": irlc, "i2rlc": i2rlc}})
    assert c["i2rlc_dtw_below_irlc"] == {"speeds": 8, "wins": 6, "holds": True}
    assert c["at_10x_i2rlc_erases_95_irlc_leaves_segments"]["holds"]
    assert c["no_protective_stop_for_i2rlc"]["holds"]
    i2rlc["dtw_mm"]["3"] = 1.5  # 5 of 8
    i2rlc["protective_stops"] = [{"speed": 3, "iteration": 2, "update": 5}]
    c = claims("flat-erase", {"methods": {"playback": base, "irlc": irlc, "i2rlc": i2rlc}})
    assert not c["i2rlc_dtw_below_irlc"]["holds"] and not c["no_protective_stop_for_i2rlc"]["holds"]


def test_playback_table_checks_the_ratio_to_the_paper():
    out = subprocess.run(
        [sys.executable, "-m", "tools.cli", "sim", "--task", "peg-in-hole", "--speeds", "3,10", "--json"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout)
    assert r["profile"] == "rig" and r["profile_parameters"]["servo.lag_s"] == 0.03
    rows = r["tasks"]["peg-in-hole"]["rows"]
    assert [row["speed"] for row in rows] == [3, 10]
    for row in rows:
        assert row["ratio"] == pytest.approx(row["dtw_mm_median"] / paper_dtw("peg-in-hole", "playback", row["speed"]), abs=0.01)
        assert row["within_target"] == (0.3 <= row["ratio"] <= 3.0)
