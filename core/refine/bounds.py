"""How far a refined reference may move from the demonstration's: the sphere (`limit_deviation`), the
task-shaped bound (`TaskBound`, `limit_shaped`), and LIRLC's force back-off (`back_off`). Not in the
paper: guards against an update winding up where the arm cannot follow."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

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


@dataclass(frozen=True)
class TaskBound:
    """How far a refined reference may move from the demonstration's, shaped by the task's contact.

    Where the demonstration touched (its measured force above `contact_n`), the deviation along the
    contact normal (the force's direction) is held within `normal_m` either way: that is what presses
    the board, the peg and the arm. FDCC turns reference depth into force at about 0.3 N/mm on this
    rig (measured on the demonstrations: median force / reference depth in contact, flat-erase 0.29,
    peg 0.31), so the default 20 mm adds at most ~6 N to the contact force, an eighth of the 50 N
    protective stop. Along the surface (the path) it may go `tangent_m`: a reference leading the arm
    along the path is what speed needs. In free space it may go `free_m` in any direction, except in
    the `near_s` of playback time before a touch-down and after a lift-off, where it may not go
    deeper than `normal_m` past the demonstration's reference along that contact's normal, so that a
    leading reference cannot ram the surface. Rotations: `max_rad`, as the sphere."""

    normal_m: float = 0.02
    tangent_m: float = 0.06
    free_m: float = 0.06
    max_rad: float = 0.3
    near_s: float = 0.2
    contact_n: float = 3.0

    def __post_init__(self) -> None:
        for name in ("normal_m", "tangent_m", "free_m", "max_rad", "contact_n"):
            if not getattr(self, name) > 0:
                raise ValueError(f"task bound: {name} must be > 0, got {getattr(self, name)}")
        if self.near_s < 0:
            raise ValueError(f"task bound: near_s must be >= 0, got {self.near_s}")


# The shape per task where it is not the board's. A peg in a hole has no "along the surface": the walls
# make every lateral direction a contact normal, so in contact it is held within normal_m every way; and
# inside the hole the demonstration's force is often below contact_n (the peg between the walls), so
# "free space" there is held to the 30 mm sphere's radius: FDCC presses a wall with K_c times the
# deviation (~0.3 N/mm), 9 N at 30 mm. (Measured: with the board's 60 mm, LIRLC's reference led the
# peg 12-18 mm sideways and 51 mm down in the hole at 10x, and tripped the stop on 3 of 3 demonstrations.)
TASK_BOUND_SHAPES: dict[str, dict[str, float]] = {"peg-in-hole": {"tangent_m": 0.02, "free_m": 0.03}}


def task_bound(task: str, **overrides: float) -> TaskBound:
    """The task-shaped bound of `task`: TaskBound's defaults (the board's), with the task's own shape
    (TASK_BOUND_SHAPES) and then `overrides` (e.g. normal_m) on top."""
    return TaskBound(**{**TASK_BOUND_SHAPES.get(task, {}), **overrides})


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
    pos = anchor.positions + d
    rot = limit_deviation(reference, anchor, np.inf, bound.max_rad).rotations
    return PoseTrajectory(pos, rot, reference.rate_hz)


Bound = tuple[float, float] | TaskBound | None


def back_off(
    updated: PoseTrajectory,
    played: PoseTrajectory,
    forces: np.ndarray,
    limit_n: float,
    m_per_n: float,
    lag: int = 0,
    contact_n: float = 1.0,
) -> PoseTrajectory:
    """`updated` (the reference after `played`'s update) drawn back where its next playback would press
    harder than `limit_n`. Under FDCC the force along a contact is about 1/`m_per_n` (K_c) times the
    reference's depth, so at sample t the next force is predicted as |F| + K_c times how much deeper
    along F the update went, F the force measured `lag` samples ahead (what the reference at t caused;
    the largest of the next `lag` + 1, so the whole rise is covered); past the limit, the reference
    moves back along F (the environment's push on the tool, away from the surface) by the excess
    over K_c. Samples without contact (|F| <= `contact_n`) are left as they are."""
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
            pos[t] += (predicted - limit_n) * m_per_n * push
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
