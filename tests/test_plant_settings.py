"""One home for every plant parameter: the rig profile (core/sim/profile.py).

Each profile field, set through `--plant KEY=VALUE` as a user sets it, must reach the plant the
same way on every path: the in-process plant of `hasten sim/refine/eval` (the arm `arm_for` builds
from `profile_from_args`) and the follower actor's (the arm `open_sim_arm` builds from the config
`hasten demo` and `hasten study sweep` launch: `--plant K=V` becomes `--set rig.plant.K=V`). Each arm
reports the value it uses (`SimArm.plant_parameters`: the sensor noise as drawn), so a parameter
that one path reads from somewhere else (a follower's own noise setting) shows up as a mismatch.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from actors.backends.sim import open_sim_arm
from core.config import load_config, parse_set
from core.follower import controller_for
from core.sim.plant import arm_for
from core.sim.profile import DEFAULT_PROFILE, get_profile
from core.sim.profile import flatten as flatten_profile
from tools.cli.common import profile_from_args
from tools.cli.main import build_parser

ROOT = Path(__file__).resolve().parents[1]
REFINE_CONFIG = ROOT / "deploy" / "sim-refine.toml"
TASK = "flat-erase"  # a scene with ink: every ink parameter is used
OTHER_CHOICE = {
    "solver.first_pose": ("measured", "commanded"),
    "solver.ee_mass_at": ("tcp", "flange"),
    "ft.filter": ("butterworth", "omron"),
    "ft.zeroing": ("ideal", "omron"),
    "ink.removal": ("threshold", "preston"),
    "operator.model": ("scripted", "human"),
}
FIELDS = [k for k in flatten_profile(get_profile(DEFAULT_PROFILE)) if k != "name"]


def changed_value(key: str, value: object) -> object:
    """A valid value of `key` other than the default profile's."""
    if key in OTHER_CHOICE:
        a, b = OTHER_CHOICE[key]
        return b if value == a else a
    if isinstance(value, int):
        return value + 3
    return round(float(value) * 1.25 + 0.003, 6)  # stays inside every range the profile checks


def toml(value: object) -> str:
    return f'"{value}"' if isinstance(value, str) else repr(value)


def test_every_profile_field_is_covered():
    """The parametrized fields are the profile's own (27): a field added to the profile is tested too."""
    assert len(FIELDS) == 27 and "ft.noise_force_std_n" in FIELDS and "seed" in FIELDS


@pytest.mark.parametrize("key", FIELDS)
def test_a_plant_override_reaches_the_actor_and_the_in_process_plant_alike(key):
    default = flatten_profile(get_profile(DEFAULT_PROFILE))[key]
    value = changed_value(key, default)
    item = f"{key}={toml(value)}"
    # In-process: `hasten refine --plant K=V` (and sim, eval: the same option).
    in_process = arm_for(TASK, (0.0, 0.0), profile_from_args(build_parser().parse_args(["refine", "--plant", item])))
    # Through the actors: `hasten demo --plant K=V` launches the configs with --set rig.plant.K=V.
    config = load_config(REFINE_CONFIG, parse_set([f'rig.task="{TASK}"', f"rig.plant.{item}"]), paths=False)
    actor = open_sim_arm(config.rig)
    try:
        assert in_process.plant_parameters()[key] == value
        assert actor.plant_parameters() == in_process.plant_parameters()
        # The control tick built on each arm (one factory for every path) has the same settings.
        a, b = controller_for(actor), controller_for(in_process)
        assert a.fdcc.gains == b.fdcc.gains
        assert type(a.filter) is type(b.filter) and a.zero_each_session == b.zero_each_session
        if key.startswith("solver."):
            assert getattr(a.fdcc.gains, key.split(".")[1]) == value
    finally:
        in_process.close()
        actor.close()


def test_the_follower_actor_process_reports_the_noise_it_draws(tmp_path):
    """The actor as a process (`hasten actor follower`): its `plant` log line names the sensor noise
    it uses, the one `--set rig.plant.ft.noise_force_std_n` gave (it once used a setting of its own)."""
    cfg = tmp_path / "rig.toml"
    cfg.write_text(
        f'[rig]\nnamespace = "hasten/plant-test"\nclock = "lockstep"\ntask = "{TASK}"\nout_dir = "{tmp_path}"\n'
        '[zenoh]\nmode = "peer"\n[actors.follower]\nkind = "follower"\nsource = "pose"\n'
    )
    cmd = [sys.executable, "-m", "tools.cli", "actor", "follower", "--config", str(cfg)]
    cmd += ["--set", "rig.plant.ft.noise_force_std_n=3.0", "--set", "rig.plant.ft.noise_torque_std_nm=0.2"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    plant = None
    try:
        for line in proc.stderr:
            if line.startswith("{") and '"event": "plant"' in line:
                plant = json.loads(line)
                break
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    assert plant is not None, "the follower logged no plant line"
    assert plant["parameters"]["ft.noise_force_std_n"] == 3.0
    assert plant["parameters"]["ft.noise_torque_std_nm"] == 0.2
    assert plant["profile"] == f"{DEFAULT_PROFILE}+ft.noise_force_std_n=3.0,ft.noise_torque_std_nm=0.2"
