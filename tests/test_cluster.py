"""Studies on a real Ray cluster: a head and a worker started as separate processes (`ray start
--head`, `ray start --address`), two nodes on this machine, and the study engine's own rules without
one (tools/studies/engine.py).

- the same study of six in-process points locally and across both nodes gives byte-identical
  result.json files, and both nodes ran points;
- a worker killed mid-study (its whole process tree, as a machine that dies): the study finishes,
  the point it held is reported and run again on the head, every result equal to the local run's;
- a study run again runs nothing; a folder of another study's points is refused;
- a rig through the actors on a node (a sweep of two points, each its own namespace and router port):
  the sensor noise of the grid reaches the followers and makes the noisier playback track worse;
- a point larger than any node is refused before anything runs;
- without Ray: a failing point is retried once and reported, a point failing twice is kept in
  error.txt and the study goes on; a node with other code is refused;
- `hasten tune` writes a scheduler config that the scheduler reads back as the tuned LIRLC.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tools.studies.engine import Point, StudyError, code_fingerprint, execute, mixed_code, run_study
from tools.studies.ray_nodes import LocalCluster, wait_nodes

ROOT = Path(__file__).resolve().parents[1]
NODE_CPUS = 2  # logical: a rig point takes RIG_CPUS (2); on 2 cores the nodes share them
STUDY = ["study", "methods", "--task", "flat-erase", "--arms", "task", "--demos", "6", "--speeds", "2"]
STUDY += ["--methods", "playback,lirlc", "--heldout", "1"]


@pytest.fixture(scope="module")
def head():
    cluster = LocalCluster(NODE_CPUS)
    yield cluster
    cluster.close()


@pytest.fixture
def cluster(head):
    """The head and a fresh worker node (a test may kill it)."""
    worker = head.add_worker()
    yield head.address, worker
    if worker.proc.poll() is None:
        worker.stop()
    wait_nodes(head.address, 1)  # the head has seen it go: the next test starts from one node


def _hasten(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def local_study(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("local")
    run = _hasten(*STUDY, "--parallel", "2", "--out", str(out))
    assert run.returncode == 0, run.stderr[-3000:]
    return out


def _results(out: Path) -> dict[str, bytes]:
    return {p.parent.name: p.read_bytes() for p in sorted(out.glob("*/result.json"))}


def test_a_study_across_two_nodes_equals_the_local_one_byte_for_byte(cluster, local_study, tmp_path):
    address, _ = cluster
    out = tmp_path / "ray"
    run = _hasten(*STUDY, "--ray", address, "--out", str(out))
    assert run.returncode == 0, run.stderr[-3000:]
    assert "2 node(s)" in run.stderr
    local = _results(local_study)
    assert len(local) == 6 and _results(out) == local
    nodes = {json.loads((out / key / "run.json").read_text())["node"] for key in local}
    assert len(nodes) == 2, nodes  # both nodes ran points
    # run again: nothing runs, nothing changes
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("*/result.json")}
    again = _hasten(*STUDY, "--ray", address, "--out", str(out))
    assert again.returncode == 0 and "all done before" in again.stderr
    assert {p: p.stat().st_mtime_ns for p in out.glob("*/result.json")} == stamps
    # another study's folder is refused, named
    other = _hasten(*[x if x != "2" else "3" for x in STUDY], "--out", str(out))
    assert other.returncode == 2 and "args.json" in other.stderr


def test_a_worker_killed_mid_study_its_point_runs_again_and_the_study_finishes(cluster, local_study, tmp_path):
    address, worker = cluster
    out = tmp_path / "ray"
    study = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", *STUDY, "--ray", address, "--out", str(out)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 300
    while not list(out.glob("*/result.json")):  # points are running on both nodes now
        assert study.poll() is None and time.monotonic() < deadline
        time.sleep(0.1)
    worker.kill()
    _, err = study.communicate(timeout=600)
    assert study.returncode == 0, err[-3000:]
    assert _results(out) == _results(local_study)
    runs = [json.loads((out / key / "run.json").read_text()) for key in _results(out)]
    rerun = [r for r in runs if r["attempts"] == 2]
    assert rerun, f"no point was running on the killed worker: {runs}"
    assert all("died" in r["failures"][0].lower() or "dead" in r["failures"][0].lower() for r in rerun), rerun
    assert "running it again" in err


def test_a_sweep_of_rigs_through_the_actors_runs_on_the_nodes(cluster, tmp_path):
    """Two grid points of ft.noise_force_std_n (0 and 3 N per sample), each a rig recorded and
    refined at 2x on a node: the followers ran on their point's noise, the naive playback tracks
    worse under the noisier sensor (in process the same values move the 2x playback DTW by more than
    a millimetre; a grid over a field the actors ignored once gave byte-identical points), and the
    noisy point run on this machine gives the same result (lockstep rigs are deterministic)."""
    address, _ = cluster
    out, local = tmp_path / "sweep", tmp_path / "local"
    sweep_args = ["study", "sweep", "--task", "peg-in-hole", "--speed", "2", "--iters", "1", "--seeds", "1", "--json"]
    run = _hasten(*sweep_args, "--grid", "ft.noise_force_std_n=0,3", "--ray", address, "--out", str(out))
    assert run.returncode == 0, run.stderr[-3000:]
    sweep = json.loads(run.stdout.strip().splitlines()[-1])
    assert sweep["complete"] and len(sweep["points"]) == 2
    by_noise = {p["params"]["ft.noise_force_std_n"]: p for p in sweep["points"]}
    quiet, noisy = by_noise[0.0], by_noise[3.0]
    for noise, point in ((0.0, quiet), (3.0, noisy)):  # the point's files came back from its node
        logs = (out / f"point-{point['index']:03d}").glob("seed-0/logs/*.jsonl")
        plants = [json.loads(line) for log in logs for line in log.read_text().splitlines() if '"event": "plant"' in line]
        assert plants and all(p["parameters"]["ft.noise_force_std_n"] == noise for p in plants)
    assert noisy["playback"]["dtw_mm"] > quiet["playback"]["dtw_mm"] + 0.5
    refs = [(out / f"point-{p['index']:03d}" / "seed-0" / "peg-in-hole" / "references.npz").read_bytes() for p in (quiet, noisy)]
    assert refs[0] != refs[1]
    here = _hasten(*sweep_args, "--grid", "ft.noise_force_std_n=3", "--out", str(local))
    assert here.returncode == 0, here.stderr[-3000:]
    (point,) = json.loads(here.stdout.strip().splitlines()[-1])["points"]
    assert {**point, "index": noisy["index"]} == noisy


def test_a_point_larger_than_any_node_is_refused_before_anything_runs(head, tmp_path):
    address = head.address
    big = [Point("big", "tools.studies.tune:trial_point", {}, cpus=NODE_CPUS + 1)]
    with pytest.raises(StudyError, match=f"takes {NODE_CPUS + 1} CPUs"):
        run_study(big, tmp_path / "big", ray=address)
    assert not (tmp_path / "big" / "big").exists()


# --- the engine's rules without Ray ---------------------------------------------------------------


def flaky_point(args: dict, workdir: Path) -> dict:
    """Fails while its marker file says so: `fail` times, then returns its value."""
    marker = Path(args["marker"])
    left = int(marker.read_text()) if marker.exists() else 0
    if left > 0:
        marker.write_text(str(left - 1))
        raise RuntimeError(f"injected failure ({left} left)")
    (workdir / "note.txt").write_text("ran")
    return {"value": args["value"]}


def test_a_failing_point_is_reported_and_retried_once_and_a_second_failure_is_kept(tmp_path, capsys):
    sys.path.insert(0, str(ROOT / "tests"))  # the pool's processes import this module by name
    try:
        once, twice = tmp_path / "once", tmp_path / "twice"
        once.write_text("1")
        twice.write_text("2")
        points = [
            Point("ok", "test_cluster:flaky_point", {"marker": str(tmp_path / "none"), "value": 1}),
            Point("once", "test_cluster:flaky_point", {"marker": str(once), "value": 2}),
            Point("twice", "test_cluster:flaky_point", {"marker": str(twice), "value": 3}),
        ]
        out = tmp_path / "study"
        outcomes = run_study(points, out, parallel=1)
    finally:
        sys.path.remove(str(ROOT / "tests"))
    err = capsys.readouterr().err
    assert outcomes["ok"].result == {"value": 1} and outcomes["ok"].attempts == 1
    assert outcomes["once"].result == {"value": 2} and outcomes["once"].attempts == 2
    assert "once failed (RuntimeError: injected failure (1 left)); running it again" in err
    assert outcomes["twice"].result is None and outcomes["twice"].attempts == 2
    assert "injected failure (1 left)" in (out / "twice" / "error.txt").read_text()
    assert not (out / "twice" / "result.json").exists() and (out / "once" / "note.txt").read_text() == "ran"
    assert json.loads((out / "once" / "run.json").read_text())["failures"] == ["RuntimeError: injected failure (1 left)"]


def test_a_resumed_point_made_by_other_code_is_named(tmp_path, capsys):
    """A study resumed from its --out keeps the results there; one that other code made (its run.json's
    `code`) is said on stderr and listed by `mixed_code`, so a table of mixed commits is not silent."""
    sys.path.insert(0, str(ROOT / "tests"))
    try:
        marker = str(tmp_path / "none")
        points = [Point(k, "test_cluster:flaky_point", {"marker": marker, "value": v}) for k, v in (("a", 1), ("b", 2))]
        out = tmp_path / "study"
        first = run_study(points, out, parallel=1)
        assert mixed_code(first) == [] and first["a"].code == code_fingerprint()
        run = json.loads((out / "b" / "run.json").read_text())
        (out / "b" / "run.json").write_text(json.dumps({**run, "code": "0" * 16}))
        capsys.readouterr()
        again = run_study(points, out, parallel=1)
    finally:
        sys.path.remove(str(ROOT / "tests"))
    assert again["b"].result == {"value": 2} and again["b"].done_before
    assert mixed_code(again) == ["b"]
    assert "1 point(s) done before by other code than this (b)" in capsys.readouterr().err


def test_a_node_with_other_code_is_refused(tmp_path):
    with pytest.raises(StudyError, match="other hasten code"):
        execute("tools.studies.tune:trial_point", {}, str(tmp_path), "0" * 16)


def test_tune_writes_a_config_the_scheduler_reads_as_the_tuned_lirlc(tmp_path):
    from actors.scheduler import refinement_config
    from core.config import load_config

    out = tmp_path / "tune"
    args = ["tune", "--task", "flat-erase", "--budget", "3", "--batch", "3", "--top", "4", "--search-demos", "0"]
    args += ["--heldout-demos", "10", "--heldout", "1", "--out", str(out), "--json"]
    run = _hasten(*args)
    assert run.returncode == 0, run.stderr[-3000:]
    result = json.loads(run.stdout.strip().splitlines()[-1])
    trials = result["all_trials"]
    assert len(trials) == 3 and trials[0]["params"] == result["heldout"]["defaults"]["params"]  # the defaults first
    best = min(trials, key=lambda t: t["value"])
    assert result["best"]["number"] == best["number"]
    config = load_config(out / "tune-best.toml")
    rc = refinement_config(config.actors["scheduler"].params, "flat-erase")
    lead = rc.lead_schedule
    assert list(lead.speeds) == result["heldout"]["best"]["schedule"]
    assert lead.iterations == best["params"]["iterations"] and lead.gain == pytest.approx(best["params"]["gain"], abs=1e-4)
    assert rc.bound.tangent_m == pytest.approx(best["params"]["tangent_m"], abs=1e-5)
    # resumed: no trial runs again
    again = _hasten(*args)
    assert again.returncode == 0 and json.loads(again.stdout.strip().splitlines()[-1])["all_trials"] == trials
