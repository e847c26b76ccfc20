"""`hasten study imitation`: the IL tables read from what a `hasten demo --with-policy` run writes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tools.studies.imitation import tables


def _method(speeds: list[float], dtw: float, stops: int = 0) -> dict:
    return {
        "curve_speeds": speeds,
        "dtw_mm": {"10": dtw},
        "protective_stops": [{"speed": 10, "iteration": 1, "update": 1}] * stops,
        "heldout_dtw_mm": {"10": {"mean": dtw, "sd": 0.05}},
        "heldout_protective_stops": {"10": 0},
        "heldout_new_sitting_dtw_mm": {"10": {"mean": dtw + 0.1, "sd": 0.1}},
        "heldout_new_sitting_unadapted_dtw_mm": {"10": {"mean": 4.0, "sd": 0.5}},
        "heldout_new_sitting_protective_stops": {"10": 1},
    }


def _write(path: Path, obj: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))


def _peg_run(root: Path) -> Path:
    task = root / "peg-in-hole"
    lirlc = [2, 2, 2, 4, 4, 4, 7, 7, 7, 10, 10, 10]
    i2rlc = [s for s in range(2, 11) for _ in range(3)]
    _write(
        task / "results.json",
        {
            "methods_run": ["i2rlc", "lirlc"],
            "heldout_replays": 3,
            "bound": {"shape": "task"},
            "sittings": {"new_sittings": {"lirlc": [{}, {}, {}]}},
            "methods": {"i2rlc": _method(i2rlc, 1.0), "lirlc": _method(lirlc, 0.9)},
        },
    )
    for name, stopped in (("i2rlc", 0), ("lirlc", 1)):
        rows = [{"rollout": k + 1, "inserted": True, "protective_stop": k < stopped} for k in range(30)]
        _write(task / f"rollouts_{name}" / "rollouts.json", {"rollouts": rows})
        pos = {
            y: {"rollouts": 5, "success_rate": rate, "rms_force_n": [2.5, 0.2], "duration_s": 1.2}
            for y, rate in (("-0.030", 0.8), ("+0.000", 1.0), ("+0.030", 1.0))
        }
        _write(task / f"eval_{name}.json", {"task": "peg-in-hole", "positions": pos})
    return root


def test_the_peg_tables_state_counts_stops_and_success(tmp_path: Path) -> None:
    out = tables(_peg_run(tmp_path), "peg-in-hole")
    assert out["demonstrations"] == 1 and out["rollouts_per_method"] == 30
    assert out["evaluation_rollouts_per_position"] == 5
    refine = {r[0]: r for r in out["tables"]["refinement"]["rows"]}
    assert refine["LIRLC"][1] == "12" and refine["I2RLC"][1] == "27"
    assert refine["LIRLC"][2] == "0.900 ± 0.050"
    assert refine["LIRLC"][3] == "1.00 / 4.00"
    assert refine["LIRLC"][4] == "1"  # the new sitting's stop counts
    assert "(3 sittings)" in out["tables"]["refinement"]["columns"][3]
    policies = {r[0]: r for r in out["tables"]["policies"]["rows"]}
    assert policies["LIRLC's (12 playbacks to 10x)"][1] == "30 of 30 (1 stopped, left out)"
    assert policies["I2RLC's (27 playbacks to 10x)"][2] == "80 / 100 / 100 %"


def test_a_run_without_its_evaluation_is_an_error_naming_the_file(tmp_path: Path) -> None:
    run = _peg_run(tmp_path)
    for name in ("i2rlc", "lirlc"):
        (run / "peg-in-hole" / f"eval_{name}.json").unlink()
    with pytest.raises(ValueError, match="eval_<method>.json"):
        tables(run, "peg-in-hole")
    (run / "peg-in-hole" / "results.json").unlink()
    with pytest.raises(ValueError, match="results.json: missing"):
        tables(run, "peg-in-hole")
    with pytest.raises(ValueError, match="curved-erase"):
        tables(run, "curved-erase")


def test_a_policy_trained_again_on_the_same_data_is_a_row_of_its_own(tmp_path: Path) -> None:
    run = _peg_run(tmp_path)
    task = run / "peg-in-hole"
    again = json.loads((task / "eval_lirlc.json").read_text())
    again["positions"]["-0.030"]["success_rate"] = 0.4
    _write(task / "eval_lirlc_seed1.json", again)
    rows = [r for r in tables(run, "peg-in-hole")["tables"]["policies"]["rows"] if r[0].startswith("LIRLC")]
    label = "LIRLC's (12 playbacks to 10x), training seed"
    assert [r[0] for r in rows] == [f"{label} 0", f"{label} 1"]
    assert rows[1][2] == "40 / 100 / 100 %"
    _write(task / "eval_lirlc_seedx.json", again)
    with pytest.raises(ValueError, match="eval_lirlc_seedx.json: the training seed"):
        tables(run, "peg-in-hole")
