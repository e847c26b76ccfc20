"""The lead-compensated refinement (core.refine.lirlc), the task-shaped bound and held-out replays."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_refine import LagPlant, Run, aligned_error_mm, arc_demo

from core.refine import (
    Demonstration,
    Iteration,
    LeadConfig,
    Playback,
    RefinementConfig,
    SessionClock,
    TaskBound,
    back_off,
    compare_methods,
    contact_normals,
    irlc_update,
    lead_update,
    limit_shaped,
    lirlc,
    measure_lag,
    planned_playbacks,
    replay_of,
    results_table_md,
    sensor_session,
    task_bound,
)
from core.se3 import PoseTrajectory


class DelayPlant:
    """The arm follows the reference `delay` samples late (a servo and controller lag)."""

    def __init__(self, delay: int) -> None:
        self.delay = delay
        self.calls = 0

    def __call__(self, ref: PoseTrajectory, playback: Playback | None = None) -> Run:
        self.calls += 1
        idx = np.maximum(np.arange(len(ref)) - self.delay, 0)
        return Run(PoseTrajectory(ref.positions[idx], ref.rotations[idx], ref.rate_hz), np.zeros((len(ref), 3)))


def line(n: int = 200, z: float = 0.1) -> PoseTrajectory:
    x = np.linspace(0.0, 0.2, n)
    return PoseTrajectory(np.stack([x, 0 * x, z + 0 * x], 1), np.repeat(np.eye(3)[None], n, 0))


def test_measure_lag_finds_the_delay_of_the_arm():
    demo = arc_demo(400)
    for delay in (0, 3, 7):
        ref = demo.reference.downsample(2)
        assert measure_lag(ref, DelayPlant(delay)(ref).measured) == delay


def test_lead_update_takes_the_error_ahead_and_is_irlc_at_lag_zero():
    ref = line()
    measured = DelayPlant(4)(ref).measured
    same = lead_update(ref, measured, ref, 0.4, 0)
    assert np.allclose(same.positions, irlc_update(ref, measured, ref, 0.4).positions)
    led = lead_update(ref, measured, ref, 1.0, 4)
    # with the error 4 samples ahead, the reference at t moves by what the arm missed at t + 4
    err = ref.positions[14] - measured.positions[14]
    assert np.allclose(led.positions[10] - ref.positions[10], err)
    with pytest.raises(ValueError, match="lag"):
        lead_update(ref, measured, ref, 0.4, -1)


def test_the_update_learns_below_its_cutoff_and_delays_nothing():
    """A 1 Hz error (the arm lagging the path) is learned as it is; a 6 Hz one (a peg rattling between
    the hole's walls) cut to under a fifth; the filter is zero-phase, so the 1 Hz correction is not
    shifted in time."""
    from core.refine.update import low_pass

    t = np.arange(400) / 50.0
    slow, rattle = 0.002 * np.sin(2 * np.pi * 1.0 * t), 0.0015 * np.sin(2 * np.pi * 6.0 * t)
    inner = slice(50, 350)  # away from the ends' padding
    kept = low_pass(np.stack([slow + rattle], 1), 5.0, 50.0)[:, 0]
    assert np.max(np.abs(kept - slow)[inner]) < 0.2 * 0.0015  # the rattle cut, the 1 Hz kept in phase
    ref = line(400)
    measured = PoseTrajectory(ref.positions - np.stack([0 * t, slow + rattle, 0 * t], 1), ref.rotations)
    learned = lead_update(ref, measured, ref, 1.0, 0, learn_below_hz=5.0).positions - ref.positions
    assert np.max(np.abs(learned[inner, 1] - slow[inner])) < 0.3e-3
    assert np.max(np.abs((lead_update(ref, measured, ref, 1.0, 0).positions - ref.positions)[inner, 1] - slow[inner])) > 1e-3
    with pytest.raises(ValueError, match="cutoff"):
        low_pass(np.zeros((10, 1)), 30.0, 50.0)  # above Nyquist
    with pytest.raises(ValueError, match="learn_below_hz"):
        LeadConfig(learn_below_hz=0.0)


def test_on_a_delayed_arm_the_lead_update_converges_where_the_same_sample_one_does_not():
    desired = line(300)
    plant = DelayPlant(5)
    ref_lead, ref_same = desired, desired
    for _ in range(8):
        ref_lead = lead_update(ref_lead, plant(ref_lead).measured, desired, 0.6, 5)
        ref_same = lead_update(ref_same, plant(ref_same).measured, desired, 0.6, 0)

    def rms_mm(ref: PoseTrajectory) -> float:
        e = plant(ref).measured.positions - desired.positions
        return float(np.sqrt((e**2).sum(1).mean())) * 1000

    assert rms_mm(ref_lead) < 0.1 * rms_mm(desired)
    assert rms_mm(ref_lead) < 0.5 * rms_mm(ref_same)


def test_task_bound_clips_pressing_into_the_surface_but_not_leading_along_the_path():
    anchor = line(100)
    forces = np.zeros((100, 3))
    forces[40:80, 2] = 5.0  # touching a board below from 40 to 80: the force on the tool points up (+z)
    bound = TaskBound(normal_m=0.01, tangent_m=0.05, free_m=0.05, near_s=0.1)  # near: 5 samples at 50 Hz
    pushed = anchor.positions.copy()
    pushed[:, 2] -= 0.03  # 30 mm deeper everywhere
    pushed[:, 0] += 0.04  # and leading 40 mm along the path
    out = limit_shaped(PoseTrajectory(pushed, anchor.rotations), anchor, forces, bound).positions
    dz = out[:, 2] - anchor.positions[:, 2]
    dx = out[:, 0] - anchor.positions[:, 0]
    assert np.allclose(dz[40:80], -0.01) and np.allclose(dx[40:80], 0.04)  # contact: normal clipped, path kept
    assert np.allclose(dz[35:40], -0.01) and np.allclose(dz[80:85], -0.01)  # the 0.1 s around it: not deeper
    d_free = np.linalg.norm(out[:30] - anchor.positions[:30], axis=1)
    assert np.allclose(d_free, 0.05)  # free space: the 50 mm sphere
    lifted = anchor.positions.copy()
    lifted[:, 2] += 0.008  # lifting off the board by 8 mm is within the normal bound
    out = limit_shaped(PoseTrajectory(lifted, anchor.rotations), anchor, forces, bound).positions
    assert np.allclose(out, lifted)


def test_the_pegs_bound_holds_sideways_moves_in_contact_as_the_boards_does_not():
    """In a hole every lateral direction is a wall: leading 40 mm sideways where the tool touches (force
    up, as on a board) is kept on the board and clipped to 20 mm for the peg, free space is 30 mm; and
    in the hole (the last 60 mm of the descent), whatever the force, 5 mm."""
    n = 100
    anchor = line(n)
    anchor.positions[:, 2] = np.linspace(0.2, 0.0, n)  # descending 200 mm: the last 30 samples in the hole
    forces = np.zeros((n, 3))
    forces[40:60, 2] = 5.0  # touching above the hole
    forces[90:, 2] = 5.0  # at the hole's floor
    sideways = anchor.positions + [0.04, 0.0, 0.0]
    board = limit_shaped(PoseTrajectory(sideways, anchor.rotations), anchor, forces, task_bound("flat-erase"))
    peg = limit_shaped(PoseTrajectory(sideways, anchor.rotations), anchor, forces, task_bound("peg-in-hole"))
    side = (peg.positions - anchor.positions)[:, 0]
    guided = anchor.positions[:, 2] < 0.06
    assert guided.sum() == 30 and np.allclose((board.positions - anchor.positions)[:, 0], 0.04)
    assert np.allclose(side[40:60], 0.02) and np.allclose(side[:30], 0.03)  # in contact / free, above the hole
    assert np.allclose(side[guided], 0.005)  # in the hole, touching its floor or not
    deeper = anchor.positions + [0.0, 0.0, -0.025]  # down the hole's axis is not what the guided part holds
    assert np.allclose(limit_shaped(PoseTrajectory(deeper, anchor.rotations), anchor, forces, task_bound("peg-in-hole"))
                       .positions[70:80], deeper[70:80])  # fmt: skip
    assert task_bound("peg-in-hole", normal_m=0.01).normal_m == 0.01 and task_bound("curved-erase") == TaskBound()
    assert task_bound("flat-erase").guided_depth_m is None


def test_contact_normals_reads_the_force_direction_and_marks_the_approach():
    f = np.zeros((20, 3))
    f[10:15] = [0.0, 3.0, 4.0]  # 5 N
    normals, contact, near = contact_normals(f, 3.0, 2)
    assert contact.sum() == 5 and np.allclose(normals[12], [0, 0.6, 0.8])
    assert list(np.flatnonzero(near)) == [8, 9, 15, 16] and np.allclose(normals[8], [0, 0.6, 0.8])
    assert not normals[:8].any()
    with pytest.raises(ValueError, match="normal_m"):
        TaskBound(normal_m=0)


def test_lirlc_runs_its_schedule_carries_and_extrapolates_the_correction():
    demo = arc_demo(1201)
    plant = LagPlant()
    config = LeadConfig(speeds=(2, 4, 6), iterations=2)
    its = list(lirlc(plant, demo, config))
    assert [(it.speed, it.iteration) for it in its] == [(n, i) for n in (2, 4, 6) for i in (1, 2)]
    assert [it.update for it in its] == list(range(1, 7)) and config.playbacks == 6
    # the first playback of each later stage is far better than playing that speed naively
    naive = {n: next(iter(lirlc(LagPlant(), demo, LeadConfig(speeds=(n,), iterations=1)))) for n in (4, 6)}
    err = {n: aligned_error_mm(it, demo) for n, it in naive.items()}
    assert aligned_error_mm(its[2], demo) < 0.7 * err[4]  # measured 0.36 vs 0.63 mm: the carried correction
    assert aligned_error_mm(its[4], demo) < 0.15 * err[6]  # measured 0.07 vs 0.94 mm: extrapolated from 2x and 4x
    off = list(lirlc(LagPlant(), demo, LeadConfig(speeds=(2, 4, 6), iterations=2, extrapolate=False)))
    assert aligned_error_mm(off[4], demo) > 3 * aligned_error_mm(its[4], demo)  # measured 0.37: the part switched off


def test_compare_methods_with_lirlc_and_heldout_replays():
    demo = arc_demo(601)
    config = RefinementConfig(
        speeds=[2, 3, 4], iterations=2, methods=("playback", "i2rlc", "lirlc"), lead=LeadConfig(speeds=(2, 4), iterations=2)
    )
    playbacks: list[Playback] = []

    class Labelled(LagPlant):
        def __call__(self, ref: PoseTrajectory, playback: Playback | None = None) -> Run:
            playbacks.append(playback)
            return super().__call__(ref, playback)

    result = compare_methods(Labelled(), demo, config, "arc", clock=SessionClock(5.0))
    labels = [(p.method, p.speed, p.iteration) for p in playbacks]
    assert len(playbacks) == planned_playbacks(config)  # what the scheduler announces for progress
    m = result.results["methods"]
    assert m["lirlc"]["playbacks_to_top_speed"] == 4 and m["i2rlc"]["playbacks_to_top_speed"] == 6
    assert m["playback"]["playbacks_to_top_speed"] == 1
    assert set(m["lirlc"]["heldout_dtw_mm"]) == {"2", "4"} and set(m["i2rlc"]["heldout_dtw_mm"]) == {"2", "3", "4"}
    h = m["i2rlc"]["heldout_dtw_mm"]["4"]
    assert h["sd"] == 0.0 and h["mean"] == pytest.approx(m["i2rlc"]["dtw_mm"]["4"], abs=1e-3)  # a noiseless plant
    assert set(m["lirlc"]["heldout_new_sitting_dtw_mm"]) == {"4"}
    heldout_labels = [lab for lab in labels if lab[0] == "lirlc:heldout"]
    assert heldout_labels == [("lirlc:heldout", n, k) for n in (2, 4) for k in (1, 2, 3)]
    assert ("lirlc:new-sitting", 4, 3) in labels
    # each playback names its sitting, noise realisation and sitting time: a held-out replay sits in
    # its final's sitting at the final's time with a fresh realisation; a new sitting starts at 0
    # a calibration hold ends each method's sitting, after its final, and starts each new sitting
    final = {(p.method, p.speed): p for p in playbacks if ":" not in p.method}
    new_sittings: set[int] = set()
    for p in playbacks:
        if p.method.endswith(":heldout"):
            of = final[(p.method.removesuffix(":heldout"), p.speed)]
            assert (p.session, p.session_time_s, p.replay) == (of.session, of.session_time_s, p.iteration) and p.replay > 0
        elif ":new-sitting" in p.method:
            assert p.session not in {q.session for q in final.values()}
            assert (p.session_time_s == 0.0) == (p.session not in new_sittings)
            assert (p.session_time_s == 0.0) <= p.method.endswith(":calibration")  # a sitting starts with its hold
            new_sittings.add(p.session)
        elif p.method.endswith(":calibration"):
            of = final[(p.method.removesuffix(":calibration"), p.speed)]
            assert p.session == of.session and p.session_time_s > of.session_time_s and p.replay > 0
        else:
            assert p.replay == 0
    assert labels.count(("lirlc:calibration", 4, 1)) == 1 and ("lirlc:new-sitting:unadapted", 4, 3) in labels
    assert len({p.replay for p in playbacks if p.method.endswith(":calibration")}) == 3 + 3 * 3  # each hold its own noise
    i2 = [p for p in playbacks if p.method == "i2rlc"]
    assert len({p.session for p in i2}) == 1 and i2[1].session_time_s > i2[0].session_time_s + 5.0  # a reset between
    assert sorted(result.finals) == sorted(
        [("playback", n) for n in (2, 3, 4)] + [("i2rlc", n) for n in (2, 3, 4)] + [("lirlc", n) for n in (2, 4)]
    )
    table = results_table_md(result.results)
    assert table.index("held-out DTW") < table.index("of the final execution")
    assert "| LIRLC |" in table and "Playbacks to the top speed: playback 1, I2RLC 6, LIRLC 4." in table


def test_heldout_replays_are_fresh_noise_in_the_same_sitting_or_a_new_one():
    assert replay_of("i2rlc", 3) == 0 and replay_of("i2rlc:heldout", 3) == 3
    assert sensor_session("i2rlc:heldout", 10, 2) == sensor_session("i2rlc", 10)
    assert sensor_session("irlc:heldout", 7, 1) == sensor_session("irlc", 7)
    fresh = {sensor_session("lirlc:new-sitting", 10, k) for k in (1, 2, 3)}
    assert len(fresh) == 3 and not fresh & {sensor_session(m, 10) for m in ("playback", "irlc", "i2rlc", "lirlc")}
    ref = line()
    assert len({ref.noise_run(k) for k in range(4)}) == 4 and ref.noise_run(0) == ref.noise_run()


def test_the_task_bound_needs_the_demonstrations_forces_else_is_its_sphere():
    demo = arc_demo(401)
    no_forces = list(lirlc(LagPlant(), demo, LeadConfig(speeds=(2,), iterations=2), TaskBound(free_m=0.001)))
    dev = np.linalg.norm(no_forces[1].reference.positions - demo.reference.downsample(2).positions, axis=1)
    assert dev.max() <= 0.001 + 1e-9
    with_forces = Demonstration(demo.reference, demo.measured, forces=np.zeros((401, 3)))
    assert with_forces.forces_at_speed(2).shape == (200, 3)


class PressPlant:
    """A board at z = 0 under FDCC: the arm follows the reference down to the board, and below it
    presses with K_c (300 N/m) times the reference's depth; above `stop_n` it stops there."""

    def __init__(self, stop_n: float = 50.0) -> None:
        self.stop_n = stop_n
        self.peaks: list[float] = []
        self.stops = 0

    def __call__(self, ref: PoseTrajectory, playback: Playback | None = None) -> Run:
        depth = np.maximum(-ref.positions[:, 2], 0.0)
        forces = np.zeros((len(ref), 3))
        forces[:, 2] = 300.0 * depth  # the board pushes the tool up
        measured = ref.positions.copy()
        measured[:, 2] = np.maximum(measured[:, 2], 0.0)
        self.peaks.append(float(forces[:, 2].max()))
        over = np.nonzero(forces[:, 2] > self.stop_n)[0]
        n = int(over[0]) + 1 if len(over) else len(ref)
        self.stops += bool(len(over))
        run = Run(PoseTrajectory(measured[:n], ref.rotations[:n], ref.rate_hz), forces[:n])
        run.protective_stop = bool(len(over))
        return run


def test_back_off_caps_the_force_the_next_playback_would_press_with():
    played = line(100, z=-0.05)  # 50 mm into a board at z = 0: 15 N at K_c = 300 N/m
    forces = np.zeros((100, 3))
    forces[40:60, 2] = 15.0  # the board pushes the tool up where it touched
    deeper = PoseTrajectory(played.positions - [0.0, 0.0, 0.1], played.rotations)  # the update: 30 N more
    out = back_off(deeper, played, forces, 25.0, 1 / 300.0)
    moved = out.positions - deeper.positions
    # 15 + 30 = 45 N predicted, 20 N over: drawn back up by 20/300 m there; x, y and free space untouched
    assert np.allclose(moved[40:60, 2], 20.0 / 300.0) and np.allclose(moved[:, :2], 0.0)
    assert np.allclose(moved[:40], 0.0) and np.allclose(moved[60:], 0.0)
    shallower = PoseTrajectory(played.positions + [0.0, 0.0, 0.01], played.rotations)
    assert np.allclose(back_off(shallower, played, forces, 25.0, 1 / 300.0).positions, shallower.positions)
    # with the demonstration's reference (the anchor) given, never drawn back past it: a force its
    # depth does not explain (a peg rattling in the hole) is not answered by moving into the other wall
    anchored = back_off(deeper, played, forces, 25.0, 1 / 300.0, anchor=line(100, z=-0.12))
    assert np.allclose((anchored.positions - deeper.positions)[40:60, 2], 0.03)  # 30 mm, up to the anchor, not 67
    assert np.allclose(back_off(deeper, played, forces, 25.0, 1 / 300.0, anchor=deeper).positions, deeper.positions)
    led = back_off(deeper, played, forces, 25.0, 1 / 300.0, lag=5)  # the reference 5 samples before caused it
    assert np.allclose((led.positions - deeper.positions)[35:55, 2], 20.0 / 300.0)
    assert np.allclose((led.positions - deeper.positions)[55:], 0.0)


def test_force_backoff_keeps_lirlc_off_the_protective_stop():
    """A demonstration that pressed 20 N is wanted deeper with speed (the path it must match lies
    under the board here): without the back-off the updates press past 50 N and stop; with it the
    force stays under the limit at every playback."""
    n = 300
    x = np.linspace(0.0, 0.2, n)
    pressed = np.stack([x, 0 * x, -(20.0 / 300.0) * np.sin(np.pi * x / 0.2)], 1)  # up to 20 N
    rot = np.repeat(np.eye(3)[None], n, 0)
    wanted = pressed.copy()
    wanted[:, 2] = pressed[:, 2] * 3.0  # what the measured path asks of the reference: 60 N deep
    demo = Demonstration(PoseTrajectory(pressed, rot), PoseTrajectory(wanted, rot))
    config = LeadConfig(speeds=(2, 4), iterations=3, lead=False, extrapolate=False)
    for backoff, stops in ((None, True), (25.0, False)):
        plant = PressPlant()
        its = list(lirlc(plant, demo, LeadConfig(**{**config.__dict__, "force_backoff": backoff})))
        assert bool(plant.stops) is stops
        if not stops:
            assert len(its) == config.playbacks and max(plant.peaks) < 50.0


def test_lirlc_schedule_keeps_the_speeds_asked_for_past_10x():
    assert RefinementConfig().lead_schedule.speeds == (2, 4, 7, 10)
    assert RefinementConfig(speeds=[2, 3, 6]).lead_schedule.speeds == (2, 4, 6)
    past = RefinementConfig(speeds=[*range(2, 11), 12, 15]).lead_schedule
    assert past.speeds == (2, 4, 7, 10, 12, 15) and past.playbacks == 18


def test_the_il_pipeline_sees_which_finals_a_refinement_wrote(tmp_path):
    """`hasten demo --with-policy` trains on LIRLC's data where LIRLC ran, and refines it to 6x for the
    erasing IL where its schedule has no 6x final."""
    from actors.refine_files import save_references
    from tools.cli.il_pipeline import _refined

    path = save_references(tmp_path / "references.npz", {("i2rlc", 6): line(), ("lirlc", 10): line()})
    assert _refined(path, "i2rlc", 6) and _refined(path, "lirlc") and _refined(path, "lirlc", 10)
    assert not _refined(path, "lirlc", 6) and not _refined(path, "irlc")
    assert not _refined(tmp_path / "missing.npz", "i2rlc")


class RestOffsetPlant(LagPlant):
    """LagPlant in sittings: each sitting's sensor error rests the tool `offset` away from the
    reference (FDCC's K^-1 b), the same on every playback of the sitting."""

    def __init__(self) -> None:
        super().__init__()
        self.offsets: dict[int, np.ndarray] = {}

    def __call__(self, ref: PoseTrajectory, playback: Playback | None = None) -> Run:
        session = 0 if playback is None else playback.session
        rng = np.random.default_rng(session)
        off = self.offsets.setdefault(session, rng.normal(0.0, 0.004, 3))
        run = super().__call__(PoseTrajectory(ref.positions - off, ref.rotations, ref.rate_hz), playback)
        return Run(run.measured, run.forces)


def test_a_final_adapted_to_a_new_sitting_tracks_as_in_its_own():
    """Each sitting rests the tool a few mm off (its own sensor error). Replayed as it is, a final
    misses by the sittings' difference; adapted from the two calibration holds, as in its own sitting."""
    from core.refine.sittings import SittingOffset, adapt, calibration_hold, rest_offset

    demo = arc_demo(601)
    config = RefinementConfig(speeds=[2, 4], iterations=3, methods=("lirlc",), lead=LeadConfig(speeds=(2, 4), iterations=3))
    plant = RestOffsetPlant()
    m = compare_methods(plant, demo, config, "arc", clock=SessionClock(5.0)).results["methods"]["lirlc"]
    same = m["heldout_dtw_mm"]["4"]["mean"]
    adapted = m["heldout_new_sitting_dtw_mm"]["4"]["mean"]
    as_is = m["heldout_new_sitting_unadapted_dtw_mm"]["4"]["mean"]
    assert adapted == pytest.approx(same, abs=0.05), (same, adapted, as_is)
    assert as_is > same + 1.0, (same, adapted, as_is)
    # the hold's offset is the rest offset, in the tool's frame; adapting moves each pose by the difference
    hold = calibration_hold(demo.reference.pose(0), 50.0)
    offset = rest_offset(hold, plant(hold, Playback("x:calibration", 1, 1, 77)).measured)
    assert np.allclose(offset.offset[:3], plant.offsets[77], atol=1e-6) and offset.spread_m < 1e-9
    moved = adapt(line(), offset, SittingOffset(np.zeros(6), 0.0))
    assert np.allclose(moved.positions - line().positions, plant.offsets[77], atol=1e-9)
    with pytest.raises(ValueError, match="6 finite numbers"):
        SittingOffset.from_json({"offset": [0.0, 1.0, float("nan"), 0, 0, 0]})


def test_the_adaptive_schedule_replays_where_the_error_or_the_force_says_within_its_budget():
    from core.refine.methods import replay_stage

    demo = arc_demo(1201)
    plan = LeadConfig(speeds=(2, 4, 7, 10), adaptive=True)
    assert plan.playbacks == 8  # two per stage on the average

    def speeds_played(config: LeadConfig) -> list[float]:
        return [it.speed for it in lirlc(LagPlant(), demo, config)]

    # every playback tracks within accept_mm: each stage once, the top twice (it learns from its own error)
    assert speeds_played(dataclasses.replace(plan, accept_mm=1e3)) == [2, 4, 7, 10, 10]
    # none does: two at each stage, no more than the budget
    assert speeds_played(dataclasses.replace(plan, accept_mm=1e-6)) == [2, 2, 4, 4, 7, 7, 10, 10]
    its = list(lirlc(LagPlant(), demo, dataclasses.replace(plan, accept_mm=1e-6)))
    assert [it.last_at_speed for it in its] == [False, True] * 4
    # the rule itself: a playback that pressed past force_backoff is replayed though it tracked well;
    # none is made that would leave a later stage without its playback
    calm, pressed = np.zeros((10, 3)), np.tile([0.0, 0.0, 30.0], (10, 1))
    it = Iteration("lirlc", 4, 1, 2, demo.reference, demo.measured, 0.1, 0.0, 1.0, False, calm)
    assert not replay_stage(plan, it, 1, later_stages=2, budget_left=6)
    assert replay_stage(plan, dataclasses.replace(it, forces=pressed), 1, later_stages=2, budget_left=6)
    assert not replay_stage(plan, dataclasses.replace(it, forces=pressed), 1, later_stages=2, budget_left=3)
    assert replay_stage(plan, it, 1, later_stages=0, budget_left=2)  # the top: once more
    assert not replay_stage(plan, it, 2, later_stages=0, budget_left=2)  # ... then while above accept_mm


def test_the_energy_cutoff_of_an_error_names_where_its_energy_lies():
    """tools/studies/error_spectrum.energy_below, what the learning filter's cutoff was set from: a
    1 Hz error with a 6 Hz rattle of a tenth its amplitude has 99 % of its energy at 1 Hz, not all."""
    from tools.studies.error_spectrum import energy_below

    t = np.arange(0, 10, 1 / 500)
    one = np.sin(2 * np.pi * 1.0 * t)
    error = np.stack([one + 0.1 * np.sin(2 * np.pi * 6.0 * t), 0.5 * one, np.zeros_like(t)], axis=1)
    assert energy_below(error, 500.0, 0.99) == pytest.approx(1.0, abs=0.15)
    assert energy_below(error, 500.0, 0.999) == pytest.approx(6.0, abs=0.15)
