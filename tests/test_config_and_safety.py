from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from core.config import ConfigError, load_config
from core.safety import ReferenceGate, SafetyLimits

TELEOP = Path(__file__).resolve().parents[1] / "deploy" / "sim-teleop.toml"


def test_the_teleop_config_loads():
    cfg = load_config(TELEOP)
    assert cfg.rig.clock == "lockstep"
    assert {a.kind for a in cfg.actors.values()} == {"leader", "follower", "recorder"}
    assert load_config(TELEOP, {"rig.task": "peg-in-hole"}).rig.task == "peg-in-hole"


@pytest.mark.parametrize(
    "text, where",
    [
        ("[rig]\ntask = 'flat-erase'\nspeed = 3\n[actors.f]\nkind='follower'\n", "rig.speed: unknown key"),
        ("[actors.f]\nkind = 'follower'\nrate_hz = 'fast'\n", "actors.f.rate_hz: expected a number"),
        ("[actors.f]\nkind = 'pilot'\n", "actors.f.kind"),
        ("[actors.f]\nkind = 'follower'\nbackend = 'kuka'\n", "actors.f.backend"),
        ("[actors.f]\nkind = 'follower'\nrestart = 'sometimes'\n", "actors.f.restart"),
        ("[actors.f]\nkind = 'follower'\n[actors.f.safety]\nworkspace_min = [0, 0]\n", "actors.f.safety.workspace_min"),
        ("[rig]\nclock = 'warp'\n[actors.f]\nkind='follower'\n", "rig.clock"),
        ("[supervisor]\nexit_with = 'ghost'\n[actors.f]\nkind='follower'\n", "supervisor.exit_with"),
        ("[rig\n", "not valid TOML"),
    ],
)
def test_config_errors_name_the_file_and_key(tmp_path, text, where):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(path) in str(err.value)
    assert where in str(err.value)


DOWN = pin.exp3(np.array([np.pi, 0.0, 0.0]))
HOME = np.array([-0.45, -0.13, 0.2])


def gate() -> ReferenceGate:
    g = ReferenceGate(SafetyLimits(), HOME, DOWN, now_s=0.0)
    assert g.offer(HOME, DOWN, 0.0) is None  # the stream starts at the held pose...
    g.target(0.0, 0.002)  # ...so the approach ends at once
    assert not g.approaching
    return g


def test_gate_rejects_out_of_workspace_and_jumps():
    assert "workspace" in gate().offer(np.array([0.5, 0.0, 0.2]), DOWN, 0.01)
    assert "jumps" in gate().offer(HOME + np.array([0.08, 0.0, 0.0]), DOWN, 0.01)
    assert "turns" in gate().offer(HOME, pin.exp3(np.array([0.0, 0.0, 1.0])) @ DOWN, 0.01)
    assert gate().offer(HOME + np.array([0.01, 0.0, 0.0]), DOWN, 0.02) is None


def test_jumps_are_judged_against_the_last_accepted_reference():
    g = gate()
    teleport = HOME + np.array([0.08, 0.0, 0.0])
    assert "jumps" in g.offer(teleport, DOWN, 0.01)  # refused...
    assert "jumps" in g.offer(teleport, DOWN, 0.02)  # ...and refused again: a refusal moves nothing
    assert g.offer(HOME + np.array([0.001, 0.0, 0.0]), DOWN, 0.03) is None  # the stream's next sample passes
    assert np.allclose(g.cmd_p, HOME + np.array([0.001, 0.0, 0.0]))
    # Creeping towards the teleport 40 mm at a time is a sequence of accepted steps, each judged
    # against the one before it.
    assert g.offer(HOME + np.array([0.041, 0.0, 0.0]), DOWN, 0.04) is None
    assert g.offer(teleport, DOWN, 0.05) is None


def test_gate_limits_the_tracked_speed():
    g = gate()
    g.offer(HOME + np.array([0.04, 0.0, 0.0]), DOWN, 0.0)
    p, _ = g.target(0.002, 0.002)
    assert np.linalg.norm(p - HOME) == pytest.approx(SafetyLimits().max_speed_m_s * 0.002)


def test_watchdog_holds_when_the_stream_goes_stale():
    g = gate()
    g.offer(HOME + np.array([0.04, 0.0, 0.0]), DOWN, 0.0)
    for i in range(5):
        g.target(0.002 * (i + 1), 0.002)
    held, _ = g.target(0.2, 0.002)  # 200 ms without a reference
    assert g.stale
    later, _ = g.target(0.5, 0.002)
    assert np.allclose(held, later)  # it holds still
    assert np.linalg.norm(held - HOME) < 0.02


def test_first_reference_far_away_is_approached_slowly():
    g = ReferenceGate(SafetyLimits(), HOME, DOWN, now_s=0.0)
    assert g.offer(HOME + np.array([0.1, 0.0, 0.0]), DOWN, 0.0) is None
    p, _ = g.target(0.002, 0.002)
    assert np.linalg.norm(p - HOME) == pytest.approx(SafetyLimits().approach_speed_m_s * 0.002)


def test_protective_stop_holds_until_reset():
    g = gate()
    g.protective_stop(HOME, DOWN)
    assert "reset" in g.offer(HOME, DOWN, 0.1)
    g.reset(HOME, DOWN, 0.2)
    assert g.offer(HOME + np.array([0.001, 0, 0]), DOWN, 0.21) is None


def test_ur_rtde_wrench_is_rotated_into_the_flange_frame():
    from actors.backends.ur_rtde import UrRtdeArm, flange_wrench_from_base

    rot = pin.exp3(np.array([np.pi, 0.0, 0.0]))  # flange pointing down
    w = flange_wrench_from_base(np.array([0.0, 0.0, 5.0, 0.1, 0.0, 0.0]), rot)
    assert np.allclose(w, [0.0, 0.0, -5.0, 0.1, 0.0, 0.0])  # up in base = -z of a downward flange
    with pytest.raises(ValueError, match="robot_ip"):
        UrRtdeArm("")
