"""The method comparison a refinement run is: `compare_methods` over a `RefinementConfig`, the
held-out replays, and the results (results.json's shape, `results_table_md`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import pinocchio as pin

from core.refine.methods import (
    Demonstration,
    Execute,
    Iteration,
    _play,
    i2rlc,
    i2rlc_stages,
    irlc,
    lirlc,
    matched_irlc_iterations,
    playback,
)
from core.refine.sessions import CALIBRATION, HELDOUT, NEW_SITTING, UNADAPTED, SessionClock
from core.refine.settings import LABELS, Bound, RefinementConfig, TaskBound, as_speed
from core.refine.sittings import SittingOffset, adapt, calibration_hold, rest_offset


@dataclass
class RefinementResult:
    """What `compare_methods` gives: `results` (the results.json shape: final-iteration DTW and RMS
    force per speed, outcomes, learning curves, protective stops) and the final iteration of each
    (method, speed), whose references the rollouts and policies use. Saved as files by
    `actors.refine_files.write_refinement` (the one way, for the CLI and the scheduler alike)."""

    results: dict
    finals: dict[tuple[str, int], Iteration]

    @property
    def table_md(self) -> str:
        return results_table_md(self.results)


def compare_methods(
    execute: Execute,
    demo: Demonstration,
    config: RefinementConfig,
    task: str,
    progress: Callable[[Iteration], None] | None = None,
    *,
    clock: SessionClock,
) -> RefinementResult:
    """Playback, IRLC (matched budget, from scratch at each speed), I2RLC and lirlc over
    `config.speeds` (lirlc over its own `config.lead.speeds`); then every method's final reference
    at every speed replayed under `config.heldout` fresh noise realisations in its own sitting, and
    at the top speed as often in new sittings (the sensor zeroed again), each adapted to its sitting
    by a calibration hold there (and as it is, the ablation; `heldout`). `clock`: the run's sitting
    clock, one for every method (a held-out replay sits at its final's time), with the rig's time
    between playbacks (`SessionClock(profile.ft.reset_duration_s)` on a simulated one)."""
    speeds = config.speeds
    finals: dict[tuple[str, int], Iteration] = {}

    def report(it: Iteration) -> None:
        if not _is_replay(it.method):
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

    for it in playback(execute, demo, speeds, clock) if "playback" in config.methods else ():
        report(it)
        methods["playback"]["playbacks"] += 1
        methods["playback"]["dtw_mm"][str(it.speed)] = it.dtw_mm
        methods["playback"]["rms_force_n"][str(it.speed)] = it.rms_force_n
        outcome("playback", it)
    incremental = {
        "i2rlc": (
            lambda: i2rlc(execute, demo, max(speeds), config.iterations, config.gain, config.bound, i2rlc_stages(speeds), clock),
            config.iterations,
        ),
        "lirlc": (lambda: lirlc(execute, demo, config.lead_schedule, config.bound, clock), None),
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
            m.setdefault("curve_speeds", []).append(it.speed)  # the speed of each playback of the curves
            # a stage's last playback is its final (lirlc's adaptive schedule plays a stage as often as it needs)
            if it.last_at_speed if name == "lirlc" else (it.iteration == last_iteration and it.speed in speeds):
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
        for it in irlc(execute, demo, n, matched_irlc_iterations(n, config.iterations, speeds), config.gain, config.bound, clock):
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
    sittings: dict = {}
    if config.heldout or config.calibration_s:
        sittings = heldout(execute, demo, finals, methods, config.heldout, report, clock, config.calibration_s)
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
    if sittings:
        results["sittings"] = sittings
    return RefinementResult(results, finals)


def _is_replay(method: str) -> bool:
    """A held-out replay or a calibration hold: not a playback of the method's own."""
    return HELDOUT in method or NEW_SITTING in method or method.endswith(CALIBRATION)


def planned_playbacks(config: RefinementConfig) -> int:
    """How many playbacks `compare_methods` runs with `config` (none stopped early): each method's
    own, then its held-out replays (every final in its sitting, the top one in new sittings) and its
    calibration holds (one in its sitting; in each new sitting one, and the final also unadapted)."""
    speeds, lead = config.speeds, config.lead_schedule
    own = {
        "playback": len(speeds),
        "i2rlc": config.iterations * len(i2rlc_stages(speeds)),
        "irlc": sum(matched_irlc_iterations(n, config.iterations, speeds) for n in speeds),
        "lirlc": lead.playbacks,
    }
    finals = {"playback": len(speeds), "i2rlc": len(i2rlc_stages(speeds)), "irlc": len(speeds), "lirlc": len(lead.speeds)}
    calibrating = 1 if config.calibration_s else 0
    per_method = {m: own[m] + config.heldout * (finals[m] + 1) + calibrating * (1 + 2 * config.heldout) for m in config.methods}
    return sum(per_method.values())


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
    clock: SessionClock,
    calibration_s: float = 0.0,
) -> dict:
    """Each final reference (not a protective stop's) replayed `k` times with fresh noise in its
    method's sitting: `heldout_dtw_mm` and `heldout_<outcome>` {speed: {mean, sd}}. With
    `calibration_s`, each method's sitting then ends with a calibration hold at the demonstration's
    start pose (`refined_in`). At each method's top speed its final is replayed in `k` new sittings
    (the sensor zeroed again): there a calibration hold first, then the final adapted to that
    sitting (`heldout_new_sitting_dtw_mm`, `..._<outcome>`) and as it is (`heldout_new_sitting_unadapted_*`,
    the ablation); without `calibration_s`, only as it is (`heldout_new_sitting_dtw_mm`).
    Gives results.json's "sittings": {"calibration_s", "pose", "refined_in", "new_sittings"} ({} without
    `calibration_s`)."""
    by_method: dict[str, list[int]] = {}
    for (method, n), it in finals.items():
        if not it.protective_stop:
            by_method.setdefault(method, []).append(n)
    hold = calibration_hold(demo.reference.pose(0), demo.reference.rate_hz, calibration_s) if calibration_s else None

    def calibrate(label: str, speed: float, iteration: int) -> SittingOffset | None:
        it = _play(execute, clock, label + CALIBRATION, speed, iteration, iteration, hold, hold)
        report(it)
        return None if it.protective_stop else rest_offset(hold, it.measured)

    def replays(method: str, n: float, suffix: str, references: list) -> list[Iteration]:
        desired, _ = demo.at_speed(n)
        runs = [_play(execute, clock, method + suffix, n, r, r, ref, desired) for r, ref in references]
        for it in runs:
            report(it)
        return runs

    def record(m: dict, prefix: str, n: float, runs: list[Iteration]) -> None:
        m.setdefault(f"{prefix}_dtw_mm", {})[str(n)] = _mean_sd([it.dtw_mm for it in runs])
        m.setdefault(f"{prefix}_protective_stops", {})[str(n)] = sum(it.protective_stop for it in runs)
        for key in runs[0].outcome or {}:
            values = [float(it.outcome[key]) for it in runs if it.outcome and key in it.outcome]
            m.setdefault(f"{prefix}_{key}", {})[str(n)] = _mean_sd(values)

    offsets: dict[str, SittingOffset] = {}
    new_offsets: dict[str, list] = {}
    for method, ns in by_method.items():
        m = methods[method]
        top = max(ns)
        if k:
            for n in sorted(ns):
                final = finals[(method, n)]
                record(m, "heldout", n, replays(method, n, HELDOUT, [(r, final.reference) for r in range(1, k + 1)]))
        if hold is not None:
            own = calibrate(method, top, 1)
            if own is not None:
                offsets[method] = own
        final = finals[(method, top)]
        if not k:
            continue
        if method not in offsets:  # no calibration (or it stopped): the final as it is
            record(
                m,
                "heldout_new_sitting",
                top,
                replays(method, top, NEW_SITTING, [(r, final.reference) for r in range(1, k + 1)]),
            )
            continue
        adapted, unadapted = [], []
        for r in range(1, k + 1):
            there = calibrate(method + NEW_SITTING, top, r)
            new_offsets.setdefault(method, []).append(None if there is None else there.as_json())
            if there is not None:
                adapted += replays(method, top, NEW_SITTING, [(r, adapt(final.reference, there, offsets[method]))])
            unadapted += replays(method, top, NEW_SITTING + UNADAPTED, [(r, final.reference)])
        if adapted:
            record(m, "heldout_new_sitting", top, adapted)
        record(m, "heldout_new_sitting_unadapted", top, unadapted)
    if hold is None:
        return {}
    p = demo.reference.pose(0)
    return {
        "calibration_s": calibration_s,
        "pose": [round(float(v), 6) for v in (*p.translation, *pin.log3(p.rotation))],
        "refined_in": {method: o.as_json() for method, o in offsets.items()},
        "new_sittings": new_offsets,
    }


def _mean_sd(values: list[float]) -> dict:
    a = np.asarray(values, float)
    return {"mean": round(float(a.mean()), 4), "sd": round(float(a.std(ddof=1)) if len(a) > 1 else 0.0, 4)}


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
