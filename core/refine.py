"""Refinement of accelerated demonstrations: playback, IRLC and I2RLC (paper §III-B/C, Algorithm 1).

Demonstration D = {(o_t, T_ref_t)} at 50 Hz with measured poses T_t. At speed n the desired path is
tau_hat_n = {T_nt} and the first reference tau_hat_n^ref = {T_ref_nt}, t = 1..floor(T/n).

    IRLC  iteration 1 plays tau_hat_n^ref; iteration i >= 2 plays
          U_t = Tbar_ref_t exp(l log(T_t^-1 That_nt))          (SE(3), pinocchio log6 / exp6)
          from iteration i-1's reference Tbar_ref and measured T.
    I2RLC stages n = 2..N, I iterations each; stage n starts from stage n-1's last reference,
          uniformly subsampled to floor(T/n) samples; iterations >= 2 as IRLC.

Everything goes through an `execute(reference) -> Execution` callable, so the same code drives the
in-process simulator and the follower over Zenoh.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Protocol

import numpy as np
import pinocchio as pin

from core.metrics import dtw, rms_force
from core.se3 import PoseTrajectory


class ExecutionLike(Protocol):
    measured: PoseTrajectory
    forces: np.ndarray
    protective_stop: bool


Execute = Callable[[PoseTrajectory], ExecutionLike]


def irlc_update(reference: PoseTrajectory, measured: PoseTrajectory, desired: PoseTrajectory, gain: float) -> PoseTrajectory:
    """U_t = Tref_t exp(l log(T_t^-1 That_t)) for every t (all three of one length): the paper's update,
    `lead_update` with no lead."""
    if not 0.0 < gain <= 1.0:
        raise ValueError(f"learning gain must be in (0, 1], got {gain}")
    return lead_update(reference, measured, desired, gain, 0)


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


def subsample_to(traj: PoseTrajectory, length: int) -> PoseTrajectory:
    """Uniform subsampling to `length` samples (the I2RLC warm start), keeping the first and last."""
    if length < 1 or length > len(traj):
        raise ValueError(f"cannot subsample {len(traj)} samples to {length}")
    idx = np.round(np.linspace(0, len(traj) - 1, length)).astype(int)
    return PoseTrajectory(traj.positions[idx], traj.rotations[idx], traj.rate_hz)


def measure_lag(reference: PoseTrajectory, measured: PoseTrajectory, max_lag: int = 25) -> int:
    """The samples by which `measured` trails `reference`: the shift L that best aligns the measured
    velocity at t + L with the reference's at t (normalised correlation of the 3-D velocities over
    the whole playback). The servo, the controller and FDCC's compliance delay the arm by a roughly
    fixed time, so in samples of the 50 Hz playback the lag is the same at every speed."""
    vr = np.diff(reference.positions, axis=0)
    vm = np.diff(measured.positions, axis=0)
    n = min(len(vr), len(vm))
    best, best_score = 0, -np.inf
    for lag in range(0, min(max_lag, n - 2) + 1):
        a, b = vr[: n - lag], vm[lag:n]
        denom = float(np.linalg.norm(a) * np.linalg.norm(b))
        score = float(np.sum(a * b)) / denom if denom > 0 else -np.inf
        if score > best_score:
            best, best_score = lag, score
    return best


def lead_update(
    reference: PoseTrajectory, measured: PoseTrajectory, desired: PoseTrajectory, gain: float, lag: int
) -> PoseTrajectory:
    """The IRLC update with the error taken `lag` samples ahead: U_t = Tref_t exp(l log(T_{t+L}^-1
    That_{t+L})) (the last sample's error past the end). The arm's error at t + L is what the
    reference at t caused; the paper's update (lag 0) corrects the sample that could not have caused it."""
    if not (len(reference) == len(measured) == len(desired)):
        raise ValueError(
            f"IRLC update needs equal lengths, got reference {len(reference)}, measured {len(measured)}, desired {len(desired)}"
        )
    if gain <= 0.0:
        raise ValueError(f"learning gain must be > 0, got {gain}")
    if lag < 0:
        raise ValueError(f"lag must be >= 0 samples, got {lag}")
    n = len(reference)
    ahead = np.minimum(np.arange(n) + lag, n - 1)
    pos = np.empty_like(reference.positions)
    rot = np.empty_like(reference.rotations)
    for t in range(n):
        k = int(ahead[t])
        err = pin.log6(measured.pose(k).actInv(desired.pose(k)))
        u = reference.pose(t) * pin.exp6(gain * err.vector)
        pos[t], rot[t] = u.translation, u.rotation
    return PoseTrajectory(pos, rot, reference.rate_hz)


def correction_of(reference: PoseTrajectory, anchor: PoseTrajectory) -> np.ndarray:
    """(T, 6): log6(anchor_t^-1 reference_t), what refinement added to the demonstration's reference."""
    return np.array([pin.log6(anchor.pose(t).actInv(reference.pose(t))).vector for t in range(len(anchor))])


def with_correction(anchor: PoseTrajectory, correction: np.ndarray) -> PoseTrajectory:
    """anchor_t exp6(correction_t): the inverse of `correction_of`."""
    poses = [anchor.pose(t) * pin.exp6(correction[t]) for t in range(len(anchor))]
    return PoseTrajectory(np.array([q.translation for q in poses]), np.array([q.rotation for q in poses]), anchor.rate_hz)


def resample_correction(correction: np.ndarray, length: int) -> np.ndarray:
    """A correction over a playback's normalised time [0, 1], linearly interpolated to `length` samples."""
    src = np.linspace(0.0, 1.0, len(correction))
    dst = np.linspace(0.0, 1.0, length)
    return np.stack([np.interp(dst, src, correction[:, j]) for j in range(correction.shape[1])], axis=1)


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


# Sensor sessions (core/sim/env.py): one sitting between F/T zeroings each. The demonstration is
# recorded in one, the playback sweep runs in one, each IRLC run (one speed, from scratch) in one,
# the I2RLC run (all its stages, back to back) in one, rollouts in one. The simulated sensor draws
# its bias and drift per session, so what the demonstration's sensor got wrong differs from what a
# refinement's does, and a refinement can learn its own session's error but not the demonstration's.
DEMO_SESSION = 0


class SessionClock:
    """The time since each session's zeroing at the start of each of its playbacks: the playbacks
    before it in the session (their durations) and a reset between each two. Kept by the producer
    and sent with each scene reset, so the sensor's drift of a run is a fact of the run, not of
    the follower process that plays it (a restart, a replay from a checkpoint give the same)."""

    def __init__(self, reset_duration_s: float) -> None:
        self.reset_duration_s = reset_duration_s
        self._elapsed: dict[int, float] = {}
        self._played: dict[tuple[int, str], float] = {}

    def start(self, session: int, duration_s: float, reference: str = "", replay: int = 0) -> float:
        """A playback of `duration_s` (of the reference with digest `reference`) begins in `session`:
        the session's time at its start. A held-out replay (`replay` > 0) of a reference already
        played in the session is put at that playback's time and does not advance the clock: it
        differs from it in the noise alone, not in how far the sensor has drifted since."""
        if replay and (session, reference) in self._played:
            return self._played[(session, reference)]
        t = self._elapsed.get(session, 0.0)
        self._elapsed[session] = t + duration_s + self.reset_duration_s
        if reference and not replay:
            self._played[(session, reference)] = t
        return t


HELDOUT = ":heldout"  # a label's method suffix: a held-out replay of that method's final reference, same sitting
NEW_SITTING = ":new-sitting"  # the same, in a sitting of its own (the sensor zeroed again: a fresh bias)


def replay_of(method: str, iteration: int) -> int:
    """The noise realisation index of a labelled playback (`PoseTrajectory.noise_run`): held-out
    replays are numbered by their iteration, everything else is replay 0."""
    return int(iteration) if method.endswith((HELDOUT, NEW_SITTING)) else 0


def sensor_session(method: str, speed: int, iteration: int = 0) -> int:
    """The sensor session of a run of `method` at `speed` (see above). A held-out replay continues
    its method's session; a new-sitting replay k has a session of its own."""
    if method.endswith(NEW_SITTING):
        return 9000 + 10 * int(iteration)
    method = method.removesuffix(HELDOUT)
    fixed = {"teleop": DEMO_SESSION, "demo": DEMO_SESSION, "playback": 1, "i2rlc": 2, "lirlc": 4}
    if method in fixed:
        return fixed[method]
    if method == "irlc":  # one sitting per speed
        return 100 + int(speed) if float(speed).is_integer() else 1000 + int(round(100 * float(speed)))
    return 3  # rollouts and anything else: one more sitting


@dataclass
class Iteration:
    method: str
    speed: int
    iteration: int  # 1-based within its speed (I2RLC) or within the IRLC run
    update: int  # 1-based count of executions of this method so far (the learning-curve x axis)
    reference: PoseTrajectory
    measured: PoseTrajectory
    dtw_mm: float
    dtw_total_m: float
    rms_force_n: float
    protective_stop: bool
    forces: np.ndarray | None = None  # (T, 3) contact force per sample, for plots
    outcome: dict | None = None  # the task's result after this execution, if the executor reports it

    def summary(self) -> dict:
        return {
            **(self.outcome or {}),
            "method": self.method,
            "speed": self.speed,
            "iteration": self.iteration,
            "update": self.update,
            "dtw_mm": self.dtw_mm,
            "rms_force_n": self.rms_force_n,
            "protective_stop": self.protective_stop,
        }


@dataclass
class Demonstration:
    """What refinement needs of a demonstration: its reference and its measured 1x path."""

    reference: PoseTrajectory
    measured: PoseTrajectory
    forces: np.ndarray | None = None  # (T, 3) measured contact force, N: where it touched (TaskBound)

    def at_speed(self, n: float) -> tuple[PoseTrajectory, PoseTrajectory]:
        """(tau_hat_n, tau_hat_n^ref); a fractional n resamples on SE(3) (`PoseTrajectory.at_speed`)."""
        return self.measured.at_speed(n), self.reference.at_speed(n)

    def forces_at_speed(self, n: float) -> np.ndarray | None:
        """The measured forces at the samples `at_speed(n)` takes (the nearest one where it falls between)."""
        if self.forces is None:
            return None
        k = int(len(self.measured) // n)
        idx = np.minimum(np.round(np.arange(1, k + 1) * float(n) - 1.0).astype(int), len(self.forces) - 1)
        return np.asarray(self.forces, float)[idx]


def as_speed(x: float) -> int | float:
    """A speed as results.json keys it: 3 (not 3.0) for an integer, 2.5 for a fractional one."""
    x = float(x)
    return int(x) if x.is_integer() else x


def i2rlc_stages(speeds: list[float]) -> list[int | float]:
    """I2RLC's stages up to the top of `speeds`: the paper's 2, 3, ..., N, plus any fractional speeds asked for."""
    top = max(speeds)
    return sorted({as_speed(n) for n in range(2, int(top) + 1)} | {as_speed(n) for n in speeds})


def _play(
    execute: Execute, method: str, speed: int, iteration: int, update: int, reference: PoseTrajectory, desired: PoseTrajectory
) -> Iteration:
    label = getattr(execute, "label", None)  # lets an executor mark the playback (e.g. as an episode)
    if label is not None:
        label(method, speed, iteration)
    ex = execute(reference)
    result = dtw(ex.measured.positions, desired.positions)
    return Iteration(
        method=method,
        speed=speed,
        iteration=iteration,
        update=update,
        reference=reference,
        measured=ex.measured,
        dtw_mm=round(result.mean * 1000, 4),
        dtw_total_m=result.total,
        rms_force_n=round(rms_force(ex.forces), 4),
        protective_stop=bool(ex.protective_stop),
        forces=np.asarray(ex.forces),
        outcome=getattr(ex, "outcome", None),
    )


def playback(execute: Execute, demo: Demonstration, speeds: list[int]) -> Iterator[Iteration]:
    """Naive downsampled playback: the paper's baseline, one execution per speed."""
    for n in speeds:
        desired, ref = demo.at_speed(n)
        yield _play(execute, "playback", n, 1, 1, ref, desired)


def matched_irlc_iterations(speed: float, iterations_per_stage: int, speeds: list[float] | None = None) -> int:
    """IRLC at speed n gets as many executions as I2RLC spent to finish stage n: I (n - 1) with the
    paper's stages; I times the stages up to n where `speeds` adds fractional ones (`i2rlc_stages`)."""
    return iterations_per_stage * sum(1 for m in i2rlc_stages(list(speeds or []) + [speed]) if m <= speed)


def irlc(
    execute: Execute, demo: Demonstration, speed: float, iterations: int, gain: float, bound: Bound = None
) -> Iterator[Iteration]:
    """IRLC at a fixed speed from scratch; stops early at a protective stop. `bound`: a sphere (m, rad)
    around the demonstration's reference, a TaskBound, or None for the paper's unbounded update."""
    desired, first = demo.at_speed(speed)
    ref = first
    for i in range(1, iterations + 1):
        it = _play(execute, "irlc", speed, i, i, ref, desired)
        yield it
        if it.protective_stop:
            return
        ref = bounded(irlc_update(ref, it.measured, desired, gain), first, demo.forces_at_speed(speed), bound)


def i2rlc(
    execute: Execute,
    demo: Demonstration,
    max_speed: float,
    iterations: int,
    gain: float,
    bound: Bound = None,
    stages: list[float] | None = None,
) -> Iterator[Iteration]:
    """I2RLC: speeds 2..max_speed (or `stages`), `iterations` each, warm-started stage to stage (Algorithm 1)."""
    ref: PoseTrajectory | None = None
    update = 0
    for n in stages or i2rlc_stages([max_speed]):
        desired, first = demo.at_speed(n)
        ref = first if ref is None else subsample_to(ref, len(desired))
        for i in range(1, iterations + 1):
            update += 1
            it = _play(execute, "i2rlc", n, i, update, ref, desired)
            yield it
            if it.protective_stop:
                return
            if i < iterations:
                ref = bounded(irlc_update(ref, it.measured, desired, gain), first, demo.forces_at_speed(n), bound)
        # Stage n+1 starts from the reference stage n played last (^I tau_bar^ref_n), subsampled.


@dataclass(frozen=True)
class LeadConfig:
    """The lead-compensated incremental refinement ("lirlc"; README: *Beyond the paper*). Each part
    can be switched off alone (the ablations): `lead` (the update on the error `lag` samples ahead,
    the lag measured on the first playback; off: the paper's same-sample update), `extrapolate` (a
    stage starts from the last two stages' corrections extrapolated in speed; off: the last stage's
    correction as it is), `carry_update` (the next stage starts from the reference updated after the
    stage's last playback; off: the one played last, as I2RLC does), `gain`, and the coarse `speeds`
    with `iterations` playbacks at each.

    `force_backoff` (off: None): where the next playback would press harder than `force_backoff` N (a
    fraction of the protective stop's limit), predicted from this playback's force and how much deeper
    the update goes, the reference is drawn back along that force (`back_off`): the update backs off
    instead of tripping the stop."""

    speeds: tuple[float, ...] = (2, 4, 7, 10)
    iterations: int = 3
    gain: float = 0.6
    lead: bool = True
    extrapolate: bool = True
    carry_update: bool = True
    max_lag: int = 25
    force_backoff: float | None = 25.0  # N: half the follower's 50 N protective stop
    backoff_m_per_n: float = 1.0 / 300.0  # FDCC's compliance along a contact, 1/K_c (the paper's 300 N/m)

    def __post_init__(self) -> None:
        if not self.speeds or min(self.speeds) <= 1 or sorted(set(self.speeds)) != list(self.speeds):
            raise ValueError(f"lirlc speeds must be increasing numbers > 1, got {list(self.speeds)}")
        if self.iterations < 1:
            raise ValueError(f"lirlc iterations must be >= 1, got {self.iterations}")
        if not self.gain > 0:
            raise ValueError(f"lirlc gain must be > 0, got {self.gain}")
        if self.force_backoff is not None and not self.force_backoff > 0:
            raise ValueError(f"lirlc force_backoff must be > 0 N or None, got {self.force_backoff}")

    @property
    def playbacks(self) -> int:
        return len(self.speeds) * self.iterations

    def up_to(self, top: float, asked: list[float] | tuple[float, ...] = ()) -> LeadConfig:
        """The schedule for a refinement whose top speed is `top`: its stages below `top`, every speed
        `asked` for past the schedule's own end (12x and 15x after 10x), then `top`."""
        below = {as_speed(n) for n in self.speeds if n < top}
        beyond = {as_speed(n) for n in asked if max(self.speeds) < n < top}
        return replace(self, speeds=tuple(sorted(below | beyond)) + (as_speed(top),))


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


def lirlc(execute: Execute, demo: Demonstration, config: LeadConfig, bound: Bound = None) -> Iterator[Iteration]:
    """Lead-compensated incremental refinement over `config.speeds` (see LeadConfig)."""
    corrections: list[tuple[int, np.ndarray]] = []  # (speed, correction the stage ended with)
    lag = 0
    update = 0
    for n in config.speeds:
        desired, first = demo.at_speed(n)
        forces = demo.forces_at_speed(n)
        if not corrections:
            ref = first
        else:
            (s1, c1) = corrections[-1]
            c = resample_correction(c1, len(first))
            if config.extrapolate and len(corrections) >= 2:
                s0, c0 = corrections[-2]
                c = c + (n - s1) / (s1 - s0) * (c - resample_correction(c0, len(first)))
            ref = bounded(with_correction(first, c), first, forces, bound)
        for i in range(1, config.iterations + 1):
            update += 1
            it = _play(execute, "lirlc", n, i, update, ref, desired)
            yield it
            if it.protective_stop:
                return
            if update == 1 and config.lead:
                lag = measure_lag(ref, it.measured, config.max_lag)
            new = lead_update(ref, it.measured, desired, config.gain, lag)
            if config.force_backoff is not None:
                new = back_off(new, ref, it.forces, config.force_backoff, config.backoff_m_per_n, lag)
            new = bounded(new, first, forces, bound)
            if i < config.iterations:
                ref = new
            else:
                corrections.append((n, correction_of(new if config.carry_update else ref, first)))


METHODS = ("playback", "irlc", "i2rlc", "lirlc")


@dataclass
class RefinementConfig:
    speeds: list[int] = field(default_factory=lambda: list(range(2, 11)))
    iterations: int = 3  # I
    gain: float = 0.4  # l
    # Largest deviation of a refined reference from the demonstration's (m, rad); None: unbounded,
    # as in the paper.
    bound: Bound = (0.03, 0.3)
    methods: tuple[str, ...] = ("playback", "irlc", "i2rlc")  # which to run (an IL dataset needs only one)
    lead: LeadConfig = field(default_factory=LeadConfig)  # the lirlc method's schedule and parts
    heldout: int = 3  # K: fresh noise realisations each final reference is replayed under (0: none)

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods:
            raise ValueError(f"methods must be some of {', '.join(METHODS)}, got {list(self.methods)}")
        if self.heldout < 0:
            raise ValueError(f"heldout must be >= 0 replays, got {self.heldout}")
        if not self.speeds or min(self.speeds) <= 1 or sorted(set(self.speeds)) != list(self.speeds):
            raise ValueError(f"speeds must be increasing numbers > 1 (e.g. 2, 2.5, 3), got {self.speeds}")
        self.speeds = [as_speed(n) for n in self.speeds]
        if self.iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {self.iterations}")
        if not 0.0 < self.gain <= 1.0:
            raise ValueError(f"gain must be in (0, 1], got {self.gain}")

    @property
    def lead_schedule(self) -> LeadConfig:
        """lirlc's settings for this refinement: its schedule up to the top of `speeds`."""
        return self.lead.up_to(max(self.speeds), self.speeds)


@dataclass
class RefinementResult:
    """What `compare_methods` gives: `results` (the results.json shape: final-iteration DTW and RMS
    force per speed, outcomes, learning curves, protective stops) and the final iteration of each
    (method, speed), whose references the rollouts and policies use. `write()` is the one way a
    refinement is saved (the CLI and the scheduler both call it)."""

    results: dict
    finals: dict[tuple[str, int], Iteration]

    @property
    def table_md(self) -> str:
        return results_table_md(self.results)

    def write(self, out: str | Path) -> list[Path]:
        """results.json, references.npz (final reference per method and speed), table.md."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        refs = save_references(out / "references.npz", {key: it.reference for key, it in self.finals.items()})
        (out / "results.json").write_text(json.dumps(self.results, indent=1))
        (out / "table.md").write_text(self.table_md)
        return [out / "results.json", refs, out / "table.md"]


def compare_methods(
    execute: Execute,
    demo: Demonstration,
    config: RefinementConfig,
    task: str,
    progress: Callable[[Iteration], None] | None = None,
) -> RefinementResult:
    """Playback, IRLC (matched budget, from scratch at each speed), I2RLC and lirlc over
    `config.speeds` (lirlc over its own `config.lead.speeds`); then every method's final reference
    at every speed replayed under `config.heldout` fresh noise realisations in its own sitting, and
    at the top speed as often in new sittings (the sensor zeroed again)."""
    speeds = config.speeds
    finals: dict[tuple[str, int], Iteration] = {}

    def report(it: Iteration) -> None:
        if not it.method.endswith((HELDOUT, NEW_SITTING)):
            finals[(it.method, it.speed)] = it  # the last one seen per method and speed is the final
        if progress is not None:
            progress(it)

    def new_entry() -> dict:
        return {"dtw_mm": {}, "rms_force_n": {}, "curve_dtw_mm": {}, "protective_stops": [], "playbacks": 0}

    methods: dict[str, dict] = {"playback": {"dtw_mm": {}, "rms_force_n": {}, "playbacks": 0}}
    methods |= {m: new_entry() for m in ("irlc", "i2rlc")}
    if "lirlc" in config.methods:  # (results.json of the paper's three methods keeps its shape)
        methods["lirlc"] = new_entry()

    def outcome(method: str, it: Iteration) -> None:
        for key, value in (it.outcome or {}).items():
            methods[method].setdefault(key, {})[str(it.speed)] = value

    def every_playback(method: str, it: Iteration) -> None:
        """What must hold at every playback, not only the finals: the largest force, and where a peg
        was not inserted (`not_inserted`: [{speed, iteration}], empty when every one was)."""
        m = methods[method]
        peak = float(np.linalg.norm(it.forces, axis=1).max()) if it.forces is not None and len(it.forces) else 0.0
        m["max_peak_force_n"] = round(max(m.get("max_peak_force_n", 0.0), peak), 3)
        if it.outcome is not None and "inserted" in it.outcome:
            m.setdefault("not_inserted", [])
            if not it.outcome["inserted"]:
                m["not_inserted"].append({"speed": it.speed, "iteration": it.iteration})

    for it in playback(execute, demo, speeds) if "playback" in config.methods else ():
        report(it)
        methods["playback"]["playbacks"] += 1
        methods["playback"]["dtw_mm"][str(it.speed)] = it.dtw_mm
        methods["playback"]["rms_force_n"][str(it.speed)] = it.rms_force_n
        outcome("playback", it)
    incremental = {
        "i2rlc": (
            lambda: i2rlc(execute, demo, max(speeds), config.iterations, config.gain, config.bound, i2rlc_stages(speeds)),
            config.iterations,
        ),
        "lirlc": (lambda: lirlc(execute, demo, config.lead_schedule, config.bound), config.lead.iterations),
    }
    for name, (run, last_iteration) in incremental.items():
        if name not in config.methods:
            continue
        curve: list[float] = []
        m = methods[name]
        for it in run():
            report(it)
            every_playback(name, it)
            m["playbacks"] += 1
            curve.append(it.dtw_mm)
            if it.iteration == last_iteration and (name == "lirlc" or it.speed in speeds):
                m["dtw_mm"][str(it.speed)] = it.dtw_mm
                m["rms_force_n"][str(it.speed)] = it.rms_force_n
                m["curve_dtw_mm"][str(it.speed)] = list(curve)
                outcome(name, it)
            if it.protective_stop:
                m["protective_stops"].append({"speed": it.speed, "iteration": it.iteration, "update": it.update})
        if m["dtw_mm"]:
            top = max(as_speed(float(n)) for n in m["dtw_mm"])
            m["playbacks_to_top_speed"] = finals[(name, top)].update  # executions of the method up to its final at the top
    for n in speeds if "irlc" in config.methods else ():
        last = None
        irlc_curve = []
        for it in irlc(execute, demo, n, matched_irlc_iterations(n, config.iterations, speeds), config.gain, config.bound):
            report(it)
            every_playback("irlc", it)
            methods["irlc"]["playbacks"] += 1
            irlc_curve.append(it.dtw_mm)
            last = it
        m = methods["irlc"]
        if last is not None and last.protective_stop:
            m["protective_stops"].append({"speed": n, "iteration": last.iteration, "update": last.update})
            # As the paper does at its 10x peg run: report the last iteration before the stop.
            valid = irlc_curve[:-1]
            if valid:
                m["dtw_mm"][str(n)] = valid[-1]
        elif last is not None:
            m["dtw_mm"][str(n)] = last.dtw_mm
            m["rms_force_n"][str(n)] = last.rms_force_n
            outcome("irlc", last)
        m["curve_dtw_mm"][str(n)] = irlc_curve
    if "irlc" in config.methods and methods["irlc"]["dtw_mm"]:
        methods["irlc"]["playbacks_to_top_speed"] = matched_irlc_iterations(max(speeds), config.iterations, speeds)
    if "playback" in config.methods:
        methods["playback"]["playbacks_to_top_speed"] = 1
    if config.heldout:
        heldout(execute, demo, finals, methods, config.heldout, report)
    results = {
        "task": task,
        "gain": config.gain,
        "iterations": config.iterations,
        "speeds": speeds,
        "bound": _bound_json(config.bound),
        "lead": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config.lead_schedule).items()},
        "heldout_replays": config.heldout,
        "methods_run": list(config.methods),
        "methods": methods,
    }
    return RefinementResult(results, finals)


def _bound_json(bound: Bound) -> dict | list | None:
    if bound is None:
        return None
    if isinstance(bound, TaskBound):
        return {"shape": "task", **asdict(bound)}
    return list(bound)


def heldout(
    execute: Execute,
    demo: Demonstration,
    finals: dict[tuple[str, int], Iteration],
    methods: dict[str, dict],
    k: int,
    report: Callable[[Iteration], None],
) -> None:
    """Each final reference (not a protective stop's) replayed `k` times with fresh noise in its
    method's sitting: `heldout_dtw_mm` and `heldout_<outcome>` {speed: {mean, sd}}; at each method's
    top speed also `k` times in new sittings: `heldout_new_sitting_dtw_mm`."""
    by_method: dict[str, list[int]] = {}
    for (method, n), it in finals.items():
        if not it.protective_stop:
            by_method.setdefault(method, []).append(n)
    for method, ns in by_method.items():
        m = methods[method]
        plan = [(n, HELDOUT, "heldout") for n in sorted(ns)] + [(max(ns), NEW_SITTING, "heldout_new_sitting")]
        for n, suffix, prefix in plan:
            final = finals[(method, n)]
            desired, _ = demo.at_speed(n)
            runs = [_play(execute, method + suffix, n, r, r, final.reference, desired) for r in range(1, k + 1)]
            for it in runs:
                report(it)
            m.setdefault(f"{prefix}_dtw_mm", {})[str(n)] = _mean_sd([it.dtw_mm for it in runs])
            m.setdefault(f"{prefix}_protective_stops", {})[str(n)] = sum(it.protective_stop for it in runs)
            if suffix == HELDOUT:
                for key in runs[0].outcome or {}:
                    values = [float(it.outcome[key]) for it in runs if it.outcome and key in it.outcome]
                    m.setdefault(f"heldout_{key}", {})[str(n)] = _mean_sd(values)


def _mean_sd(values: list[float]) -> dict:
    a = np.asarray(values, float)
    return {"mean": round(float(a.mean()), 4), "sd": round(float(a.std(ddof=1)) if len(a) > 1 else 0.0, 4)}


LABELS = {"playback": "playback", "irlc": "IRLC", "i2rlc": "I2RLC", "lirlc": "LIRLC"}


def results_table_md(results: dict) -> str:
    """One run's tables: held-out DTW (mean ± sd over fresh noise) first, then the paper's two (DTW of
    the final execution per method and speed, RMS contact force), outcomes, playbacks to the top speed."""
    m = results["methods"]
    ran = [x for x in results.get("methods_run", ["playback", "irlc", "i2rlc"]) if x in m]
    all_speeds = sorted({as_speed(float(n)) for x in ran for n in m[x].get("dtw_mm", {})} | set(results["speeds"]))
    speeds = [n for n in all_speeds if n != 2] or all_speeds  # the paper's tables start at 3x
    head = "| speed | " + " | ".join(f"{n}x" for n in speeds) + " |\n|---|" + "---|" * len(speeds)

    def cells(name: str, values: dict, fmt: str = "{:.3f}") -> str:
        stopped = {str(s["speed"]) for s in m[name].get("protective_stops", [])}
        out = []
        for n in speeds:
            v = values.get(str(n))
            if isinstance(v, dict):
                out.append(f"{fmt.format(v['mean'])} ± {fmt.format(v['sd'])}")
            elif v is not None:
                out.append(fmt.format(v))
            else:
                out.append("stop" if str(n) in stopped else "-")
        return f"| {LABELS.get(name, name)} | " + " | ".join(out) + " |"

    task = results["task"]
    lines: list[str] = []
    k = results.get("heldout_replays", 0)
    if k and any(m[x].get("heldout_dtw_mm") for x in ran):
        lines += [f"## {task}: held-out DTW [mm], final reference replayed under {k} fresh noise realisations (mean ± sd)", ""]
        lines += [head, *(cells(x, m[x].get("heldout_dtw_mm", {})) for x in ran), ""]
    lines += [f"## {task}: DTW on XYZ of the final execution, mean per aligned pair [mm] (lower is better)", "", head]
    lines += [*(cells(x, m[x]["dtw_mm"]) for x in ran), ""]
    lines += [f"## {task}: RMS contact force at the final iteration [N]", "", head]
    lines += [*(cells(x, m[x]["rms_force_n"]) for x in ran if x != "playback"), ""]
    for key, title, fmt in (
        ("erased_fraction", "erased fraction (ink model)", "{:.3f}"),
        ("insertion_depth_mm", "insertion depth [mm]", "{:.1f}"),
    ):
        if not any(key in m[x] for x in ran):
            continue
        held = any(f"heldout_{key}" in m[x] for x in ran)
        lines += [f"## {task}: {title} {'held out (mean ± sd)' if held else 'after the final iteration'}", "", head]
        lines += [*(cells(x, m[x].get(f"heldout_{key}" if held else key, {}), fmt) for x in ran), ""]
    to_top = [f"{LABELS.get(x, x)} {m[x]['playbacks_to_top_speed']}" for x in ran if "playbacks_to_top_speed" in m[x]]
    if to_top:
        lines.append("Playbacks to the top speed: " + ", ".join(to_top) + ".")
    stops = [
        f"{LABELS.get(name, name)} at {s['speed']}x, iteration {s['iteration']}"
        for name in ran
        for s in m[name].get("protective_stops", [])
    ]
    lines.append("Protective stops: " + (", ".join(stops) if stops else "none") + ".")
    paper = [x for x in ran if x in ("irlc", "i2rlc")]
    if paper:
        lines.append(
            f"{', '.join(LABELS[x] for x in paper)}: I = {results['iterations']} iterations per speed, gain l ="
            f" {results['gain']}; IRLC gets I(n-1) iterations at speed n."
        )
    lead = results.get("lead")
    if "lirlc" in ran and lead:
        stages = ", ".join(f"{n:g}" for n in lead["speeds"])
        lines.append(f"LIRLC: stages {stages}x, {lead['iterations']} iterations each, gain {lead['gain']}.")
    return "\n".join(lines) + "\n"


class CheckpointedExecute:
    """Wraps an `execute` so that every execution is saved (atomically) to an .npz file as it
    completes; a restarted run replays the saved executions instead of running them again, so it
    resumes where it stopped with the same results. An execution is keyed by its reference and its
    sensor session (the same reference in another session is another run: another sensor bias).
    `on_label` receives core.refine's label of each playback (method, speed, iteration)."""

    def __init__(
        self,
        execute: Execute,
        path: str | Path,
        on_label: Callable[[str, int, int], None] | None = None,
        reset_duration_s: float = 5.0,
    ) -> None:
        self.execute = execute
        self.on_label = on_label
        self.session: int | None = None  # of the next playback, from its label
        self.replay = 0  # its noise realisation (replay_of)
        self.session_time_s = 0.0  # of the playback being executed (replayed ones advance it too)
        self.clock = SessionClock(reset_duration_s)
        self.path = Path(path)
        self.cache: dict[str, dict[str, np.ndarray]] = {}
        self.replayed = 0
        if self.path.exists():
            with np.load(self.path) as data:
                for name in data.files:
                    key, _, part = name.partition(".")
                    self.cache.setdefault(key, {})[part] = data[name]

    def label(self, method: str, speed: int, iteration: int) -> None:
        self.session = sensor_session(method, speed, iteration)
        self.replay = replay_of(method, iteration)
        if self.on_label is not None:
            self.on_label(method, speed, iteration)

    @staticmethod
    def key(reference: PoseTrajectory, session: int | None = None, replay: int = 0) -> str:
        return reference.digest()[:20] + ("" if session is None else f"-s{session}") + (f"-r{replay}" if replay else "")

    def __call__(self, reference: PoseTrajectory) -> ExecutionLike:
        k = self.key(reference, self.session, self.replay)
        self.session_time_s = self.clock.start(self.session or 0, reference.duration_s, reference.digest(), self.replay)
        if k in self.cache:
            self.replayed += 1
            c = self.cache[k]
            outcome = json.loads(bytes(c["o"]).decode()) if "o" in c else None
            return _Replayed(PoseTrajectory(c["p"], c["r"], reference.rate_hz), c["f"], bool(c["stop"]), outcome)
        ex = self.execute(reference)
        self.cache[k] = {
            "p": ex.measured.positions,
            "r": ex.measured.rotations,
            "f": np.asarray(ex.forces),
            "stop": np.array(ex.protective_stop),
            "o": np.frombuffer(json.dumps(getattr(ex, "outcome", None)).encode(), dtype=np.uint8),
        }
        self._save()
        return ex

    def _save(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp.npz")
        np.savez(tmp, **{f"{k}.{part}": v for k, parts in self.cache.items() for part, v in parts.items()})
        os.replace(tmp, self.path)


@dataclass
class _Replayed:
    measured: PoseTrajectory
    forces: np.ndarray
    protective_stop: bool
    outcome: dict | None = None


def save_references(path: str | Path, references: dict[tuple[str, int], PoseTrajectory]) -> Path:
    """The final reference of each (method, speed), so that rollouts and policies can use them."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for (method, speed), ref in references.items():
        arrays[f"{method}.{speed}.p"] = ref.positions
        arrays[f"{method}.{speed}.r"] = ref.rotations
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)
    return path


def load_reference(path: str | Path, method: str, speed: float = 0) -> tuple[PoseTrajectory, int | float]:
    """(reference, speed) of `method` from `save_references`' file; speed 0 = the highest there."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no refined references; run the refinement first (hasten demo / hasten refine)")
    with np.load(path) as data:
        keys = [(n.split(".", 1)[0], n.split(".", 1)[1].rsplit(".", 1)[0]) for n in data.files]  # method.speed.part
        speeds = sorted({as_speed(float(sp)) for m, sp in keys if m == method})
        if not speeds:
            methods = sorted({m for m, _ in keys})
            raise ValueError(f"{path}: no {method!r} reference (methods there: {', '.join(methods)})")
        speed = as_speed(speed) if speed else speeds[-1]
        if speed not in speeds:
            raise ValueError(f"{path}: no {method} reference at {speed}x (speeds there: {speeds})")
        return PoseTrajectory(data[f"{method}.{speed}.p"], data[f"{method}.{speed}.r"]), speed
