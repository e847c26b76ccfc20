"""Compiled FDCC inner loop: all `iterations` solver steps of one control cycle in one numba call.

`core.fdcc.Fdcc` with `backend="pinocchio"` is the reference: per iteration it calls
`pin.computeFrameJacobian` and `pin.aba` on FZI's virtual model and glues them with numpy, which
costs ~16 us of Python per iteration. This module does the same arithmetic for a serial chain of
six revolute joints without leaving machine code:

    forward kinematics         oMi = oMparent * placement_i * R(axis_i, q_i)  (pinocchio's order)
    TCP Jacobian               column i = [a_i x (p_tcp - p_i); a_i]   (LOCAL_WORLD_ALIGNED)
    joint-space inertia        H = sum_j J_j^T M_j J_j over the bodies (mass at the body's centre of
                               mass, rotational inertia about it) + armature: the CRBA result
    qdd = H^-1 J^T u           6x6 Cholesky (H is symmetric positive definite: every link has mass)
    pose error                 [p_ref - p, log3(R_ref R^T)], log3 written branch for branch as
                               pinocchio's `log3_impl` (renormalisation, Taylor branch near 0, the
                               largest-diagonal axis branch near pi)

and then the error clamps, the stiffness (isotropic shortcut or rotated), the D term on the net
wrench, explicit Euler with velocity damping and the joint-limit clip, in the order of `Fdcc.step`.

The geometry (joint placements and axes, the TCP frame, the bodies' inertias, armature and joint
limits) is read from the pinocchio model once, by `chain_from_model`, so the kernel follows the
model; anything it cannot represent (not six revolute joints in series, a TCP not on the last
joint, gravity) is refused with a ValueError instead of silently computing something else.

Parameters travel as two flat float64 vectors (`chain_from_model`, `controller_params`) because
every array argument of a numba call costs ~0.1 us to unbox. fastmath is off: the kernel has to
reproduce the reference to rounding, and the tests hold it to 1e-9 over hundreds of cycles.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from numba import njit

N_JOINTS = 6

# `chain` layout (flat float64): per joint a placement (R row-major, p) in its parent, then the TCP
# frame in the last joint; the joint axes in their own frames; per body mass, centre of mass,
# rotational inertia about it (row-major), armature; lower and upper joint limits.
_PLACE = 0
_AXIS = _PLACE + (N_JOINTS + 1) * 12
_BODY = _AXIS + N_JOINTS * 3
_BODY_STRIDE = 14
_LOWER = _BODY + N_JOINTS * _BODY_STRIDE
_UPPER = _LOWER + N_JOINTS
CHAIN_SIZE = _UPPER + N_JOINTS

# `ctrl` layout: stiffness k, p + d, d (both error_scale-folded, d / dt_internal), the 6x6 map of
# the sensor wrench to the compliance frame, then the scalars.
_K = 0
_PD = 6
_D = 12
_WMAP = 18
_DT = _WMAP + 36
_DAMPING = _DT + 1
_DAMPED_DT = _DT + 2
_MAX_DISTANCE = _DT + 3
_MAX_ANGLE = _DT + 4
_CLAMP_SQ = _DT + 5
_ITERATIONS = _DT + 6
_ISOTROPIC = _DT + 7
_COMMANDED = _DT + 8
CTRL_SIZE = _DT + 9

_EPS = float(np.finfo(np.float64).eps)
_PREC = _EPS ** (1.0 / 3.0)  # pinocchio's TaylorSeriesExpansion<double>::precision<2>()
_PI = math.pi
_WORK_SIZE = 321  # fdcc_cycle's scratch


# --------------------------------------------------------------------------------------------------
# Parameter packing (Python, once per controller)


def chain_from_model(model: pin.Model, tcp_frame_id: int) -> np.ndarray:
    """The kernel's view of `model`: a serial chain of 6 revolute joints ending at frame `tcp_frame_id`.

    Raises ValueError for a model the kernel would get wrong: other joint types or counts, a
    branching tree, a TCP frame not on the last joint, or nonzero gravity (the kernel has no
    gravity term; FZI's virtual model has none either)."""
    n = N_JOINTS
    if model.njoints != n + 1 or model.nq != n or model.nv != n:
        raise ValueError(
            f"compiled FDCC kernel needs a serial chain of {n} revolute joints, got a model with "
            f"{model.njoints - 1} joints (nq={model.nq}, nv={model.nv})"
        )
    if np.any(model.gravity.vector != 0.0):
        raise ValueError(f"compiled FDCC kernel has no gravity term, but the model's gravity is {model.gravity.vector}")
    chain = np.zeros(CHAIN_SIZE)
    probe = 0.7  # rad: the joint transform at this angle must be a pure rotation about the axis
    for j in range(1, n + 1):
        jm = model.joints[j]
        name = model.names[j]
        if model.parents[j] != j - 1:
            raise ValueError(f"compiled FDCC kernel needs a serial chain: joint {j} '{name}' hangs on joint {model.parents[j]}")
        if jm.nq != 1 or jm.nv != 1 or jm.idx_q != j - 1 or jm.idx_v != j - 1:
            raise ValueError(f"compiled FDCC kernel needs revolute joints: joint {j} '{name}' is {jm.shortname()}")
        jd = jm.createData()
        q = np.zeros(model.nq)
        q[jm.idx_q] = probe
        jm.calc(jd, q)
        s = np.asarray(jd.S).reshape(6)
        axis = s[3:]
        rot = pin.exp3(probe * axis) if np.linalg.norm(axis) > 0 else np.full((3, 3), np.nan)
        if (
            np.abs(s[:3]).max() > 1e-12
            or abs(np.linalg.norm(axis) - 1.0) > 1e-12
            or np.abs(jd.M.translation).max() > 1e-12
            or np.abs(jd.M.rotation - rot).max() > 1e-12
        ):
            raise ValueError(f"compiled FDCC kernel needs revolute joints: joint {j} '{name}' is {jm.shortname()}")
        _put_placement(chain, j - 1, model.jointPlacements[j])
        chain[_AXIS + 3 * (j - 1) : _AXIS + 3 * j] = axis
        inertia = model.inertias[j]
        b = _BODY + _BODY_STRIDE * (j - 1)
        chain[b] = inertia.mass
        chain[b + 1 : b + 4] = inertia.lever
        chain[b + 4 : b + 13] = np.asarray(inertia.inertia).reshape(9)
        chain[b + 13] = model.armature[jm.idx_v]
    frame = model.frames[tcp_frame_id]
    if frame.parentJoint != n:
        raise ValueError(
            f"compiled FDCC kernel needs the TCP frame '{frame.name}' on the last joint ({n}), it is on joint {frame.parentJoint}"
        )
    _put_placement(chain, n, frame.placement)
    chain[_LOWER : _LOWER + n] = model.lowerPositionLimit
    chain[_UPPER : _UPPER + n] = model.upperPositionLimit
    return chain


def _put_placement(chain: np.ndarray, slot: int, placement: pin.SE3) -> None:
    o = _PLACE + 12 * slot
    chain[o : o + 9] = np.asarray(placement.rotation).reshape(9)
    chain[o + 9 : o + 12] = placement.translation


def controller_params(
    stiffness: np.ndarray,
    p_plus_d: np.ndarray,
    d: np.ndarray,
    wrench_map: np.ndarray,
    dt: float,
    damping: float,
    damped_dt: float,
    max_distance: float,
    max_angle: float,
    clamp_check_sq: float,
    iterations: int,
    isotropic: bool,
    commanded_first_pose: bool,
) -> np.ndarray:
    """The `ctrl` vector; the arguments are `Fdcc`'s precomputed gains, so both backends share them."""
    ctrl = np.zeros(CTRL_SIZE)
    ctrl[_K : _K + 6] = stiffness
    ctrl[_PD : _PD + 6] = p_plus_d
    ctrl[_D : _D + 6] = d
    ctrl[_WMAP : _WMAP + 36] = np.asarray(wrench_map, dtype=float).reshape(36)
    ctrl[_DT] = dt
    ctrl[_DAMPING] = damping
    ctrl[_DAMPED_DT] = damped_dt
    ctrl[_MAX_DISTANCE] = max_distance
    ctrl[_MAX_ANGLE] = max_angle
    ctrl[_CLAMP_SQ] = clamp_check_sq
    ctrl[_ITERATIONS] = iterations
    ctrl[_ISOTROPIC] = 1.0 if isotropic else 0.0
    ctrl[_COMMANDED] = 1.0 if commanded_first_pose else 0.0
    return ctrl


# --------------------------------------------------------------------------------------------------
# log3, as pinocchio's log3_impl (src/spatial/log.hxx), branch for branch


@njit(cache=True)
def _log3_into(r: np.ndarray, out: np.ndarray, o: int) -> None:
    """out[o:o+3] = log3(r). Pinocchio first renormalises r, so near-rotations give the same result."""
    # renormalize_rotation_matrix: c0 = c0/|c0|, c1 = c1/|c1|, c2 = c0 x c1, c0 = c1 x c2
    n0 = math.sqrt(r[0, 0] * r[0, 0] + r[1, 0] * r[1, 0] + r[2, 0] * r[2, 0])
    n1 = math.sqrt(r[0, 1] * r[0, 1] + r[1, 1] * r[1, 1] + r[2, 1] * r[2, 1])
    a0, a1, a2 = r[0, 0] / n0, r[1, 0] / n0, r[2, 0] / n0
    b0, b1, b2 = r[0, 1] / n1, r[1, 1] / n1, r[2, 1] / n1
    c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
    a0, a1, a2 = b1 * c2 - b2 * c1, b2 * c0 - b0 * c2, b0 * c1 - b1 * c0
    # the renormalised matrix has columns (a, b, c)

    tr = a0 + b1 + c2
    cos_value = (tr - 1.0) / 2.0
    if cos_value >= -1.0 + _PREC:
        # Nominal branch: theta / sin(theta) times the antisymmetric part (Taylor near 0).
        acos_expansion = math.sqrt(2.0 * (1.0 - cos_value) + _EPS * _EPS)
        if tr <= 3.0 - _PREC:
            if tr >= -1.0 + _PREC:
                theta = math.acos(cos_value)
            else:
                theta = _PI - acos_expansion
        else:
            theta = acos_expansion
        w0 = 0.5 * (b2 - c1)  # unSkew: (m21 - m12, m02 - m20, m10 - m01) / 2
        w1 = 0.5 * (c0 - a2)
        w2 = 0.5 * (a1 - b0)
        nsq = w0 * w0 + w1 * w1 + w2 * w2
        if theta >= _PREC:
            t = theta / math.sin(theta)
        else:
            t = 1.0 + nsq / 6.0 + nsq * nsq * 3.0 / 40.0
        out[o], out[o + 1], out[o + 2] = t * w0, t * w1, t * w2
        return
    # Near pi: axis from the column of the largest 2 R_kk - tr + 1 (pinocchio's selection rule;
    # it computes all three and picks one, which is the same as computing only that one).
    m = (a0, b0, c0, a1, b1, c1, a2, b2, c2)  # row-major, indexable at run time
    v0 = 2.0 * a0 - tr + 1.0
    v1 = 2.0 * b1 - tr + 1.0
    v2 = 2.0 * c2 - tr + 1.0
    if v0 >= v1:
        i0, val = (0, v0) if v0 >= v2 else (2, v2)
    else:
        i0, val = (1, v1) if v1 >= v2 else (2, v2)
    i1 = (i0 + 1) % 3
    i2 = (i0 + 2) % 3
    s = math.sqrt(val + _EPS + _EPS * _EPS) * (1.0 if m[3 * i2 + i1] >= m[3 * i1 + i2] else -1.0)
    ax = np.empty(3)
    ax[i0] = s / 2.0
    ax[i1] = 1.0 / (2.0 * s) * (m[3 * i1 + i0] + m[3 * i0 + i1])
    ax[i2] = 1.0 / (2.0 * s) * (m[3 * i2 + i0] + m[3 * i0 + i2])
    w = 1.0 / (2.0 * s) * (m[3 * i2 + i1] - m[3 * i1 + i2])
    axis_norm = math.sqrt(ax[0] * ax[0] + ax[1] * ax[1] + ax[2] * ax[2])
    theta = 2.0 * math.atan2(axis_norm, w)
    for k in range(3):
        out[o + k] = theta * (ax[k] / axis_norm)


@njit(cache=True)
def log3(r: np.ndarray) -> np.ndarray:
    """Rotation vector of the 3x3 rotation `r` (pinocchio's `log3`)."""
    out = np.empty(3)
    _log3_into(r, out, 0)
    return out


# --------------------------------------------------------------------------------------------------
# Kinematics and the virtual model's inertia


@njit(cache=True)
def _forward_kinematics(chain: np.ndarray, q: np.ndarray, rot: np.ndarray, pos: np.ndarray, axes: np.ndarray) -> None:
    """Joint frames rot[j], pos[j] (j < 6), the TCP in rot[6], pos[6], world joint axes axes[j].

    Allocation-free (scalars only): at ~0.1 us per array allocation, scratch arrays would cost as
    much as the arithmetic."""
    for j in range(N_JOINTS):
        o = _PLACE + 12 * j
        u0, u1, u2 = chain[_AXIS + 3 * j], chain[_AXIS + 3 * j + 1], chain[_AXIS + 3 * j + 2]
        c, s = math.cos(q[j]), math.sin(q[j])
        k = 1.0 - c
        # Rodrigues: c I + s [u]x + (1 - c) u u^T
        q00, q01, q02 = c + k * u0 * u0, k * u0 * u1 - s * u2, k * u0 * u2 + s * u1
        q10, q11, q12 = k * u1 * u0 + s * u2, c + k * u1 * u1, k * u1 * u2 - s * u0
        q20, q21, q22 = k * u2 * u0 - s * u1, k * u2 * u1 + s * u0, c + k * u2 * u2
        # liMi = placement * joint(q), then oMi = oMparent * liMi, as pinocchio composes them
        p00, p01, p02 = chain[o], chain[o + 1], chain[o + 2]
        p10, p11, p12 = chain[o + 3], chain[o + 4], chain[o + 5]
        p20, p21, p22 = chain[o + 6], chain[o + 7], chain[o + 8]
        l00, l01, l02 = p00 * q00 + p01 * q10 + p02 * q20, p00 * q01 + p01 * q11 + p02 * q21, p00 * q02 + p01 * q12 + p02 * q22
        l10, l11, l12 = p10 * q00 + p11 * q10 + p12 * q20, p10 * q01 + p11 * q11 + p12 * q21, p10 * q02 + p11 * q12 + p12 * q22
        l20, l21, l22 = p20 * q00 + p21 * q10 + p22 * q20, p20 * q01 + p21 * q11 + p22 * q21, p20 * q02 + p21 * q12 + p22 * q22
        t0, t1, t2 = chain[o + 9], chain[o + 10], chain[o + 11]
        if j == 0:  # the parent is the universe
            rot[0, 0, 0], rot[0, 0, 1], rot[0, 0, 2] = l00, l01, l02
            rot[0, 1, 0], rot[0, 1, 1], rot[0, 1, 2] = l10, l11, l12
            rot[0, 2, 0], rot[0, 2, 1], rot[0, 2, 2] = l20, l21, l22
            pos[0, 0], pos[0, 1], pos[0, 2] = t0, t1, t2
        else:
            for a in range(3):
                r0, r1, r2 = rot[j - 1, a, 0], rot[j - 1, a, 1], rot[j - 1, a, 2]
                rot[j, a, 0] = r0 * l00 + r1 * l10 + r2 * l20
                rot[j, a, 1] = r0 * l01 + r1 * l11 + r2 * l21
                rot[j, a, 2] = r0 * l02 + r1 * l12 + r2 * l22
                pos[j, a] = pos[j - 1, a] + (r0 * t0 + r1 * t1 + r2 * t2)
        for a in range(3):
            axes[j, a] = rot[j, a, 0] * u0 + rot[j, a, 1] * u1 + rot[j, a, 2] * u2
    o = _PLACE + 12 * N_JOINTS  # TCP frame in the last joint
    last = N_JOINTS - 1
    for a in range(3):
        r0, r1, r2 = rot[last, a, 0], rot[last, a, 1], rot[last, a, 2]
        pos[N_JOINTS, a] = pos[last, a] + (r0 * chain[o + 9] + r1 * chain[o + 10] + r2 * chain[o + 11])
        for b in range(3):
            rot[N_JOINTS, a, b] = r0 * chain[o + b] + r1 * chain[o + 3 + b] + r2 * chain[o + 6 + b]


@njit(cache=True)
def _tcp_jacobian(pos: np.ndarray, axes: np.ndarray, jac: np.ndarray) -> None:
    """LOCAL_WORLD_ALIGNED Jacobian of the TCP (pos[6]): rows [v; w]."""
    for i in range(N_JOINTS):
        d0 = pos[N_JOINTS, 0] - pos[i, 0]
        d1 = pos[N_JOINTS, 1] - pos[i, 1]
        d2 = pos[N_JOINTS, 2] - pos[i, 2]
        a0, a1, a2 = axes[i, 0], axes[i, 1], axes[i, 2]
        jac[0, i] = a1 * d2 - a2 * d1
        jac[1, i] = a2 * d0 - a0 * d2
        jac[2, i] = a0 * d1 - a1 * d0
        jac[3, i] = a0
        jac[4, i] = a1
        jac[5, i] = a2


@njit(cache=True)
def _joint_inertia(
    chain: np.ndarray, rot: np.ndarray, pos: np.ndarray, axes: np.ndarray, h: np.ndarray, lin: np.ndarray, ia: np.ndarray
) -> None:
    """H = sum over bodies j of m_j Jc_j^T Jc_j + Jw_j^T I_j Jw_j (+ armature): the kinetic energy
    of each body's centre of mass and rotation, i.e. what pinocchio's crba returns.
    Scratch: `lin` (6, 3), velocity of body j's centre of mass per unit rate of joint i <= j;
    `ia` (6, 3), body j's world rotational inertia times axis i."""
    n = N_JOINTS
    for i in range(n):
        for k in range(n):
            h[i, k] = 0.0
    for j in range(n):
        b = _BODY + _BODY_STRIDE * j
        mass = chain[b]
        cw0 = pos[j, 0] + rot[j, 0, 0] * chain[b + 1] + rot[j, 0, 1] * chain[b + 2] + rot[j, 0, 2] * chain[b + 3]
        cw1 = pos[j, 1] + rot[j, 1, 0] * chain[b + 1] + rot[j, 1, 1] * chain[b + 2] + rot[j, 1, 2] * chain[b + 3]
        cw2 = pos[j, 2] + rot[j, 2, 0] * chain[b + 1] + rot[j, 2, 1] * chain[b + 2] + rot[j, 2, 2] * chain[b + 3]
        # I R^T, then I_world = R (I R^T); symmetric, so only the upper triangle is formed
        i00, i01, i02 = chain[b + 4], chain[b + 5], chain[b + 6]
        i10, i11, i12 = chain[b + 7], chain[b + 8], chain[b + 9]
        i20, i21, i22 = chain[b + 10], chain[b + 11], chain[b + 12]
        r00, r01, r02 = rot[j, 0, 0], rot[j, 0, 1], rot[j, 0, 2]
        r10, r11, r12 = rot[j, 1, 0], rot[j, 1, 1], rot[j, 1, 2]
        r20, r21, r22 = rot[j, 2, 0], rot[j, 2, 1], rot[j, 2, 2]
        x00, x01, x02 = i00 * r00 + i01 * r01 + i02 * r02, i00 * r10 + i01 * r11 + i02 * r12, i00 * r20 + i01 * r21 + i02 * r22
        x10, x11, x12 = i10 * r00 + i11 * r01 + i12 * r02, i10 * r10 + i11 * r11 + i12 * r12, i10 * r20 + i11 * r21 + i12 * r22
        x20, x21, x22 = i20 * r00 + i21 * r01 + i22 * r02, i20 * r10 + i21 * r11 + i22 * r12, i20 * r20 + i21 * r21 + i22 * r22
        w00 = r00 * x00 + r01 * x10 + r02 * x20
        w01 = r00 * x01 + r01 * x11 + r02 * x21
        w02 = r00 * x02 + r01 * x12 + r02 * x22
        w11 = r10 * x01 + r11 * x11 + r12 * x21
        w12 = r10 * x02 + r11 * x12 + r12 * x22
        w22 = r20 * x02 + r21 * x12 + r22 * x22
        for i in range(j + 1):
            a0, a1, a2 = axes[i, 0], axes[i, 1], axes[i, 2]
            d0, d1, d2 = cw0 - pos[i, 0], cw1 - pos[i, 1], cw2 - pos[i, 2]
            lin[i, 0] = a1 * d2 - a2 * d1
            lin[i, 1] = a2 * d0 - a0 * d2
            lin[i, 2] = a0 * d1 - a1 * d0
            ia[i, 0] = w00 * a0 + w01 * a1 + w02 * a2
            ia[i, 1] = w01 * a0 + w11 * a1 + w12 * a2
            ia[i, 2] = w02 * a0 + w12 * a1 + w22 * a2
        for i in range(j + 1):
            for k in range(i + 1):
                h[i, k] += mass * (lin[i, 0] * lin[k, 0] + lin[i, 1] * lin[k, 1] + lin[i, 2] * lin[k, 2]) + (
                    axes[i, 0] * ia[k, 0] + axes[i, 1] * ia[k, 1] + axes[i, 2] * ia[k, 2]
                )
    for i in range(n):
        h[i, i] += chain[_BODY + _BODY_STRIDE * i + 13]
        for k in range(i):
            h[k, i] = h[i, k]


@njit(cache=True)
def _solve_spd(h: np.ndarray, rhs: np.ndarray, low: np.ndarray, x: np.ndarray) -> None:
    """x = h^-1 rhs by Cholesky (h symmetric positive definite); `low` is scratch for the factor."""
    n = N_JOINTS
    for j in range(n):
        acc = h[j, j]
        for k in range(j):
            acc -= low[j, k] * low[j, k]
        low[j, j] = math.sqrt(acc)
        for i in range(j + 1, n):
            acc = h[i, j]
            for k in range(j):
                acc -= low[i, k] * low[j, k]
            low[i, j] = acc / low[j, j]
    for i in range(n):  # L y = rhs
        acc = rhs[i]
        for k in range(i):
            acc -= low[i, k] * x[k]
        x[i] = acc / low[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = y
        acc = x[i]
        for k in range(i + 1, n):
            acc -= low[k, i] * x[k]
        x[i] = acc / low[i, i]


@njit(cache=True)
def tcp_kinematics(chain: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Homogeneous TCP pose and its LOCAL_WORLD_ALIGNED Jacobian at q (for tests and callers)."""
    rot = np.empty((N_JOINTS + 1, 3, 3))
    pos = np.empty((N_JOINTS + 1, 3))
    axes = np.empty((N_JOINTS, 3))
    _forward_kinematics(chain, q, rot, pos, axes)
    pose = np.eye(4)
    pose[:3, :3] = rot[N_JOINTS]
    pose[:3, 3] = pos[N_JOINTS]
    jac = np.empty((6, N_JOINTS))
    _tcp_jacobian(pos, axes, jac)
    return pose, jac


@njit(cache=True)
def joint_inertia(chain: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The joint-space inertia H(q) of the chain (pinocchio's crba)."""
    rot = np.empty((N_JOINTS + 1, 3, 3))
    pos = np.empty((N_JOINTS + 1, 3))
    axes = np.empty((N_JOINTS, 3))
    _forward_kinematics(chain, q, rot, pos, axes)
    h = np.empty((N_JOINTS, N_JOINTS))
    _joint_inertia(chain, rot, pos, axes, h, np.empty((N_JOINTS, 3)), np.empty((N_JOINTS, 3)))
    return h


# --------------------------------------------------------------------------------------------------
# One control cycle


@njit(cache=True)
def fdcc_cycle(
    chain: np.ndarray,
    ctrl: np.ndarray,
    q_meas: np.ndarray,
    q_prev: np.ndarray,
    v_in: np.ndarray,
    prev_net_in: np.ndarray,
    has_prev: bool,
    p_ref: np.ndarray,
    r_ref: np.ndarray,
    wrench_s: np.ndarray,
    out: np.ndarray,
    pose: np.ndarray,
) -> None:
    """All solver iterations of one cycle, as `Fdcc.step` with the pinocchio backend.

    In: the measured joints, the previous cycle's command `q_prev` (for the "commanded" first pose),
    the kept virtual velocity, the D term's last net wrench (`has_prev` False: start from the first
    one), the TCP reference, the sensor wrench. Out: `out` = [q command, v, last net wrench] (18),
    `pose` = homogeneous TCP pose at q_meas. The inputs are not modified."""
    n = N_JOINTS
    # One allocation carved into views: ~30 ns per np.empty would add up to ~0.5 us per cycle.
    work = np.empty(_WORK_SIZE)
    rot = work[0:63].reshape((n + 1, 3, 3))
    pos = work[63:84].reshape((n + 1, 3))
    axes = work[84:102].reshape((n, 3))
    jac = work[102:138].reshape((6, n))
    h = work[138:174].reshape((n, n))
    low = work[174:210].reshape((n, n))
    lin = work[210:228].reshape((n, 3))
    ia = work[228:246].reshape((n, 3))
    r_err = work[246:255].reshape((3, 3))
    e_rot = work[255:264].reshape((3, 3))  # rotation and position the pose error is taken from
    e_pos = work[264:267]
    tau = work[267:273]
    qdd = work[273:279]
    q = work[279:285]
    v = work[285:291]
    err = work[291:297]
    net = work[297:303]
    prev = work[303:309]
    wc = work[309:315]
    spring = work[315:321]

    dt = ctrl[_DT]
    damping = ctrl[_DAMPING]
    damped_dt = ctrl[_DAMPED_DT]
    max_distance = ctrl[_MAX_DISTANCE]
    max_angle = ctrl[_MAX_ANGLE]
    iterations = int(ctrl[_ITERATIONS])
    isotropic = ctrl[_ISOTROPIC] != 0.0
    commanded = ctrl[_COMMANDED] != 0.0

    for i in range(n):
        q[i] = q_meas[i]  # position re-sync; the velocity is kept
        v[i] = v_in[i]
    for i in range(6):
        prev[i] = prev_net_in[i]
        acc = 0.0
        for k in range(6):
            acc += ctrl[_WMAP + 6 * i + k] * wrench_s[k]
        wc[i] = acc  # sensor wrench in the compliance frame (static transform)

    if commanded:
        # FZI's first pose error uses the pose cached at the end of the last cycle: FK(q_prev).
        _forward_kinematics(chain, q_prev, rot, pos, axes)
        for a in range(3):
            e_pos[a] = pos[n, a]
            for b in range(3):
                e_rot[a, b] = rot[n, a, b]

    for it in range(iterations):
        _forward_kinematics(chain, q, rot, pos, axes)
        if it == 0:
            for a in range(3):
                pose[a, 3] = pos[n, a]
                pose[3, a] = 0.0
                for b in range(3):
                    pose[a, b] = rot[n, a, b]
            pose[3, 3] = 1.0
        if it > 0 or not commanded:
            for a in range(3):
                e_pos[a] = pos[n, a]
                for b in range(3):
                    e_rot[a, b] = rot[n, a, b]
        # Pose error in base axes: [p_ref - p, log3(R_ref R^T)], each part clamped.
        for a in range(3):
            err[a] = p_ref[a] - e_pos[a]
            for b in range(3):
                r_err[a, b] = r_ref[a, 0] * e_rot[b, 0] + r_ref[a, 1] * e_rot[b, 1] + r_ref[a, 2] * e_rot[b, 2]
        _log3_into(r_err, err, 3)
        sq = 0.0
        for a in range(6):
            sq += err[a] * err[a]
        if sq > ctrl[_CLAMP_SQ]:
            dist = math.sqrt(err[0] * err[0] + err[1] * err[1] + err[2] * err[2])
            if dist > max_distance:
                f = max_distance / dist
                for a in range(3):
                    err[a] *= f
            angle = math.sqrt(err[3] * err[3] + err[4] * err[4] + err[5] * err[5])
            if angle > max_angle:
                f = max_angle / angle
                for a in range(3, 6):
                    err[a] *= f
        # Spring in the compliance frame (the TCP, at the current q) plus the sensed wrench, in base axes.
        if isotropic:
            for blk in range(0, 6, 3):
                for a in range(3):
                    net[blk + a] = ctrl[_K + blk + a] * err[blk + a] + (
                        rot[n, a, 0] * wc[blk] + rot[n, a, 1] * wc[blk + 1] + rot[n, a, 2] * wc[blk + 2]
                    )
        else:
            for blk in range(0, 6, 3):
                for a in range(3):
                    ec = rot[n, 0, a] * err[blk] + rot[n, 1, a] * err[blk + 1] + rot[n, 2, a] * err[blk + 2]
                    spring[blk + a] = ctrl[_K + blk + a] * ec + wc[blk + a]
                for a in range(3):
                    net[blk + a] = rot[n, a, 0] * spring[blk] + rot[n, a, 1] * spring[blk + 1] + rot[n, a, 2] * spring[blk + 2]
        if not has_prev and it == 0:  # (re)start: no derivative kick from a stale zero
            for a in range(6):
                prev[a] = net[a]
        # u = Kp F + Kd (F - F_prev) / dt, then tau = J^T u
        _tcp_jacobian(pos, axes, jac)
        for i in range(n):
            tau[i] = 0.0
        for a in range(6):
            u = ctrl[_PD + a] * net[a] - ctrl[_D + a] * prev[a]
            prev[a] = net[a]
            for i in range(n):
                tau[i] += jac[a, i] * u
        _joint_inertia(chain, rot, pos, axes, h, lin, ia)
        _solve_spd(h, tau, low, qdd)
        for i in range(n):
            qi = q[i] + v[i] * dt  # explicit Euler with the old velocity, as the reference
            v[i] = damping * v[i] + damped_dt * qdd[i]
            q[i] = min(max(qi, chain[_LOWER + i]), chain[_UPPER + i])  # joint limits
    for i in range(n):
        out[i] = q[i]
        out[n + i] = v[i]
    for a in range(6):
        out[2 * n + a] = prev[a]
