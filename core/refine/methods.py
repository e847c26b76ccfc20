"""The refinement methods: playback, IRLC and I2RLC (paper §III-B/C, Algorithm 1) and the
lead-compensated LIRLC, with their schedules.

Demonstration D = {(o_t, T_ref_t)} at 50 Hz with measured poses T_t. At speed n the desired path is
tau_hat_n = {T_nt} and the first reference tau_hat_n^ref = {T_ref_nt}, t = 1..floor(T/n).

    IRLC  iteration 1 plays tau_hat_n^ref; iteration i >= 2 plays
          U_t = Tbar_ref_t exp(l log(T_t^-1 That_nt))          (SE(3), pinocchio log6 / exp6)
          from iteration i-1's reference Tbar_ref and measured T.
    I2RLC stages n = 2..N, I iterations each; stage n starts from stage n-1's last reference,
          uniformly subsampled to floor(T/n) samples; iterations >= 2 as IRLC.

Everything goes through an `execute(reference, playback) -> Execution` callable, `playback` saying
which playback this is (`Playback`: method, speed, iteration, sitting, replay, sitting time, computed
here with the run's `SessionClock`), so the same code drives the in-process simulator and the
follower over Zenoh.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from core.metrics import dtw, rms_force
from core.refine.bounds import back_off, bounded
from core.refine.sessions import Playback, SessionClock
from core.refine.settings import Bound, LeadConfig, as_speed
from core.refine.update import (
    correction_of,
    irlc_update,
    lead_update,
    measure_lag,
    resample_correction,
    subsample_to,
    with_correction,
)
from core.se3 import PoseTrajectory


class ExecutionLike(Protocol):
    measured: PoseTrajectory
    forces: np.ndarray
    protective_stop: bool


Execute = Callable[[PoseTrajectory, Playback], ExecutionLike]


def _clock(clock: SessionClock | None) -> SessionClock:
    """None: playbacks back to back, no time for the resets between them (a plant whose sensor
    does not drift needs no more); a simulated rig passes its profile's (`ft.reset_duration_s`)."""
    return SessionClock(0.0) if clock is None else clock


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
    desired: PoseTrajectory | None = None  # tau_hat_n, what `measured` was compared with (DTW), for plots
    last_at_speed: bool = False  # lirlc: the stage's last playback (its final at this speed), known when yielded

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


def i2rlc_stages(speeds: list[float]) -> list[int | float]:
    """I2RLC's stages up to the top of `speeds`: the paper's 2, 3, ..., N, plus any fractional speeds asked for."""
    top = max(speeds)
    return sorted({as_speed(n) for n in range(2, int(top) + 1)} | {as_speed(n) for n in speeds})


def _play(
    execute: Execute,
    clock: SessionClock,
    method: str,
    speed: float,
    iteration: int,
    update: int,
    reference: PoseTrajectory,
    desired: PoseTrajectory,
) -> Iteration:
    ex = execute(reference, clock.playback(method, speed, iteration, reference))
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
        desired=desired,
    )


def playback(
    execute: Execute, demo: Demonstration, speeds: list[float], clock: SessionClock | None = None
) -> Iterator[Iteration]:
    """Naive downsampled playback: the paper's baseline, one execution per speed."""
    clock = _clock(clock)
    for n in speeds:
        desired, ref = demo.at_speed(n)
        yield _play(execute, clock, "playback", n, 1, 1, ref, desired)


def matched_irlc_iterations(speed: float, iterations_per_stage: int, speeds: list[float] | None = None) -> int:
    """IRLC at speed n gets as many executions as I2RLC spent to finish stage n: I (n - 1) with the
    paper's stages; I times the stages up to n where `speeds` adds fractional ones (`i2rlc_stages`)."""
    return iterations_per_stage * sum(1 for m in i2rlc_stages(list(speeds or []) + [speed]) if m <= speed)


def irlc(
    execute: Execute,
    demo: Demonstration,
    speed: float,
    iterations: int,
    gain: float,
    bound: Bound = None,
    clock: SessionClock | None = None,
) -> Iterator[Iteration]:
    """IRLC at a fixed speed from scratch; stops early at a protective stop. `bound`: a sphere (m, rad)
    around the demonstration's reference, a TaskBound, or None for the paper's unbounded update."""
    clock = _clock(clock)
    desired, first = demo.at_speed(speed)
    ref = first
    for i in range(1, iterations + 1):
        it = _play(execute, clock, "irlc", speed, i, i, ref, desired)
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
    clock: SessionClock | None = None,
) -> Iterator[Iteration]:
    """I2RLC: speeds 2..max_speed (or `stages`), `iterations` each, warm-started stage to stage (Algorithm 1)."""
    clock = _clock(clock)
    ref: PoseTrajectory | None = None
    update = 0
    for n in stages or i2rlc_stages([max_speed]):
        desired, first = demo.at_speed(n)
        ref = first if ref is None else subsample_to(ref, len(desired))
        for i in range(1, iterations + 1):
            update += 1
            it = _play(execute, clock, "i2rlc", n, i, update, ref, desired)
            yield it
            if it.protective_stop:
                return
            if i < iterations:
                ref = bounded(irlc_update(ref, it.measured, desired, gain), first, demo.forces_at_speed(n), bound)
        # Stage n+1 starts from the reference stage n played last (^I tau_bar^ref_n), subsampled.


def lirlc(
    execute: Execute, demo: Demonstration, config: LeadConfig, bound: Bound = None, clock: SessionClock | None = None
) -> Iterator[Iteration]:
    """Lead-compensated incremental refinement over `config.speeds` (see LeadConfig), each stage
    `config.iterations` playbacks or, `config.adaptive`, as many as `replay_stage` says."""
    clock = _clock(clock)
    corrections: list[tuple[int, np.ndarray]] = []  # (speed, correction the stage ended with)
    lag = 0
    update = 0
    budget = config.playbacks
    for stage, n in enumerate(config.speeds):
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
        i = 0
        while True:
            i += 1
            update += 1
            it = _play(execute, clock, "lirlc", n, i, update, ref, desired)
            later = len(config.speeds) - stage - 1
            again = replay_stage(config, it, i, later, budget - update) if config.adaptive else i < config.iterations
            it.last_at_speed = not again
            yield it
            if it.protective_stop:
                return
            if update == 1 and config.lead:
                lag = measure_lag(ref, it.measured, config.max_lag)
            new = lead_update(ref, it.measured, desired, config.gain, lag, config.learn_below_hz)
            if config.force_backoff is not None:
                new = back_off(new, ref, it.forces, config.force_backoff, config.backoff_m_per_n, lag, anchor=first)
            new = bounded(new, first, forces, bound)
            if again:
                ref = new
            else:
                corrections.append((n, correction_of(new if config.carry_update else ref, first)))
                break


def replay_stage(config: LeadConfig, it: Iteration, played_here: int, later_stages: int, budget_left: int) -> bool:
    """The adaptive schedule's rule (LeadConfig): after `it`, the `played_here`-th playback at its
    speed, with `later_stages` stages after it and `budget_left` playbacks left: play this speed again?"""
    reserve = later_stages + 1 if later_stages else 0  # one at each later stage, a second at the top
    if played_here >= config.iterations or budget_left - 1 < reserve:
        return False
    peak = float(np.linalg.norm(it.forces, axis=1).max()) if it.forces is not None and len(it.forces) else 0.0
    if config.force_backoff is not None and peak > config.force_backoff:
        return True  # the back-off has drawn the reference back: try it before going faster
    if later_stages == 0:
        return played_here == 1 or it.dtw_mm > config.accept_mm  # the top: what is left of the budget, while it helps
    return played_here < config.playbacks_per_stage and it.dtw_mm > config.accept_mm
