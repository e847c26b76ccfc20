"""How far a refined reference may move from the demonstration's: the sphere (`limit_deviation`), the
task-shaped bound (`limit_shaped` of a `TaskBound`: its settings live with the others in
core/refine/settings.py), and LIRLC's force back-off (`back_off`). Not in the paper: guards against
an update winding up where the arm cannot follow."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from core.refine.settings import Bound, TaskBound
from core.se3 import PoseTrajectory


def limit_deviation(reference: PoseTrajectory, anchor: PoseTrajectory, max_m: float, max_rad: float) -> PoseTrajectory:
    """Keep each updated reference pose within `max_m` / `max_rad` of the demonstration's own
    reference at that sample (`anchor`). Not in the paper: a guard against the update winding up
    where the arm cannot follow (pressing into a surface, say), which otherwise grows every
    iteration until the follower's workspace box refuses the reference."""
    pos = reference.positions.copy()
    rot = reference.rotations.copy()
    d = pos - anchor.positions
    dist = np.linalg.norm(d, axis=1)
    over = dist > max_m
    pos[over] = anchor.positions[over] + d[over] * (max_m / dist[over])[:, None]
    for t in range(len(rot)):
        w = pin.log3(rot[t] @ anchor.rotations[t].T)
        angle = float(np.linalg.norm(w))
        if angle > max_rad:
            rot[t] = pin.exp3(w * (max_rad / angle)) @ anchor.rotations[t]
    return PoseTrajectory(pos, rot, reference.rate_hz)


def contact_normals(forces: np.ndarray, contact_n: float, near: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(normals (T, 3), in_contact (T,), near_contact (T,)) from a playback's measured forces: the unit
    force direction where |F| > contact_n; for free samples within `near` samples of a contact one,
    that nearest sample's normal; zero elsewhere."""
    f = np.asarray(forces, float).reshape(-1, 3)
    mag = np.linalg.norm(f, axis=1)
    contact = mag > contact_n
    normals = np.zeros_like(f)
    normals[contact] = f[contact] / mag[contact][:, None]
    near_mask = np.zeros(len(f), bool)
    idx = np.flatnonzero(contact)
    if len(idx) and near > 0:
        for t in np.flatnonzero(~contact):
            j = idx[np.argmin(np.abs(idx - t))]
            if abs(j - t) <= near:
                near_mask[t] = True
                normals[t] = normals[j]
    return normals, contact, near_mask


def limit_shaped(
    reference: PoseTrajectory, anchor: PoseTrajectory, anchor_forces: np.ndarray, bound: TaskBound
) -> PoseTrajectory:
    """`reference` kept within `bound` of `anchor` (the demonstration's reference at this speed), its
    contact read from `anchor_forces` (the demonstration's measured forces at this speed)."""
    near = int(round(bound.near_s * anchor.rate_hz))
    normals, contact, near_mask = contact_normals(anchor_forces, bound.contact_n, near)
    if len(normals) != len(anchor):
        raise ValueError(f"task bound: {len(normals)} force samples for a {len(anchor)}-sample reference")
    pos = reference.positions.copy()
    d = pos - anchor.positions
    dn = np.sum(d * normals, axis=1)
    tangent = d - dn[:, None] * normals
    # contact: the normal part within +-normal_m, the tangential part within tangent_m
    c = contact
    dn_c = np.clip(dn[c], -bound.normal_m, bound.normal_m)
    t_norm = np.linalg.norm(tangent[c], axis=1)
    scale = np.minimum(1.0, bound.tangent_m / np.maximum(t_norm, 1e-12))
    d[c] = dn_c[:, None] * normals[c] + tangent[c] * scale[:, None]
    # near a contact: not deeper than normal_m into the surface
    m = near_mask
    d[m] = np.maximum(dn[m], -bound.normal_m)[:, None] * normals[m] + tangent[m]
    # free space (and near): a sphere of free_m
    f = ~c
    dist = np.linalg.norm(d[f], axis=1)
    d[f] *= np.minimum(1.0, bound.free_m / np.maximum(dist, 1e-12))[:, None]
    if bound.guided_depth_m is not None:  # in the hole: sideways within guided_m, whatever the force
        z = anchor.positions[:, 2]
        guided = z < z.min() + bound.guided_depth_m
        side = np.linalg.norm(d[guided, :2], axis=1)
        d[guided, :2] *= np.minimum(1.0, bound.guided_m / np.maximum(side, 1e-12))[:, None]
    pos = anchor.positions + d
    rot = limit_deviation(reference, anchor, np.inf, bound.max_rad).rotations
    return PoseTrajectory(pos, rot, reference.rate_hz)


def back_off(
    updated: PoseTrajectory,
    played: PoseTrajectory,
    forces: np.ndarray,
    limit_n: float,
    m_per_n: float,
    lag: int = 0,
    contact_n: float = 1.0,
    anchor: PoseTrajectory | None = None,
) -> PoseTrajectory:
    """`updated` (the reference after `played`'s update) drawn back where its next playback would press
    harder than `limit_n`. Under FDCC the force along a contact is about 1/`m_per_n` (K_c) times the
    reference's depth, so at sample t the next force is predicted as |F| + K_c times how much deeper
    along F the update went, F the force measured `lag` samples ahead (what the reference at t caused;
    the largest of the next `lag` + 1, so the whole rise is covered); past the limit, the reference
    moves back along F (the environment's push on the tool, away from the surface) by the excess
    over K_c. Samples without contact (|F| <= `contact_n`) are left as they are.

    `anchor` (the demonstration's reference at this speed): the draw-back at a sample goes no further
    than the anchor along F, undoing what refinement pressed into the contact and never more. A
    force the reference's depth does not explain (a peg rattling between a hole's walls, ~1 mm apart)
    would otherwise move it by the excess over K_c, 43 mm for 38 N, into the opposite wall."""
    forces = np.asarray(forces, float)
    n = len(updated)
    if len(played) != n:
        raise ValueError(f"back_off needs the played and updated references of one length, got {len(played)} and {n}")
    m = min(len(forces), n)  # a stopped playback measured fewer samples
    norms = np.linalg.norm(forces[:m], axis=1)
    pos = updated.positions.copy()
    for t in range(min(n, m)):
        window = slice(min(t + lag, m - 1), min(t + 2 * lag, m - 1) + 1)
        k = window.start + int(np.argmax(norms[window]))
        if norms[k] <= contact_n:
            continue
        push = forces[k] / norms[k]  # unit: away from the surface
        deeper = float(np.dot(played.positions[t] - pos[t], push))  # how much deeper the update went
        predicted = norms[k] + max(deeper, 0.0) / m_per_n
        if predicted > limit_n:
            step = (predicted - limit_n) * m_per_n
            if anchor is not None:
                step = min(step, max(float(np.dot(anchor.positions[t] - pos[t], push)), 0.0))
            pos[t] += step * push
    return PoseTrajectory(pos, updated.rotations.copy(), updated.rate_hz)


def bounded(reference: PoseTrajectory, anchor: PoseTrajectory, forces: np.ndarray | None, bound: Bound) -> PoseTrajectory:
    """`reference` within `bound` of `anchor`: None (unbounded), a sphere (m, rad) or a TaskBound
    (which needs the demonstration's forces at this speed; without them, its free-space sphere)."""
    if bound is None:
        return reference
    if isinstance(bound, TaskBound):
        if forces is None:
            return limit_deviation(reference, anchor, bound.free_m, bound.max_rad)
        return limit_shaped(reference, anchor, forces, bound)
    return limit_deviation(reference, anchor, *bound)
