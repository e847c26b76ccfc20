from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from core.config import ACTOR_KINDS, ConfigError, load_config
from core.safety import ReferenceGate, SafetyLimits
from core.tasks import parse_offset

DEPLOY = Path(__file__).resolve().parents[1] / "deploy"
TELEOP = DEPLOY / "sim-teleop.toml"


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


@pytest.mark.parametrize("path", sorted(DEPLOY.glob("*.toml")), ids=lambda p: p.name)
def test_every_deploy_config_loads(path):
    # The files the actors read (a policy's checkpoint) are checked separately: they exist on the rig.
    cfg = load_config(path, paths=False)
    assert cfg.actors and {a.kind for a in cfg.actors.values()} <= set(ACTOR_KINDS)


def test_deploy_paths_are_checked_where_given(tmp_path):
    policy = DEPLOY / "sim-policy.toml"
    checkpoint = tmp_path / "policy.pt"
    with pytest.raises(ConfigError, match=r"sim-policy.toml: actors.policy.checkpoint: .*policy.pt: no such file"):
        load_config(policy, {"actors.policy.checkpoint": str(checkpoint)})
    checkpoint.write_bytes(b"")
    assert load_config(policy, {"actors.policy.checkpoint": str(checkpoint)}).actors["policy"].params.checkpoint == str(
        checkpoint
    )


def test_paths_are_checked_only_for_the_actors_of_this_host(tmp_path):
    path = tmp_path / "two.toml"
    path.write_text(
        "[actors.follower]\nkind = 'follower'\n[actors.policy]\nkind = 'policy'\nhost = 'gpu'\ncheckpoint = 'nowhere/policy.pt'\n"
    )
    assert load_config(path, host="local").actors["policy"].common.host == "gpu"
    with pytest.raises(ConfigError, match="actors.policy.checkpoint"):
        load_config(path, host="gpu")
    with pytest.raises(ConfigError, match="actors.policy.checkpoint"):
        load_config(path)


def test_the_registry_names_each_kinds_class():
    import importlib

    for kind, entry in ACTOR_KINDS.items():
        module, cls = entry.entry.split(":")
        assert getattr(importlib.import_module(module), cls).kind == kind
    order = sorted(ACTOR_KINDS, key=lambda k: ACTOR_KINDS[k].start_order)
    assert order[:2] == ["recorder", "follower"]  # sinks before producers


FOLLOWER = "[actors.follower]\nkind = 'follower'\n"
RT_UR = "[rig]\nclock = 'realtime'\n[actors.follower]\nkind = 'follower'\nbackend = 'ur_rtde'\nrobot_ip = '10.0.0.2'\n"
DXL = "[rig]\nclock = 'realtime'\n" + FOLLOWER + "[actors.l]\nkind = 'leader'\nbackend = 'dynamixel'\n"


@pytest.mark.parametrize(
    "text, where",
    [
        # time: the sim scene and the F/T filter are built for 500 Hz; any rate is whole steps per 50 Hz tick
        (FOLLOWER + "rate_hz = 250\n", "actors.follower.rate_hz: a sim follower runs at 500 Hz"),
        (FOLLOWER + "rate_hz = 0\n", "actors.follower.rate_hz: must be > 0"),
        (RT_UR + "rate_hz = 333\n", "actors.follower.rate_hz: the follower runs at 500 Hz"),
        (RT_UR.replace("realtime", "lockstep"), "actors.follower.backend: lockstep clock needs the sim backend"),
        (FOLLOWER + "lockstep_window = 0\n", "actors.follower.lockstep_window: must be 1..32 ticks, got 0"),
        (FOLLOWER + "lockstep_window = 33\n", "actors.follower.lockstep_window: must be 1..32 ticks, got 33"),
        (FOLLOWER + "camera_rate_hz = 30\n", "actors.follower.camera_rate_hz: must divide the control rate"),
        (FOLLOWER + "camera_rate_hz = 1000\n", "actors.follower.camera_rate_hz: must divide the control rate"),
        (FOLLOWER + "camera_rate_hz = -1\n", "actors.follower.camera_rate_hz: must be >= 0"),
        (FOLLOWER + "camera_width = 0\n", "actors.follower.camera_width"),
        (RT_UR.replace("robot_ip = '10.0.0.2'\n", ""), "actors.follower.robot_ip: missing"),
        (FOLLOWER + "[actors.l]\nkind = 'leader'\nrate_hz = 100\n", "actors.l.rate_hz: references are published once per 50 Hz"),
        # the leader arm: six servos, one id, offset and sign each
        (FOLLOWER + "[actors.l]\nkind = 'leader'\nids = [1, 2, 3, 4, 5]\n", "actors.l.ids: expected 6 values"),
        (FOLLOWER + "[actors.l]\nkind = 'leader'\noffsets = [0, 0, 0, 0, 0, 0, 0]\n", "actors.l.offsets: expected 6 values"),
        (FOLLOWER + "[actors.l]\nkind = 'leader'\nsigns = [1, 1, 2, 1, 1, 1]\n", "actors.l.signs: each sign is 1 or -1"),
        (FOLLOWER + "[actors.l]\nkind = 'leader'\nids = [1, 1, 3, 4, 5, 6]\n", "actors.l.ids: expected distinct"),
        (DXL, "actors.l.port: missing"),
        (DXL + "port = '/dev/hasten-no-such-port'\n", "actors.l.port: /dev/hasten-no-such-port: no such file"),
        (
            DXL.replace("realtime", "lockstep") + "port = 'loop://'\n",
            "actors.l.backend: the dynamixel leader runs on the wall clock",
        ),
        # paths that must exist when given
        (
            FOLLOWER + "[actors.s]\nkind = 'scheduler'\nsession = 'nowhere/session.mcap'\n",
            "actors.s.session: nowhere/session.mcap",
        ),
        (
            FOLLOWER + "[actors.s]\nkind = 'rollouts'\nreferences = 'nowhere/r.npz'\n",
            "actors.s.references: nowhere/r.npz: no such file",
        ),
        (FOLLOWER + "[actors.p]\nkind = 'policy'\ncheckpoint = 'nowhere/policy.pt'\n", "actors.p.checkpoint: nowhere/policy.pt"),
        (FOLLOWER + "[actors.p]\nkind = 'policy'\n", "actors.p.checkpoint: missing"),
        # offsets, timeouts, the rest
        ("[rig]\noffset = [0.5, 0.0]\n" + FOLLOWER, "rig.offset: offset (0.5, 0.0) must be within +-0.10 m"),
        (FOLLOWER + "[actors.p]\nkind = 'policy'\ncheckpoint = 'x'\nstart_offset = [0, 0.2]\n", "actors.p.start_offset"),
        (FOLLOWER + "[actors.r]\nkind = 'recorder'\nflush_s = 0\n", "actors.r.flush_s: must be > 0"),
        (FOLLOWER + "[actors.r]\nkind = 'recorder'\nqueue = 0\n", "actors.r.queue: must be >= 1"),
        ("[supervisor]\npoll_s = 0\n" + FOLLOWER, "supervisor.poll_s: must be > 0"),
        (FOLLOWER + "max_restarts = -1\n", "actors.follower.max_restarts: must be >= 0"),
        (FOLLOWER + "[actors.s]\nkind = 'scheduler'\nstart_timeout_s = 0\n", "actors.s.start_timeout_s: must be > 0"),
        (FOLLOWER + "[actors.s]\nkind = 'rollouts'\ncount = 0\n", "actors.s: rollouts must be >= 1"),
    ],
)
def test_config_refusals_name_the_file_and_key(tmp_path, text, where):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(err.value).startswith(f"{path}: "), err.value
    assert where in str(err.value), err.value


def test_rates_the_code_honours_are_accepted(tmp_path):
    path = tmp_path / "ok.toml"
    path.write_text(RT_UR + "rate_hz = 500\ncamera_rate_hz = 0\n")
    assert load_config(path).actors["follower"].params.rate_hz == 500
    # One control rate for every backend: the tick structure (10 steps) is built on it.
    path.write_text(RT_UR + "rate_hz = 1000\ncamera_rate_hz = 0\n")
    with pytest.raises(ConfigError, match="actors.follower.rate_hz: the follower runs at 500 Hz"):
        load_config(path)
    path.write_text(FOLLOWER + "camera_rate_hz = 500\n[actors.l]\nkind = 'leader'\nrate_hz = 50\n")
    assert load_config(path).actors["follower"].params.camera_rate_hz == 500


def test_one_offset_format_for_the_cli_and_the_config():
    assert parse_offset("0.03,-0.01") == parse_offset([0.03, -0.01]) == (0.03, -0.01)
    for bad in ("3cm", "0.1,0.2,0.3", [0.0], "nan,0"):
        with pytest.raises(ValueError, match="offset"):
            parse_offset(bad)
    with pytest.raises(ValueError, match="within"):
        parse_offset("0.5,0")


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


def test_the_hold_keeps_a_tool_sliding_on_the_curved_board_where_it_is():
    """The stream cut while the tool wipes down the curved board's slope at 4x: the in-place hold
    (the equilibrium under the whole measured wrench, then the trim against the drift) keeps it
    within 1 mm (50 ms means); the equilibrium alone let the contact creep 4.4 mm, the last target
    carries it on by centimetres."""
    from tools.studies.hold import hold_travel_mm

    in_place = hold_travel_mm("curved-erase", "ideal", 4, 0.5, "in_place")
    target = hold_travel_mm("curved-erase", "ideal", 4, 0.5, "target")
    assert in_place is not None and in_place < 1.0, in_place  # measured 0.52
    assert target > 10.0, target  # measured 17.9


def test_the_hold_trim_is_bounded_a_push_is_yielded_to():
    """A tool pushed away during the hold (a person moving the arm): the trim, proportional and
    integral together, is at most HOLD_TRIM_MAX_M, so the held reference never chases the tool
    further than that."""
    from core.follower import HOLD_TRIM_MAX_M
    from core.sim.plant import arm_for
    from core.sim.playback import SimFollower
    from core.sim.profile import get_profile

    follower = SimFollower(arm_for("flat-erase", (0.0, 0.0), get_profile("ideal")))
    c = follower.controller
    p_eq, r_eq = c.pose.translation.copy(), c.pose.rotation.copy()
    c.gate.retarget(p_eq, r_eq)  # as the hold begins: its equilibrium commanded
    c._hold, c._hold_cmd = (p_eq, r_eq, p_eq + np.array([0.0, 0.05, 0.0]), np.zeros(3)), c.gate.cmd_p  # the tool 50 mm off
    for _ in range(2000):  # 4 s of a tool that does not come back
        c._trim_hold()
    trim = c._hold[3]
    assert np.linalg.norm(trim) == pytest.approx(HOLD_TRIM_MAX_M)
    assert np.linalg.norm(c.gate.cmd_p - p_eq) == pytest.approx(HOLD_TRIM_MAX_M)


def test_a_scene_reset_or_a_move_ends_the_hold():
    """A hold in progress (its trim retargets the gate each step) ends when anything else commands
    the gate: a scene reset elsewhere stays there, a retarget (a move to the start pose) is obeyed."""
    from core.sim.demos import demo_reference
    from core.sim.plant import arm_for
    from core.sim.playback import SimFollower
    from core.sim.profile import get_profile

    follower = SimFollower(arm_for("flat-erase", (0.0, 0.0), get_profile("ideal")))
    c = follower.controller
    ref = demo_reference(follower.arm.scene).downsample(4)
    follower.start_at(ref)
    t0 = c.step_index * c.dt

    def run(ticks: int, stream: int = 0) -> None:
        for k in range(ticks):
            if k < stream:
                pose = ref.pose(k)
                c.offer(pose.translation, pose.rotation, t0 + k * 0.02)
            for _ in range(c.steps_per_tick):
                c.step(c.step_index * c.dt, watchdog=True)

    run(60, stream=50)  # the stream stops: the hold begins and trims
    assert c.gate.stale and c._hold is not None
    held = c.pose.translation.copy()
    far = pin.SE3(c.pose.rotation, held + np.array([0.0, 0.08, 0.04]))
    c.reset_scene(far, 0, c.step_index * c.dt)
    run(25)  # 0.5 s
    assert np.linalg.norm(c.pose.translation - far.translation) < 2e-3  # not driven back to the old hold
    target = c.pose.translation + np.array([0.0, -0.03, 0.0])
    c.gate.retarget(target, c.pose.rotation)  # what a move to the start pose does
    run(25)
    assert np.linalg.norm(c.pose.translation - target) < 3e-3


def test_a_move_to_the_start_pose_settles_where_the_sensors_bias_rests_the_tool():
    """A real arm's scene reset (MoveTo) in a sitting whose sensor reads 3 N wrong: FDCC rests the
    tool K^-1 b off the target, so the move is judged at the compliance equilibrium. It settles (on
    the tool's pose it timed out) with the tool where the bias puts it, not chasing the target."""
    from core.follower import MoveTo
    from core.sim.plant import arm_for
    from core.sim.playback import SimFollower
    from core.sim.profile import get_profile

    profile = get_profile("rig").with_overrides({"seed": 4, "ft.bias_force_std_n": 3.0, "ft.drift_force_std_n_per_min": 0.0})
    follower = SimFollower(arm_for("flat-erase", (0.0, 0.0), profile))
    c = follower.controller
    c.reset_scene(c.pose, 0, 0.0, session=7)
    error = follower.arm.sensor_error()
    assert np.linalg.norm(error[:3]) > 2.0  # the sitting's bias, as drawn
    target = pin.SE3(c.pose.rotation, c.pose.translation + np.array([0.0, 0.03, 0.0]))
    assert MoveTo(c, target, 0.0, c.step_index * c.dt).run(c.step_index * c.dt), "the move to the start pose did not settle"
    force_base = c.to_tcp.base(error, c.pose.rotation)[:3]
    expected = target.translation + force_base / np.asarray(c.fdcc.gains.stiffness[:3])  # x = x_ref + K^-1 F at rest
    off = np.linalg.norm(c.pose.translation - target.translation)
    assert off > 0.004, f"the tool rests {off * 1000:.1f} mm from the target: the bias should show"
    miss = np.linalg.norm(c.pose.translation - expected)
    # within a third of the offset: the torque's error and the 0.2 s settle account for the rest
    assert miss < np.linalg.norm(expected - target.translation) / 3, (off, miss)


def test_a_simulated_scene_reset_leaves_the_tool_at_rest_where_the_sittings_bias_puts_it():
    """Once, a simulated reset set the arm at the pose, out of equilibrium by the sitting's rest
    offset (3 N: about 10 mm): every playback began with FDCC relaxing it, a transient a real arm's
    reset (MoveTo, under FDCC all the way) does not have. Now it settles there first: holding the
    pose, the tool starts where it comes to rest; set there (`settle=False`), it starts the offset away."""
    from core.follower import execute
    from core.refine.sittings import calibration_hold
    from core.sim.plant import arm_for
    from core.sim.playback import SimFollower
    from core.sim.profile import get_profile

    profile = get_profile("rig").with_overrides({"seed": 4, "ft.bias_force_std_n": 3.0, "ft.drift_force_std_n_per_min": 0.0})
    follower = SimFollower(arm_for("flat-erase", (0.0, 0.0), profile))
    c = follower.controller
    pose = pin.SE3(c.pose.rotation, c.pose.translation.copy())
    hold = calibration_hold(pose, 50.0)
    start_mm = {}
    for settle in (True, False):
        before = c.step_index
        c.reset_scene(pose, 0, 0.0, session=7, settle=settle)
        assert c.step_index == before and c.status == "holding"  # the reset's own steps are not the playback's
        p = execute(c, hold, start=False).measured.positions
        rest = p[40:].mean(axis=0)
        offset = np.linalg.norm(rest - pose.translation)
        assert offset > 0.005, f"the sitting's bias rests the tool {offset * 1000:.1f} mm off"
        start_mm[settle] = np.linalg.norm(p[0] - rest) / offset
    assert start_mm[True] < 0.2 and start_mm[False] > 0.6, start_mm


def test_a_reset_with_a_sensor_too_noisy_for_the_settle_rule_still_ends():
    """Once, a sensor of 3 N a sample kept the equilibrium from holding still for the settle's rule,
    the simulated reset raised a timeout, and a sweep's rig failed: it is held the move's whole time
    allowance, then ends near the pose."""
    from core.sim.plant import arm_for
    from core.sim.playback import SimFollower
    from core.sim.profile import get_profile

    profile = get_profile("rig").with_overrides({"ft.noise_force_std_n": 3.0})
    c = SimFollower(arm_for("peg-in-hole", (0.0, 0.0), profile)).controller
    pose = pin.SE3(c.pose.rotation, c.pose.translation.copy())
    before = c.step_index
    c.reset_scene(pose, 0, 0.0, session=1)
    assert c.step_index == before and c.status == "holding"
    assert np.linalg.norm(c.pose.translation - pose.translation) < 0.015
