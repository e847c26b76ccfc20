"""The `hasten` command line, run as a user would."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SIM_KEYS = {"task", "speed", "duration_s", "tracking_dtw_mm", "rms_force_n", "peak_force_n", "protective_stop"}
SIM_KEYS |= {"profile", "profile_parameters"}


def hasten(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, MUJOCO_GL="egl")
    return subprocess.run([sys.executable, "-m", "tools.cli", *args], capture_output=True, text=True, env=env, timeout=300)


def test_sim_json_is_one_object_with_the_documented_keys(tmp_path):
    image = tmp_path / "final.png"
    out = hasten("sim", "--task", "flat-erase", "--speed", "10", "--json", "--render", str(image))
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)  # exactly one JSON document on stdout
    assert set(report) == SIM_KEYS | {"erased_fraction", "demo_erased_fraction"}
    assert report["profile"] == "rig" and report["profile_parameters"]["solver.iterations"] == 10
    assert report["speed"] == 10 and report["duration_s"] == pytest.approx(2.6, abs=0.6)  # the person's pace varies
    assert report["tracking_dtw_mm"] > 1.0  # 10x playback does not track the demonstration
    assert image.stat().st_size > 10_000 and image.read_bytes()[:4] == b"\x89PNG"


def test_sim_peg_reports_insertion():
    out = hasten("sim", "--task", "peg-in-hole", "--speed", "2", "--json")
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert set(report) == SIM_KEYS | {"inserted", "insertion_depth_mm", "demo_inserted"}


@pytest.mark.parametrize(
    "args, message",
    [
        (["sim", "--task", "wipe"], "invalid choice"),
        (["sim", "--speed", "0"], "--speed wants a number >= 1"),
        (["refine", "--speeds", "2,x"], "--speeds wants"),
        (["sim", "--offset", "3cm"], "--offset"),
        (["sim", "--offset", "0.5,0"], "offset"),
    ],
)
def test_bad_arguments_are_named(args, message):
    out = hasten(*args)
    assert out.returncode == 2
    assert message in out.stderr


@pytest.mark.parametrize(
    "args, message",
    [
        (["eval", "policy.pt", "--offset", "0.03"], "--offset"),
        (["eval", "policy.pt", "--offsets", "0.03"], "unrecognized arguments: --offsets"),  # one format: --offset DX,DY
        (["demo", "--recipe", "huge"], "invalid choice"),
        (["demo", "--task", "flat-erase", "--speeds", "2,3", "--with-policy"], "--speeds 2,3 must include 6"),
    ],
)
def test_bad_arguments_of_other_commands_are_named(args, message):
    out = hasten(*args)
    assert out.returncode == 2
    assert message in out.stderr


def test_cli_defaults_are_the_configs():
    from core.config import FollowerParams, PolicyParams, RigConfig, SchedulerParams
    from core.safety import SafetyLimits
    from tools.cli.common import resolve_lazy
    from tools.cli.main import build_parser

    parser = build_parser()
    for command in ("demo", "refine"):
        args = parser.parse_args([command])
        assert args.speeds == list(SchedulerParams.speeds) and args.iters == SchedulerParams.iterations
        assert args.gain == SchedulerParams.gain and args.task == RigConfig.task
    # one default bound: the scheduler's shape, for hasten refine (--bound) and hasten demo (--bound-shape) alike
    assert SchedulerParams.bound_shape == "task" and parser.parse_args(["refine"]).bound == "task"
    assert parser.parse_args(["demo"]).bound_shape == SchedulerParams.bound_shape
    sim = resolve_lazy(parser.parse_args(["sim"]))
    assert sim.force_limit == SafetyLimits().force_limit_n and sim.offset == RigConfig.offset
    ev = parser.parse_args(["eval", "p.pt", "--offset", "0,-0.03", "--offset", "0.01,0"])
    assert ev.offset == [(0.0, -0.03), (0.01, 0.0)] and ev.mode == PolicyParams.mode and ev.m == PolicyParams.ensemble_m
    assert parser.parse_args(["dataset", "s.mcap", "--out", "d"]).camera == FollowerParams.camera


def test_recipe_choices_are_the_trainers():
    from core.act.train import RECIPES
    from tools.cli.main import build_parser

    parser = build_parser()
    for argv in (["train", "d", "--out", "p"], ["demo"]):
        action = next(a for a in parser._subparsers._group_actions[0].choices[argv[0]]._actions if a.dest == "recipe")
        assert list(action.choices) == list(RECIPES), argv


def test_every_reporting_command_has_json():
    from tools.cli.main import build_parser

    parser = build_parser()
    reporting = [["sim"], ["demo"], ["refine"], ["launch", "x.toml"], ["inspect", "f"], ["dataset", "s", "--out", "d"]]
    reporting += [["train", "d", "--out", "p"], ["eval", "p.pt"]]
    reporting += [["bench", b] for b in ("sim", "refine", "zenoh", "servoj", "act")]
    reporting += [["study", b] for b in ("step", "peg-plant", "hold", "methods", "robustness")]
    reporting += [["study", "act-lerobot", "d"], ["study", "paper", "r"], ["study", "sweep", "--grid", "seed=0", "--out", "o"]]
    for argv in reporting:
        assert parser.parse_args([*argv, "--json"]).json is True, argv


@pytest.mark.parametrize("command", ["inspect", "dataset"])
@pytest.mark.parametrize(
    "content, message",
    [
        (os.urandom(4096), "not an MCAP file (it does not begin with the MCAP magic)"),
        (b"", "empty file, not an MCAP recording"),
        (b"\x89MCA", "cut inside the MCAP magic (4 bytes)"),
        (Path(__file__).resolve().parents[1].joinpath("README.md").read_bytes(), "not an MCAP file"),
    ],
    ids=["random-bytes", "empty", "cut-magic", "readme"],
)
def test_a_file_that_is_not_a_recording_is_refused_naming_it(tmp_path, capsys, command, content, message):
    """`hasten inspect` and `hasten dataset` refuse a file that is no MCAP recording with exit 2 and a
    message naming the file (they reported random bytes as a truncated recording, or 'no finished
    rollout episodes'); a recording cut after its magic is another matter (hasten recover)."""
    from tools.cli.main import main

    path = tmp_path / "session.mcap"
    path.write_bytes(content)
    args = ["inspect", str(path)] if command == "inspect" else ["dataset", str(path), "--out", str(tmp_path / "ds")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert str(path) in err and message in err
    assert not (tmp_path / "ds").exists()
