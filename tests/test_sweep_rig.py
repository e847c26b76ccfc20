"""`hasten study sweep` through the actors measures what its grid names.

Two points of `ft.noise_force_std_n` (0 and 3 N per sample), each a whole rig run (a simulated
demonstration recorded, then refined at 2x), must differ where sensor noise acts: the follower's
plant reports the point's noise, and the naive playback tracks worse under the noisier sensor (in
process the same values move the 2x playback DTW by more than a millimetre). A grid over a field the
actors ignored once gave byte-identical points.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_a_sweep_over_the_sensor_noise_changes_the_rigs_it_runs(tmp_path):
    out = tmp_path / "sweep"
    cmd = [sys.executable, "-m", "tools.cli", "study", "sweep", "--task", "peg-in-hole", "--grid", "ft.noise_force_std_n=0,3"]
    cmd += ["--speed", "2", "--iters", "1", "--seeds", "1", "--parallel", "2", "--out", str(out), "--json"]
    run = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr[-3000:]
    sweep = json.loads(run.stdout.strip().splitlines()[-1])
    assert sweep["complete"] and len(sweep["points"]) == 2
    by_noise = {p["params"]["ft.noise_force_std_n"]: p for p in sweep["points"]}
    quiet, noisy = by_noise[0.0], by_noise[3.0]
    # What the followers of each point ran on: their own `plant` log lines.
    for noise, point in ((0.0, quiet), (3.0, noisy)):
        logs = (out / f"point-{point['index']:03d}").glob("seed-0/logs/*.jsonl")
        plants = [json.loads(line) for log in logs for line in log.read_text().splitlines() if '"event": "plant"' in line]
        assert plants and all(p["parameters"]["ft.noise_force_std_n"] == noise for p in plants)
    # What the noise does: the naive playback tracks worse, and the refined references differ.
    assert noisy["playback"]["dtw_mm"] > quiet["playback"]["dtw_mm"] + 0.5
    refs = [(out / f"point-{p['index']:03d}" / "seed-0" / "peg-in-hole" / "references.npz").read_bytes() for p in (quiet, noisy)]
    assert refs[0] != refs[1]
