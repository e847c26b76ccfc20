"""`hasten bench servoj`: does the servoJ loop through the UR controller emulator hold 500 Hz?

The real ur_rtde 1.6.5 client against `tools/emulators/ur/` (the simulated UR5e behind RTDE, in a
child process on its own 127.x.y.z address), three things side by side, interleaved over repeats
(the order alternates, so drift and the neighbours' load fall on all alike):

- bare: ur_rtde's own loop, `initPeriod(); servoJ(q, 0, 0, 0.002, 0.1, 300); waitPeriod(t0)`, a
  slow sinusoid on the last wrist joint;
- follower: the follower actor's realtime loop without Zenoh: `FollowerController(UrRtdeArm(host),
  ...)` (ur_rtde in the backend's client process) stepped by `CycleTimer(500)`, a slow reference
  offered at 50 Hz as the leader's stream would be (10 mm along base y at 0.5 Hz),
  `controller.state()` built every step as the actor does for its state message, and the arm's
  `fault()` asked each step where the backend has it (as the UR backend's `watch`,
  actors/backends/ur_follower.py); the time inside `controller.step()` is reported apart;
- idle: the emulator alone (no client connected) for `IDLE_S`, its own late / dropped ticks.

Per run, the client side: the period between cycle starts (perf_counter), its percentiles and the
share over 2.5 ms and 4 ms. The controller side: the wall time of each new servoJ setpoint the
emulator's script tick picked up (`servoj_times`; the same clock: perf_counter is CLOCK_MONOTONIC
in both processes), their inter-arrival, the share of controller ticks that got a fresh setpoint,
the latency from the client's servoJ returning to the pickup (against the last servoJ sent before
it), the emulator's late / dropped ticks over the run, and the age of the data the client reads at
each cycle start (its package's `timestamp` against the emulator's absolute tick schedule). The
figures are medians over repeats of each run's percentile; the JSON keeps every run.

The receive interface of both loops asks for the backend's outputs (its recipe,
`actors.backends.ur_client.RECEIVED`, `timestamp` included), so the emulator does the same work in
both. The follower's servoJ goes through the backend's client process (actors/backends/ur_client.py:
shared memory and a wake-up byte), so its latency includes that hop, and its client CPU is the
follower's process alone (the client process's own is not counted).
"""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

RATE_HZ = 500
DT = 1.0 / RATE_HZ
WARMUP_S = 0.5  # of each loop, not measured (the connection just made, the script just started)
IDLE_S = 1.0  # the emulator alone, per repeat
WRIST_JOINT = 5  # the bare loop's sinusoid (the TCP stays where it is)
BARE_AMPLITUDE_RAD = 0.1
FOLLOWER_AMPLITUDE_M = 0.01
SINE_HZ = 0.5
REFERENCE_EVERY = 10  # the follower's reference at 50 Hz, as the leader's stream
SERVOJ_LOOKAHEAD_S, SERVOJ_GAIN = 0.1, 300
PERCENTILES = (50, 90, 99, 99.9)
MODES = ("bare", "follower")


# --- small helpers ------------------------------------------------------------------------------
def machine() -> dict:
    model = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        from importlib.metadata import version

        ur_rtde = version("ur_rtde")
    except Exception:  # not installed: bench_servoj says so when it imports it
        ur_rtde = None
    return {
        "cores": os.cpu_count(),
        "cores_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "cpu_model": model,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "ur_rtde": ur_rtde,
        "loadavg": [round(x, 2) for x in os.getloadavg()],
    }


def _stats_us(x_s: np.ndarray) -> dict:
    """Percentiles (and the max) of durations in seconds, in microseconds."""
    if len(x_s) == 0:
        return {**{_pkey(p): None for p in PERCENTILES}, "max": None}
    us = np.asarray(x_s) * 1e6
    out = {_pkey(p): round(float(np.percentile(us, p)), 1) for p in PERCENTILES}
    out["max"] = round(float(us.max()), 1)
    return out


def _pkey(p: float) -> str:
    return f"p{str(p).replace('.', '')}"


def _share_over(x_s: np.ndarray, limit_s: float) -> float:
    return float(np.mean(x_s > limit_s)) if len(x_s) else 0.0


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _median_tree(items: list):
    """The median of each number across runs of the same shape (None where no run has one)."""
    first = items[0]
    if isinstance(first, dict):
        return {k: _median_tree([it.get(k) for it in items]) for k in first}
    if isinstance(first, (bool, str)):  # the same in every run (a flag, the status)
        return first
    numbers = [x for x in items if isinstance(x, (int, float))]
    return round(float(statistics.median(numbers)), 4) if numbers else None


def _log(msg: str) -> None:
    print(f"bench servoj: {msg}", file=sys.stderr, flush=True)


class _Emulator:
    """The emulator's counters, read between the loops (a pipe round trip each: never inside one)."""

    def __init__(self, proc) -> None:
        self.proc = proc
        self.pid = proc._proc.pid
        self.t_start = float(proc.get("_t_start"))  # perf_counter of its schedule's first tick

    def counters(self) -> dict:
        return {
            "tick": int(self.proc.get("tick")),
            "late_ticks": int(self.proc.get("late_ticks")),
            "dropped_ticks": int(self.proc.get("dropped_ticks")),
            "cpu_s": _cpu_s(self.pid),
            "wall": time.perf_counter(),
        }


def _diff(before: dict, after: dict) -> dict:
    wall = after["wall"] - before["wall"]
    ticks = after["tick"] - before["tick"]
    return {
        "ticks": ticks,
        "late_ticks": after["late_ticks"] - before["late_ticks"],
        "dropped_ticks": after["dropped_ticks"] - before["dropped_ticks"],
        "late_per_1000_ticks": round(1000 * (after["late_ticks"] - before["late_ticks"]) / max(ticks, 1), 3),
        "emulator_cpu": round((after["cpu_s"] - before["cpu_s"]) / wall, 3) if wall > 0 else None,
    }


# --- one run of each ------------------------------------------------------------------------------
def _idle(emu: _Emulator, seconds: float) -> dict:
    before = emu.counters()
    time.sleep(seconds)
    return _diff(before, emu.counters())


def _bare(emu: _Emulator, host: str, cycles: int) -> dict:
    import rtde_control
    import rtde_receive

    from actors.backends.ur_client import RECEIVED

    ctrl = rtde_control.RTDEControlInterface(host, float(RATE_HZ))
    recv = rtde_receive.RTDEReceiveInterface(host, float(RATE_HZ), _with_timestamp(RECEIVED))
    starts, sent, stamps, call = (np.empty(cycles) for _ in range(4))
    try:
        q0 = list(recv.getActualQ())
        w0 = q0[WRIST_JOINT]
        omega = 2 * np.pi * SINE_HZ
        before = emu.counters()
        cpu0 = time.process_time()
        t_begin = time.perf_counter()
        q = list(q0)
        perf, sin = time.perf_counter, np.sin
        for i in range(cycles):
            t0 = ctrl.initPeriod()
            t = perf()
            starts[i] = t
            stamps[i] = recv.getTimestamp()
            q[WRIST_JOINT] = w0 + BARE_AMPLITUDE_RAD * float(sin(omega * (t - t_begin)))
            s = perf()
            if not ctrl.servoJ(q, 0.0, 0.0, DT, SERVOJ_LOOKAHEAD_S, SERVOJ_GAIN):
                raise RuntimeError(f"servoJ refused at cycle {i} (is the emulator's program running?)")
            sent[i] = e = perf()
            call[i] = e - s
            ctrl.waitPeriod(t0)
        t_end = time.perf_counter()
        cpu = time.process_time() - cpu0
        after = emu.counters()
    finally:
        try:
            ctrl.servoStop()
            ctrl.stopScript()
        finally:
            ctrl.disconnect()
            recv.disconnect()
    out = _client_side(starts, t_end, cpu)
    out["servoj_call_us"] = _stats_us(call[_warm(cycles) :])
    out["controller"] = _controller_side(emu, before, after, starts, sent, stamps, t_end)
    return out


def _follower(emu: _Emulator, host: str, cycles: int) -> dict:
    import actors.backends.ur_rtde as backend
    from core.follower import FollowerController
    from core.safety import SafetyLimits
    from core.timing import CycleTimer

    arm = backend.UrRtdeArm(host, rate_hz=RATE_HZ)  # its client process reads the timestamp: the data's age, below
    starts, sent, stamps, step_s, body_s = (np.empty(cycles) for _ in range(5))
    try:
        c = FollowerController(arm, backend.ur_tool_offset(), SafetyLimits(), time.monotonic(), rate_hz=RATE_HZ)
        p0, r0 = c.pose.translation.copy(), c.pose.rotation.copy()
        omega = 2 * np.pi * SINE_HZ
        axis = np.array([0.0, FOLLOWER_AMPLITUDE_M, 0.0])
        watch = getattr(arm, "fault", None)  # a backend that reports its controller's faults: the actor asks each step
        before = emu.counters()
        cpu0 = time.process_time()
        child_cpu0 = _process_cpu_s(arm.client.proc.pid)
        timer = CycleTimer(RATE_HZ)
        t_begin = time.perf_counter()
        perf, monotonic, sin = time.perf_counter, time.monotonic, np.sin
        for i in range(cycles):
            t = perf()
            starts[i] = t
            stamps[i] = arm.controller_time()
            now = monotonic()
            if watch is not None and (fault := watch()) is not None:
                raise RuntimeError(f"the arm reported {fault!r} at cycle {i} of the bench")
            if i % REFERENCE_EVERY == 0:
                reason = c.offer(p0 + axis * float(sin(omega * (t - t_begin))), r0, now)
                if reason is not None:
                    raise RuntimeError(f"the follower refused the bench's reference: {reason}")
            s = perf()
            c.step(now, watchdog=True)
            sent[i] = e = perf()  # servoJ is the step's last call (arm.step() does nothing)
            step_s[i] = e - s
            c.state()  # what the actor builds its state message from, every step
            body_s[i] = perf() - t
            timer.wait()
        t_end = time.perf_counter()
        cpu = time.process_time() - cpu0
        child_cpu = _process_cpu_s(arm.client.proc.pid) - child_cpu0
        after = emu.counters()
        status, resyncs = c.status, timer.resyncs
    finally:
        arm.close()
    if status not in ("ok", "holding"):
        raise RuntimeError(f"the follower ended the bench in status {status!r}")
    warm = _warm(cycles)
    out = _client_side(starts, t_end, cpu)
    out["step_us"] = _stats_us(step_s[warm:])
    out["body_us"] = _stats_us(body_s[warm:])  # [fault check +] offer + step + state, the loop's own work
    out["watches_controller"] = watch is not None
    out["client_process_cpu"] = round(child_cpu / (t_end - starts[0]), 3)  # ur_rtde's process, beside the follower's
    out["resyncs"] = resyncs
    out["status"] = status
    out["controller"] = _controller_side(emu, before, after, starts, sent, stamps, t_end)
    return out


def _process_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (/proc/<pid>/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _with_timestamp(names: list[str]) -> list[str]:
    return list(names) if "timestamp" in names else [*names, "timestamp"]


def _warm(cycles: int) -> int:
    return min(int(WARMUP_S * RATE_HZ), cycles // 2)


def _client_side(starts: np.ndarray, t_end: float, cpu_s: float) -> dict:
    warm = _warm(len(starts))
    periods = np.diff(starts[warm:])
    wall = t_end - starts[0]
    return {
        "cycles": int(len(periods)),
        "period_us": _stats_us(periods),
        "over_2_5ms": round(_share_over(periods, 2.5e-3), 5),
        "over_4ms": round(_share_over(periods, 4e-3), 5),
        "mean_rate_hz": round(len(periods) / float(starts[-1] - starts[warm]), 2) if len(periods) else None,
        "client_cpu": round(cpu_s / wall, 3) if wall > 0 else None,  # this process (bare: ur_rtde's threads included)
    }


def _controller_side(
    emu: _Emulator, before: dict, after: dict, starts: np.ndarray, sent: np.ndarray, stamps: np.ndarray, t_end: float
) -> dict:
    """What the emulator saw of the measured part of the loop (after the warm-up)."""
    warm = _warm(len(starts))
    t0 = starts[warm]
    times = np.asarray(emu.proc.get("servoj_times"), float)
    picked = times[(times >= t0) & (times <= t_end)]
    inter = np.diff(picked)
    expected = (t_end - t0) / DT
    # Latency: from the last servoJ that had returned before each pickup (the setpoint's age when
    # the controller's tick took it: loopback + the wait for the next 2 ms tick).
    idx = np.searchsorted(sent, picked, side="right") - 1
    ok = idx >= 0
    latency = picked[ok] - sent[idx[ok]]
    out = _diff(before, after)  # late / dropped over the whole loop, warm-up included
    out.update(
        {
            "new_setpoints": int(len(picked)),
            "fresh_tick_share": round(len(picked) / expected, 4) if expected > 0 else None,
            "interarrival_us": _stats_us(inter),
            "interarrival_over_2_5ms": round(_share_over(inter, 2.5e-3), 5),
            "interarrival_over_4ms": round(_share_over(inter, 4e-3), 5),
            "setpoint_latency_us": _stats_us(latency),
            # The emulator's own timing: how late its sender thread ran the tick that picked each
            # setpoint up, from its absolute schedule (modulo 2 ms: a tick later than a period is
            # caught up and counted in late_ticks; a dropped tick moves the schedule by whole periods).
            "tick_lateness_us": _stats_us(np.mod(picked - emu.t_start, DT)),
        }
    )
    # The age of the data read at each cycle start: a package stamped T was the tick scheduled at
    # t_start + (T/DT - 1 + dropped) * DT (a dropped tick moves the schedule on, not the stamp).
    if out["dropped_ticks"] == 0:
        slots = np.round(stamps[warm:] / DT) - 1 + before["dropped_ticks"]
        out["data_age_us"] = _stats_us(starts[warm:] - (emu.t_start + slots * DT))
    else:
        out["data_age_us"] = _stats_us(np.empty(0))  # the schedule moved during the run: unknown
    return out


# --- the benchmark --------------------------------------------------------------------------------
def bench_servoj(duration_s: float = 5.0, repeats: int = 5) -> dict:
    """Bare ur_rtde loop against the follower's loop, through the emulator, `repeats` x `duration_s`
    each, interleaved; medians over repeats of each figure, every run kept (`runs`)."""
    if not duration_s > 0:
        raise ValueError(f"--duration must be > 0 s, got {duration_s}")
    if repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {repeats}")
    try:
        import rtde_control  # noqa: F401
        import rtde_receive  # noqa: F401
    except ImportError as exc:
        raise RuntimeError("bench servoj needs the ur-rtde package: pip install 'hasten[ur]'") from exc
    from core.sim.profile import get_profile
    from tools.emulators.ur import EmulatorProcess, free_loopback_host

    host = free_loopback_host()
    if host is None:
        raise ConnectionError("no loopback address with ports 30004/29999/30003 free for the UR emulator")
    info = machine()
    cycles = int(round((WARMUP_S + duration_s) * RATE_HZ))
    runs: dict[str, list[dict]] = {"bare": [], "follower": [], "idle": []}
    _log(f"starting the UR emulator on {host}")
    t_setup = time.perf_counter()
    noiseless = get_profile("ideal", {"ft.noise_force_std_n": 0.0, "ft.noise_torque_std_nm": 0.0})
    with EmulatorProcess(host=host, profile=noiseless) as proc:
        emu = _Emulator(proc)
        setup_s = time.perf_counter() - t_setup
        for rep in range(repeats):
            runs["idle"].append(_idle(emu, min(IDLE_S, duration_s)))
            order = MODES if rep % 2 == 0 else MODES[::-1]
            for mode in order:
                _log(f"repeat {rep + 1}/{repeats}: {mode}, {duration_s:g} s")
                fn = _bare if mode == "bare" else _follower
                runs[mode].append(fn(emu, host, cycles))
    medians = {k: _median_tree(v) for k, v in runs.items()}
    ratio = {}
    for key in ("period_us", "data_age_us"):
        b = medians["bare"][key] if key == "period_us" else medians["bare"]["controller"][key]
        f = medians["follower"][key] if key == "period_us" else medians["follower"]["controller"][key]
        ratio[key] = {k: (round(f[k] / b[k], 3) if b[k] and f[k] is not None else None) for k in b}
    bi, fi = medians["bare"]["controller"]["interarrival_us"], medians["follower"]["controller"]["interarrival_us"]
    ratio["interarrival_us"] = {k: (round(fi[k] / bi[k], 3) if bi[k] and fi[k] is not None else None) for k in bi}
    return {
        "machine": info,
        "host": host,
        "rate_hz": RATE_HZ,
        "duration_s": duration_s,
        "repeats": repeats,
        "warmup_s": WARMUP_S,
        "emulator_start_s": round(setup_s, 2),
        "median": medians,
        "ratio_follower_over_bare": ratio,
        "runs": runs,
    }


def _fmt(v, unit: str = "") -> str:
    if v is None:
        return "—"
    if unit == "%":
        return f"{100 * v:.2f} %"
    return f"{v:,.0f}"


def servoj_table(result: dict) -> str:
    """The medians as a markdown table (bare | follower | follower/bare), the machine above it."""
    m, r = result["machine"], result["ratio_follower_over_bare"]
    med = result["median"]
    bare, fol = med["bare"], med["follower"]
    lines = [
        f"machine: {m['cores']} cores ({m['cores_usable']} usable), {m['cpu_model']}, Python {m['python']},"
        f" ur-rtde {m['ur_rtde']}, load average {' '.join(map(str, m['loadavg']))} at start",
        f"servoJ at {result['rate_hz']} Hz through the UR emulator ({result['host']}):"
        f" {result['repeats']} x {result['duration_s']:g} s per loop, interleaved, after {result['warmup_s']:g} s warm-up;"
        f" medians over repeats",
        "",
        "| measure | bare ur_rtde loop | follower loop | follower/bare |",
        "|---|---|---|---|",
    ]

    def row(label: str, b, f, ratio=None, unit: str = "") -> None:
        cells = [_fmt(b, unit), _fmt(f, unit), "—" if ratio is None else f"{ratio:.2f}"]
        lines.append(f"| {label} | {' | '.join(cells)} |")

    def pct_rows(label: str, b: dict | None, f: dict | None, ratios: dict | None = None) -> None:
        for k, name in (("p50", "p50"), ("p90", "p90"), ("p99", "p99"), ("p999", "p99.9"), ("max", "max")):
            row(f"{label} {name} (us)", b[k] if b else None, f[k] if f else None, (ratios or {}).get(k))

    pct_rows("client period", bare["period_us"], fol["period_us"], r["period_us"])
    row("client periods > 2.5 ms", bare["over_2_5ms"], fol["over_2_5ms"], unit="%")
    row("client periods > 4 ms", bare["over_4ms"], fol["over_4ms"], unit="%")
    lines.append(f"| client mean rate (Hz) | {bare['mean_rate_hz']:.1f} | {fol['mean_rate_hz']:.1f} | — |")
    c = bare["servoj_call_us"]
    lines.append(f"| servoJ call p50 / p99 (us) | {_fmt(c['p50'])} / {_fmt(c['p99'])} | (inside the step) | — |")
    s, bd = fol["step_us"], fol["body_us"]
    lines.append(f"| controller.step() p50 / p99 / max (us) | — | {_fmt(s['p50'])} / {_fmt(s['p99'])} / {_fmt(s['max'])} | — |")
    work = "fault check+offer+step+state" if fol.get("watches_controller") else "offer+step+state"
    lines.append(f"| loop body ({work}) p50 / p99 (us) | — | {_fmt(bd['p50'])} / {_fmt(bd['p99'])} | — |")
    row("client CPU (of a core)", bare["client_cpu"], fol["client_cpu"], unit="%")
    if fol.get("client_process_cpu") is not None:
        row("the follower's ur_rtde process CPU (of a core)", None, fol["client_process_cpu"], unit="%")
    bc, fc = bare["controller"], fol["controller"]
    lines.append("| **controller side (emulator)** | | | |")
    pct_rows("setpoint inter-arrival", bc["interarrival_us"], fc["interarrival_us"], r["interarrival_us"])
    row("inter-arrivals > 2.5 ms", bc["interarrival_over_2_5ms"], fc["interarrival_over_2_5ms"], unit="%")
    row("controller ticks with a fresh setpoint", bc["fresh_tick_share"], fc["fresh_tick_share"], unit="%")
    for k in ("p50", "p99", "max"):
        row(f"setpoint latency {k} (us)", bc["setpoint_latency_us"][k], fc["setpoint_latency_us"][k])
    for k in ("p50", "p99", "max"):
        row(f"data age at cycle start {k} (us)", bc["data_age_us"][k], fc["data_age_us"][k], r["data_age_us"].get(k))
    for k in ("p50", "p99", "max"):
        row(f"emulator tick lateness {k} (us, mod 2 ms)", bc["tick_lateness_us"][k], fc["tick_lateness_us"][k])
    row("emulator late ticks (per run)", bc["late_ticks"], fc["late_ticks"])
    row("emulator dropped ticks (per run)", bc["dropped_ticks"], fc["dropped_ticks"])
    row("emulator CPU (of a core)", bc["emulator_cpu"], fc["emulator_cpu"], unit="%")
    idle = med["idle"]
    lines.append("")
    lines.append(
        f"emulator alone (no client, {min(IDLE_S, result['duration_s']):g} s per repeat): late ticks {_fmt(idle['late_ticks'])}"
        f" ({idle['late_per_1000_ticks']} per 1000), dropped {_fmt(idle['dropped_ticks'])},"
        f" CPU {_fmt(idle['emulator_cpu'], '%')} of a core"
    )
    per = ", ".join(f"{x['period_us']['p99']:,.0f}" for x in result["runs"]["bare"])
    perf_ = ", ".join(f"{x['period_us']['p99']:,.0f}" for x in result["runs"]["follower"])
    lines.append(f"client period p99 per repeat (us): bare {per}; follower {perf_}")
    lines.append(
        "note: the follower's CycleTimer keeps an absolute 2 ms schedule, so its phase to the controller's ticks is"
        " fixed within a run (and random between runs): its setpoint latency and data age are mostly that phase;"
        " ur_rtde's waitPeriod paces from initPeriod, a little over 2 ms, so the bare loop's phase slides through the tick."
    )
    return "\n".join(lines) + "\n"


def results_file(result: dict, command: str) -> dict:
    """The docs results file of a run (docs/results/servoj.json): its provenance and the table
    docs/benchmarks.md shows (`hasten docs tables` renders it)."""
    from tools.bench.provenance import provenance

    med = result["median"]
    bare, fol = med["bare"], med["follower"]
    bc, fc = bare["controller"], fol["controller"]

    def us(d: dict, keys=("p50", "p90", "p99", "p999", "max")) -> str:
        return " / ".join(f"{d[k]:,.0f}" for k in keys) + " µs"

    def pct(x: float) -> str:
        return f"{100 * x:.2f} %"

    ms = lambda d: f"{d['p50'] / 1000:.2f} / {d['p99'] / 1000:.2f} ms"  # noqa: E731
    p99_ratio = fol["period_us"]["p99"] / bare["period_us"]["p99"]
    inter_ratio = fc["interarrival_us"]["p99"] / bc["interarrival_us"]["p99"]
    rows = [
        ["client period p50 / p90 / p99 / p99.9 / max", us(bare["period_us"]), us(fol["period_us"]), f"p99 {p99_ratio:.2f}"],
        ["periods > 2.5 ms / > 4 ms", f"{pct(bare['over_2_5ms'])} / {pct(bare['over_4ms'])}",
         f"{pct(fol['over_2_5ms'])} / {pct(fol['over_4ms'])}", ""],
        ["mean rate", f"{bare['mean_rate_hz']:.1f} Hz", f"{fol['mean_rate_hz']:.1f} Hz", ""],
        ["the follower's step (FDCC + servoJ handed to the client) p50 / p99", "", us(fol["step_us"], ("p50", "p99")), ""],
        ["CPU of a core: the loop's process / ur_rtde's client process", f"{pct(bare['client_cpu'])} (one process)",
         f"{pct(fol['client_cpu'])} / {pct(fol['client_process_cpu'])}", ""],
        ["controller side: setpoint inter-arrival p99", f"{bc['interarrival_us']['p99']:,.0f} µs",
         f"{fc['interarrival_us']['p99']:,.0f} µs", f"{inter_ratio:.2f}"],
        ["controller ticks with a fresh setpoint", pct(bc["fresh_tick_share"]), pct(fc["fresh_tick_share"]), ""],
        ["setpoint latency (client's servoJ to the controller's pickup) p50 / p99", ms(bc["setpoint_latency_us"]),
         ms(fc["setpoint_latency_us"]), ""],
        ["data age at the client's cycle start p50 / p99", ms(bc["data_age_us"]), ms(fc["data_age_us"]), ""],
        ["emulator late ticks per 1,000", f"{bc['late_per_1000_ticks']:g}", f"{fc['late_per_1000_ticks']:g}", ""],
    ]  # fmt: skip
    columns = ["measure", "bare ur_rtde loop", "follower loop", "follower / bare"]
    return {**provenance(command), "tables": {"servoj": {"columns": columns, "rows": rows}}}
