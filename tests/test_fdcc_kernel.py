"""The compiled FDCC kernel against the pinocchio reference: whole cycles, log3, H, the FZI options."""

import numpy as np
import pinocchio as pin
import pytest

from core import fdcc_kernel
from core.fdcc import Fdcc, FdccGains
from core.robot import HOME_Q
from core.sim.scenes import build_scene

TOL = 1e-9
ANISOTROPIC = (600.0, 300.0, 200.0, 100.0, 50.0, 80.0)


@pytest.fixture(scope="module")
def tcp_offset() -> pin.SE3:
    return build_scene("peg-in-hole").tcp_offset


def run_both(tcp_offset, gains, cycles=300, far=False, lag=0.4, q0=HOME_Q):
    """Both backends on one moving reference and wrench, the arm lagging its commands (each
    backend its own lagging arm). Returns the largest difference in q, v and the measured pose."""
    fast = Fdcc(tcp_offset, gains=gains)
    slow = Fdcc(tcp_offset, gains=gains, backend="pinocchio")
    start = slow.tcp_pose(HOME_Q)
    q_arm = {fast: np.array(q0, float), slow: np.array(q0, float)}
    for f in (fast, slow):
        f.reset(q_arm[f])
    worst = 0.0
    for k in range(cycles):
        s = k / 50.0
        p_ref = start.translation + np.array([0.06 * np.sin(s), 0.05 * (np.cos(0.7 * s) - 1.0), 0.03 * np.sin(1.3 * s)])
        r_ref = pin.exp3(np.array([0.25 * np.sin(0.8 * s), 0.15 * np.sin(s), 0.1])) @ start.rotation
        if far and k < 120:  # beyond both clamps: 1.5 m away, 2.5 rad turned
            p_ref = start.translation + np.array([1.2, -0.9, 0.0])
            r_ref = pin.exp3(np.array([0.0, 0.0, 2.5])) @ start.rotation
        wrench = np.array([3.0 * np.sin(s), -2.0, 1.5 * np.cos(s), 0.2, -0.1 * np.sin(2 * s), 0.15])
        for f in (fast, slow):
            cmd = f.step(q_arm[f], p_ref, r_ref, wrench)
            q_arm[f] = q_arm[f] + lag * (cmd - q_arm[f])  # a position servo that lags
        worst = max(
            worst,
            np.abs(fast.state.q - slow.state.q).max(),
            np.abs(fast.state.v - slow.state.v).max(),
            np.abs(fast.state.prev_net_wrench - slow.state.prev_net_wrench).max() * 1e-3,  # N, Nm: to 1e-6
            np.abs(fast.measured_pose - slow.measured_pose).max(),
        )
    return worst


@pytest.mark.parametrize("iterations", [1, 10])
@pytest.mark.parametrize("first_pose", ["measured", "commanded"])
@pytest.mark.parametrize("ee_mass_at", ["tcp", "flange"])
@pytest.mark.parametrize("stiffness", [FdccGains().stiffness, ANISOTROPIC], ids=["isotropic", "anisotropic"])
def test_compiled_matches_pinocchio(tcp_offset, iterations, first_pose, ee_mass_at, stiffness):
    gains = FdccGains(iterations=iterations, first_pose=first_pose, ee_mass_at=ee_mass_at, stiffness=stiffness)
    assert run_both(tcp_offset, gains) <= TOL


@pytest.mark.parametrize("first_pose", ["measured", "commanded"])
@pytest.mark.parametrize("stiffness", [FdccGains().stiffness, ANISOTROPIC], ids=["isotropic", "anisotropic"])
def test_compiled_matches_pinocchio_when_the_error_clamp_triggers(tcp_offset, first_pose, stiffness):
    gains = FdccGains(iterations=10, first_pose=first_pose, stiffness=stiffness)
    start = Fdcc(tcp_offset, gains=gains).tcp_pose(HOME_Q)
    assert np.linalg.norm(np.array([1.2, -0.9, 0.0])) > gains.max_distance  # the far target is clamped
    assert np.linalg.norm(pin.log3(pin.exp3(np.array([0.0, 0.0, 2.5])) @ start.rotation @ start.rotation.T)) > gains.max_angle
    assert run_both(tcp_offset, gains, far=True) <= TOL


def test_compiled_matches_pinocchio_at_the_joint_limit(tcp_offset):
    """Start past the elbow's +-pi limit: the clip acts in both, the same way."""
    q0 = HOME_Q.copy()
    q0[2] = 3.2
    gains = FdccGains(iterations=10)
    assert run_both(tcp_offset, gains, cycles=50, q0=q0) <= TOL
    fdcc = Fdcc(tcp_offset, gains=gains)
    fdcc.reset(q0)
    pose = fdcc.tcp_pose(q0)
    assert fdcc.step(q0, pose.translation, pose.rotation, np.zeros(6))[2] == fdcc.upper[2]


def test_commanded_first_pose_differs_when_the_arm_lags_and_not_when_it_tracks(tcp_offset):
    def commands(first_pose, lag):
        fdcc = Fdcc(tcp_offset, gains=FdccGains(iterations=10, first_pose=first_pose))
        start = fdcc.tcp_pose(HOME_Q)
        q = HOME_Q.copy()
        fdcc.reset(q)
        out = []
        for k in range(200):
            p_ref = start.translation + np.array([0.05 * np.sin(k / 40.0), 0.0, 0.02 * k / 200.0])
            cmd = fdcc.step(q, p_ref, start.rotation, np.zeros(6))
            q = q + lag * (cmd - q)
            out.append(cmd)
        return np.array(out)

    lagging = np.abs(commands("commanded", 0.3) - commands("measured", 0.3)).max()
    assert lagging > 1e-4  # rad: measurable
    # An arm that reaches each command before the next cycle: FK(previous command) = FK(q_meas).
    tracking = np.abs(commands("commanded", 1.0) - commands("measured", 1.0)).max()
    assert tracking < 1e-12


def test_commanded_first_pose_starts_from_the_reset_q(tcp_offset):
    """After reset(q_a) the first cycle's error is taken at q_a, whatever q_meas is."""
    q_a = HOME_Q.copy()
    q_b = HOME_Q + np.array([0.05, -0.03, 0.02, 0.0, 0.04, 0.0])
    pose_a = Fdcc(tcp_offset).tcp_pose(q_a)
    for backend in ("compiled", "pinocchio"):
        fdcc = Fdcc(tcp_offset, gains=FdccGains(first_pose="commanded"), backend=backend)
        fdcc.reset(q_a)
        fdcc.step(q_b, pose_a.translation, pose_a.rotation, np.zeros(6))
        # The reference is the pose at q_a: zero error, no net wrench, no motion from q_b.
        assert np.abs(fdcc.state.prev_net_wrench).max() < 1e-9
        assert np.abs(fdcc.state.q - q_b).max() < 1e-12
        assert np.abs(fdcc.measured_pose - fdcc.tcp_pose(q_b).homogeneous).max() < 1e-12  # still q_meas


def _rotations_near_0_generic_and_pi():
    rng = np.random.default_rng(3)
    axes = [np.array(a, float) for a in ((1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0), (1, -2, 3), (-1, -1, -1))]
    axes += list(rng.standard_normal((6, 3)))
    angles = [0.0, 1e-12, 1e-8, 5e-6, 7e-6, 1e-4, 0.3, 1.0, 2.0, 3.0]  # 6.06e-6 is pinocchio's Taylor bound
    angles += [np.pi - 1e-2, np.pi - 1e-4, np.pi - 1e-5, np.pi - 1e-7, np.pi - 1e-10, np.pi]  # both sides of the near-pi switch
    for axis in axes:
        for angle in angles:
            yield pin.exp3(angle * axis / np.linalg.norm(axis))
    for r in rng.standard_normal((20, 3)):
        yield pin.exp3(r)
    for diag in ((1, 1, 1), (1, -1, -1), (-1, 1, -1), (-1, -1, 1)):  # exact identity and half turns
        yield np.diag(np.array(diag, float))
    skewed = pin.exp3(np.array([0.4, -0.2, 0.9]))  # slightly off SO(3): pinocchio renormalises first
    skewed[:, 1] *= 1.0 + 1e-7
    skewed[0, 0] += 1e-8
    yield skewed


def test_log3_matches_pinocchio_near_0_generic_and_near_pi():
    for r in _rotations_near_0_generic_and_pi():
        expected = pin.log3(r)
        got = fdcc_kernel.log3(np.ascontiguousarray(r))
        # log3 itself is ill-conditioned just below pi (theta / sin(theta) of an acos): a rounding
        # difference in the trace grows by ~1/sin^2(theta) there (2.6e-12 at pi - 0.01); elsewhere
        # the kernel agrees to a few ulps.
        tol = 1e-14 / max(np.sin(np.linalg.norm(expected)) ** 2, 1e-4)
        assert np.abs(got - expected).max() <= max(tol, 1e-14), (r, got, expected)


@pytest.mark.parametrize("ee_mass_at", ["tcp", "flange"])
@pytest.mark.parametrize("link_mass", [0.1, 1e-3, 1.0])
def test_kernel_inertia_jacobian_and_pose_match_pinocchio(tcp_offset, ee_mass_at, link_mass):
    fdcc = Fdcc(tcp_offset, gains=FdccGains(link_mass=link_mass, ee_mass_at=ee_mass_at))
    model, data = fdcc.model, fdcc.data
    rng = np.random.default_rng(7)
    for q in [HOME_Q, np.zeros(6), *rng.uniform(-3.0, 3.0, (10, 6))]:
        h = pin.crba(model, data, q)
        h = np.triu(h) + np.triu(h, 1).T
        assert np.abs(fdcc_kernel.joint_inertia(fdcc._chain, q) - h).max() < 1e-12 * max(1.0, np.abs(h).max())
        jac = pin.computeFrameJacobian(model, data, q, fdcc.tcp_id, pin.LOCAL_WORLD_ALIGNED)
        pose, kjac = fdcc_kernel.tcp_kinematics(fdcc._chain, q)
        assert np.abs(kjac - jac).max() < 1e-12
        assert np.abs(pose - data.oMf[fdcc.tcp_id].homogeneous).max() < 1e-12


def test_kernel_reads_the_model_it_is_given(tcp_offset):
    """Armature, other inertias: the kernel's H follows the model, not a hard-coded arm."""
    fdcc = Fdcc(tcp_offset, gains=FdccGains(ee_mass_at="flange"))
    model = pin.Model(fdcc.model)
    model.armature[:] = np.linspace(0.0, 0.5, 6)
    model.inertias[3] = pin.Inertia(2.0, np.array([0.1, -0.05, 0.02]), np.diag([0.03, 0.02, 0.01]))
    q = HOME_Q + 0.2
    h = pin.crba(model, model.createData(), q)
    h = np.triu(h) + np.triu(h, 1).T
    assert np.abs(fdcc_kernel.joint_inertia(fdcc_kernel.chain_from_model(model, fdcc.tcp_id), q) - h).max() < 1e-12


def _chain_model(joints, parents=None):
    model = pin.Model()
    for i, joint in enumerate(joints):
        parent = i if parents is None else parents[i]
        placement = pin.SE3(np.eye(3), np.array([0.0, 0.1, 0.2]))
        jid = model.addJoint(parent, joint, placement, f"j{i}")
        model.appendBodyToJoint(jid, pin.Inertia(0.1, np.zeros(3), 1e-3 * np.eye(3)), pin.SE3.Identity())
    model.addFrame(pin.Frame("tip", model.njoints - 1, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    model.gravity = pin.Motion.Zero()
    return model


def test_kernel_refuses_what_it_cannot_represent():
    six_r = [pin.JointModelRZ(), pin.JointModelRY(), pin.JointModelRX()] * 2
    ok = _chain_model(six_r)
    fdcc_kernel.chain_from_model(ok, ok.getFrameId("tip"))  # accepted
    unaligned = _chain_model(six_r[:5] + [pin.JointModelRevoluteUnaligned(np.array([0.0, 0.6, 0.8]))])
    fdcc_kernel.chain_from_model(unaligned, unaligned.getFrameId("tip"))  # any fixed axis is fine
    cases = {
        "prismatic": (_chain_model(six_r[:4] + [pin.JointModelPZ(), pin.JointModelRZ()]), "joint 5 'j4' is JointModelPZ"),
        "five joints": (_chain_model(six_r[:5]), "6 revolute joints, got a model with 5"),
        "branching": (_chain_model(six_r, parents=[0, 1, 2, 3, 3, 5]), "serial chain: joint 5 'j4' hangs on joint 3"),
        "unbounded": (_chain_model(six_r[:5] + [pin.JointModelRUBZ()]), "6 revolute joints"),
    }
    for name, (model, message) in cases.items():
        with pytest.raises(ValueError, match=message):
            fdcc_kernel.chain_from_model(model, model.getFrameId("tip"))
        assert name
    with_gravity = _chain_model(six_r)
    with_gravity.gravity = pin.Motion(np.array([0.0, 0.0, -9.81, 0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="gravity"):
        fdcc_kernel.chain_from_model(with_gravity, with_gravity.getFrameId("tip"))
    early_tip = _chain_model(six_r)
    tip = early_tip.addFrame(pin.Frame("early", 3, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    with pytest.raises(ValueError, match="on the last joint"):
        fdcc_kernel.chain_from_model(early_tip, tip)


def test_options_are_validated_with_the_field_and_value(tcp_offset):
    with pytest.raises(ValueError, match="first_pose .*'stale'"):
        FdccGains(first_pose="stale")
    with pytest.raises(ValueError, match="ee_mass_at .*'tool0'"):
        FdccGains(ee_mass_at="tool0")
    with pytest.raises(ValueError, match="backend .*'kdl'"):
        Fdcc(tcp_offset, backend="kdl")


def test_flange_mass_changes_the_virtual_model(tcp_offset):
    at_tcp = Fdcc(tcp_offset, gains=FdccGains(ee_mass_at="tcp"))
    at_flange = Fdcc(tcp_offset, gains=FdccGains(ee_mass_at="flange"))
    h_tcp = pin.crba(at_tcp.model, at_tcp.data, HOME_Q)
    h_flange = pin.crba(at_flange.model, at_flange.data, HOME_Q)
    assert np.abs(h_tcp - h_flange).max() > 1e-2  # the TCP is 0.12 m past the flange here
