"""The checks of one `ur_rtde` follower: the controller reachable over plain sockets, then one
ur_rtde session in a child process (dashboard facts, joints, the F/T sensor after zeroing), judged.

No motion command is ever sent. Only the standard library at the top: the child process imports
nothing else."""

from __future__ import annotations

import re
import time
from typing import TYPE_CHECKING, Any

from tools.lab.doctor.check import CONNECT_TIMEOUT_S, FAIL, OK, SKIP, Check, _fmt_vec, _r, _why, tcp_connect

if TYPE_CHECKING:
    from core.config import ActorConfig, LaunchConfig

DASHBOARD_PORT, RTDE_PORT = 29999, 30004
UR_SESSION_TIMEOUT_S = 15.0  # the whole ur_rtde session: dashboard, receive, control script, F/T window
MIN_POLYSCOPE = (5, 0)  # e-Series
REMOTE_CONTROL_SINCE = (5, 6)  # PolyScope versions with a remote-control mode (ur_rtde checks it from here)
UR_RECEIVED = ["actual_q", "actual_TCP_force", "robot_mode", "safety_mode", "runtime_state"]
FT_WINDOW_S = 0.2
# The mean after zeroing: a load that came after it, or a tare taken while something touched. The
# controller's tare keeps the noise of its moment (the sim sensor's 1 N per axis: up to ~3 N), which
# the follower's own 0.2 s average removes (actors/backends/ur_rtde.py TARE_S): only more is a fault.
FT_BIAS_N, FT_BIAS_NM = 5.0, 0.3
# RMS about that mean (all three axes together): a noisy sensor. The e-Series' built-in sensor is
# specified to a few newtons (shared/notes/ur5e.md); the sim's 1 N per axis reads 1.7 N here.
FT_NOISE_N, FT_NOISE_NM = 5.0, 0.3
ROBOT_MODE_RUNNING = "RUNNING"
SAFETY_NORMAL = "NORMAL"


def robot_reachable(ip: str, target: str = "", timeout_s: float = CONNECT_TIMEOUT_S) -> Check:
    """The dashboard server answers with its greeting and the RTDE port accepts a connection."""
    values: dict[str, Any] = {"robot_ip": ip}
    try:
        with tcp_connect(ip, DASHBOARD_PORT, timeout_s) as s:
            s.settimeout(timeout_s)
            greeting = b""
            while not greeting.endswith(b"\n") and len(greeting) < 256:
                chunk = s.recv(256)
                if not chunk:
                    break
                greeting += chunk
    except OSError as exc:
        return Check("robot_reachable", FAIL, f"{ip}:{DASHBOARD_PORT} (dashboard server): {_why(exc)}", target, values)
    text = greeting.decode(errors="replace").strip()
    values["greeting"] = text
    if not text:
        return Check(
            "robot_reachable", FAIL, f"{ip}:{DASHBOARD_PORT} (dashboard server) accepted but sent no greeting", target, values
        )
    try:
        tcp_connect(ip, RTDE_PORT, timeout_s).close()
    except OSError as exc:
        return Check("robot_reachable", FAIL, f"{ip}:{RTDE_PORT} (RTDE): {_why(exc)}", target, values)
    return Check(
        "robot_reachable", OK, f"{ip}: dashboard {DASHBOARD_PORT} answers {text!r}, RTDE {RTDE_PORT} accepts", target, values
    )


# --- the ur_rtde session (in a child process) ---------------------------------------------------------
def parse_version(text: str) -> tuple[int, ...] | None:
    """'5.15.0.0' or 'URSoftware 5.15.0.0 (Jan 01 2024)' -> (5, 15, 0, 0)."""
    m = re.search(r"(\d+)\.(\d+)(?:\.(\d+))?(?:\.(\d+))?", text or "")
    return tuple(int(g) for g in m.groups() if g is not None) if m else None


def _mode_word(text: str) -> str:
    """'Robotmode: RUNNING' -> 'RUNNING'."""
    return (text or "").split(":")[-1].strip()


def control_refused(dashboard: dict) -> str | None:
    """Why the doctor does not open the control interface (upload ur_rtde's script), or None."""
    version = parse_version(dashboard.get("polyscope", ""))
    if version is None or version[:2] < MIN_POLYSCOPE:
        return f"PolyScope {dashboard.get('polyscope')!r} is not an e-Series controller"
    if version[:2] >= REMOTE_CONTROL_SINCE and not dashboard.get("remote_control"):
        return "remote control is off (the control script cannot be uploaded)"
    if _mode_word(dashboard.get("robot_mode", "")) != ROBOT_MODE_RUNNING:
        return f"the robot is not running ({dashboard.get('robot_mode')!r}: power it on and release the brakes)"
    if _mode_word(dashboard.get("safety_status", "")) != SAFETY_NORMAL:
        return f"the safety status is {dashboard.get('safety_status')!r} (clear it on the teach pendant)"
    return None


def _ur_session(conn, ip: str, window_s: float) -> None:
    """In a child process: dashboard facts, the receive interface's joints, and, when the controller
    allows it, the control interface for zeroFtSensor and a window of TCP force. Sends
    (step, values) after each step, so a hang later leaves the earlier steps' results."""
    step = "import"
    try:
        import dashboard_client
        import rtde_control
        import rtde_receive

        step = "dashboard"
        db = dashboard_client.DashboardClient(ip)
        db.connect()
        version_text = db.polyscopeVersion()
        version = parse_version(version_text) or (0,)
        recent = version[:2] >= REMOTE_CONTROL_SINCE  # the dashboard answers these from 5.6 on
        info = {
            "polyscope": version_text,
            "serial_number": db.getSerialNumber() if recent else None,
            "remote_control": db.isInRemoteControl() if recent else None,
            "robot_mode": db.robotmode(),
            "safety_status": db.safetystatus(),
        }
        db.disconnect()
        conn.send(("dashboard", info))
        step = "receive"
        recv = rtde_receive.RTDEReceiveInterface(ip, 500.0, UR_RECEIVED)
        conn.send(("receive", {"q": list(recv.getActualQ()), "runtime_state": recv.getRuntimeState()}))
        refused = control_refused(info)
        if refused is None:
            step = "control"
            ctrl = rtde_control.RTDEControlInterface(ip, 500.0)
            try:
                zeroed = bool(ctrl.zeroFtSensor())
                samples = []
                if zeroed:
                    end = time.monotonic() + window_s
                    while time.monotonic() < end:
                        samples.append(list(recv.getActualTCPForce()))
                        time.sleep(0.002)
                conn.send(("ft", {"zeroed": zeroed, "samples": samples}))
            finally:
                try:
                    ctrl.servoStop()
                    ctrl.stopScript()
                finally:
                    ctrl.disconnect()
        recv.disconnect()
        conn.send(("done", {}))
    except Exception as exc:  # the parent reports it against the step
        conn.send(("error", {"step": step, "error": f"{type(exc).__name__}: {exc}"}))


STEP_WHAT = {
    "import": "importing ur_rtde",
    "dashboard": "asking the dashboard server (ur_rtde DashboardClient)",
    "receive": "opening the RTDE receive interface",
    "control": "opening the RTDE control interface (uploading its script) and zeroing the F/T sensor",
}


def ur_session(ip: str, window_s: float | None = None, timeout_s: float | None = None) -> dict[str, dict]:
    """Run `_ur_session` in a child process; its steps' values by name, plus "error" (what failed and
    where) or "timeout" (the step it hung in: the child is killed). Defaults: FT_WINDOW_S and
    UR_SESSION_TIMEOUT_S."""
    import multiprocessing as mp

    window_s = FT_WINDOW_S if window_s is None else window_s
    timeout_s = UR_SESSION_TIMEOUT_S if timeout_s is None else timeout_s
    ctx = mp.get_context("spawn")  # never fork a process that runs Zenoh's threads
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_ur_session, args=(child, ip, window_s), daemon=True, name="doctor-ur-rtde")
    proc.start()
    child.close()
    steps: dict[str, dict] = {}
    order = ["dashboard", "receive", "ft", "done"]
    deadline = time.monotonic() + timeout_s
    try:
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not parent.poll(left):
                pending = next(s for s in order if s not in steps)
                step = {"ft": "control", "done": "control"}.get(pending, pending)
                steps["timeout"] = {"step": step, "timeout_s": timeout_s}
                break
            try:
                name, values = parent.recv()
            except EOFError:
                steps["error"] = {"step": "?", "error": f"the ur_rtde process exited (code {proc.exitcode})"}
                break
            steps[name] = values
            if name in ("done", "error"):
                break
    finally:
        proc.join(timeout=0.0 if "timeout" in steps else 2.0)  # a hung ur_rtde call: killed at once
        if proc.is_alive():
            proc.kill()
            proc.join(timeout=2.0)
        parent.close()
    return steps


def _step_failure(steps: dict, step: str, ip: str) -> str | None:
    """The session's failure at `step` in words, or None."""
    if steps.get("timeout", {}).get("step") == step:
        return f"{ip}: no answer within {steps['timeout']['timeout_s']:g} s while {STEP_WHAT[step]}"
    if steps.get("error", {}).get("step") == step:
        return f"{ip}: {STEP_WHAT[step]} failed: {steps['error']['error']}"
    return None


def judge_version(dashboard: dict, ip: str, target: str = "") -> Check:
    text = dashboard.get("polyscope", "")
    version = parse_version(text)
    values = {k: dashboard.get(k) for k in ("polyscope", "serial_number", "robot_mode", "safety_status")}
    values["min_polyscope"] = ".".join(map(str, MIN_POLYSCOPE))
    state = f"robot mode {_mode_word(dashboard.get('robot_mode', ''))}, safety {_mode_word(dashboard.get('safety_status', ''))}"
    if version is None:
        return Check("controller_version", FAIL, f"{ip}: unreadable PolyScope version {text!r}", target, values)
    need = ".".join(map(str, MIN_POLYSCOPE))
    if version[:2] < MIN_POLYSCOPE:
        return Check(
            "controller_version",
            FAIL,
            f"{ip}: PolyScope {text} is below {need}: an e-Series controller is needed (the follower's servoJ runs at"
            " 500 Hz, which RTDE gives on e-Series only; a CB3 runs at 125 Hz)",
            target,
            values,
        )
    serial = f", serial {dashboard['serial_number']}" if dashboard.get("serial_number") else ""
    return Check("controller_version", OK, f"{ip}: PolyScope {text} (e-Series, >= {need}){serial}; {state}", target, values)


def judge_remote(dashboard: dict, ip: str, target: str = "") -> Check:
    version = parse_version(dashboard.get("polyscope", "")) or (0,)
    since = ".".join(map(str, REMOTE_CONTROL_SINCE))
    values = {"remote_control": dashboard.get("remote_control")}
    if version[:2] < MIN_POLYSCOPE:
        return Check("remote_control", SKIP, f"{ip}: not an e-Series controller", target, values)
    if version[:2] < REMOTE_CONTROL_SINCE:
        return Check(
            "remote_control",
            SKIP,
            f"{ip}: PolyScope {dashboard.get('polyscope')} < {since} has no remote-control mode",
            target,
            values,
        )
    if not dashboard.get("remote_control"):
        return Check(
            "remote_control",
            FAIL,
            f"{ip}: remote control is off: ur_rtde's control interface cannot upload its script"
            " (teach pendant: Settings > System > Remote Control > Enable, then switch to Remote)",
            target,
            values,
        )
    return Check("remote_control", OK, f"{ip}: remote control is on", target, values)


def judge_ft(zeroed: bool, samples: list, ip: str, target: str = "") -> Check:
    """zeroFtSensor() succeeded and the force after it is small and quiet."""
    import numpy as np

    if not zeroed:
        return Check(
            "ft_sensor",
            FAIL,
            f"{ip}: zeroFtSensor() returned False (is the control script running, the arm out of a protective stop?)",
            target,
            {"zeroed": False},
        )
    w = np.asarray(samples, float).reshape(-1, 6)
    if len(w) == 0:
        return Check("ft_sensor", FAIL, f"{ip}: no TCP force read after zeroing", target, {"zeroed": True})
    mean_f, mean_t = w[:, :3].mean(axis=0), w[:, 3:].mean(axis=0)
    bias_n, bias_nm = float(np.linalg.norm(mean_f)), float(np.linalg.norm(mean_t))
    noise_n = float(np.sqrt(np.mean(np.sum((w[:, :3] - mean_f) ** 2, axis=1))))
    noise_nm = float(np.sqrt(np.mean(np.sum((w[:, 3:] - mean_t) ** 2, axis=1))))
    values = {
        "zeroed": True,
        "samples": len(w),
        "force_n": _r(bias_n),
        "torque_nm": _r(bias_nm),
        "force_noise_n": _r(noise_n),
        "torque_noise_nm": _r(noise_nm),
        "mean_wrench": [_r(x) for x in np.concatenate([mean_f, mean_t])],
        "bounds": {"force_n": FT_BIAS_N, "torque_nm": FT_BIAS_NM, "force_noise_n": FT_NOISE_N, "torque_noise_nm": FT_NOISE_NM},
    }
    problems = []
    if bias_n > FT_BIAS_N:
        problems.append(f"force {bias_n:.2f} N after zeroing (bound {FT_BIAS_N:g} N; is something touching or pulling the tool?)")
    if bias_nm > FT_BIAS_NM:
        problems.append(f"torque {bias_nm:.3f} Nm after zeroing (bound {FT_BIAS_NM:g} Nm)")
    if noise_n > FT_NOISE_N:
        problems.append(f"force noise {noise_n:.2f} N RMS (bound {FT_NOISE_N:g} N)")
    if noise_nm > FT_NOISE_NM:
        problems.append(f"torque noise {noise_nm:.3f} Nm RMS (bound {FT_NOISE_NM:g} Nm)")
    window = f"over {len(w)} readings"
    if problems:
        return Check("ft_sensor", FAIL, f"{ip}: " + "; ".join(problems) + f" ({window})", target, values)
    return Check(
        "ft_sensor",
        OK,
        f"{ip}: zeroed; then {bias_n:.2f} N / {bias_nm:.3f} Nm, noise {noise_n:.2f} N / {noise_nm:.3f} Nm RMS {window}"
        f" (bounds {FT_BIAS_N:g} N / {FT_BIAS_NM:g} Nm)",
        target,
        values,
    )


def judge_joints(q, lower, upper, start, tolerance_rad: float, start_from: str, target: str = "") -> Check:
    """Every joint within its limits and within `tolerance_rad` of the start."""
    from core.robot import JOINT_NAMES

    problems = []
    for k, name in enumerate(JOINT_NAMES):
        if not (lower[k] <= q[k] <= upper[k]):
            problems.append(f"joint {k} ({name}) at {q[k]:.3f} rad is outside its limits {lower[k]:.3f}..{upper[k]:.3f}")
    for k, name in enumerate(JOINT_NAMES):
        d = float(q[k] - start[k])
        if abs(d) > tolerance_rad:
            problems.append(
                f"joint {k} ({name}) at {q[k]:.3f} rad is {abs(d):.3f} rad from the start {start[k]:.3f}"
                f" (tolerance {tolerance_rad:g} rad)"
            )
    dev = [abs(float(a - b)) for a, b in zip(q, start, strict=True)]
    values = {
        "q": [_r(x) for x in q],
        "start_q": [_r(x) for x in start],
        "start_from": start_from,
        "max_deviation_rad": _r(max(dev)),
        "tolerance_rad": tolerance_rad,
    }
    if problems:
        return Check("joints", FAIL, "; ".join(problems) + f"; the start is {start_from}", target, values)
    worst = int(max(range(6), key=lambda k: dev[k]))
    return Check(
        "joints",
        OK,
        f"all 6 within their limits and within {tolerance_rad:g} rad of the start ({start_from});"
        f" largest: joint {worst} ({JOINT_NAMES[worst]}) {dev[worst]:.3f} rad",
        target,
        values,
    )


def judge_workspace(p, lo, hi, tcp_z_m: float, target: str = "") -> Check:
    axes = "xyz"
    values = {"tcp_m": [_r(x) for x in p], "workspace_min": list(lo), "workspace_max": list(hi), "tcp_z_m": tcp_z_m}
    out = [
        f"{axes[i]} {p[i]:.3f} m {'<' if p[i] < lo[i] else '>'} {lo[i] if p[i] < lo[i] else hi[i]:g}"
        for i in range(3)
        if not (lo[i] <= p[i] <= hi[i])
    ]
    box = f"{_fmt_vec(lo, 2)}..{_fmt_vec(hi, 2)} m"
    if out:
        return Check(
            "tcp_workspace",
            FAIL,
            f"the TCP at {_fmt_vec(p)} m is outside the safety workspace box {box}: {', '.join(out)}",
            target,
            values,
        )
    return Check("tcp_workspace", OK, f"the TCP at {_fmt_vec(p)} m is inside the safety workspace box {box}", target, values)


def start_pose(config: LaunchConfig, params, name: str = "follower") -> tuple[list[float], str]:
    """The joints a session starts from: `start_q`, or the sim follower's power-on pose of the rig's
    task scene; and where it came from, in words."""
    if params.start_q:
        return list(params.start_q), f"actors.{name}.start_q"
    from core.sim.plant import power_on_q, scene_for

    rig = config.rig
    scene = scene_for(rig.task, rig.offset, rig.rig_profile())
    return [float(x) for x in power_on_q(scene)], f"the sim follower's power-on pose of {rig.task}"


def robot_checks(config: LaunchConfig, actor: ActorConfig) -> list[Check]:
    """Every check of one ur_rtde follower, in order; a check its prerequisite failed is skipped."""
    import numpy as np

    params = actor.params
    ip, name = params.robot_ip, actor.name
    names = ("controller_version", "remote_control", "ft_sensor", "joints", "tcp_workspace")
    reach = robot_reachable(ip, name)
    if reach.status != OK:
        return [reach] + [Check(n, SKIP, f"{ip} is not reachable", name) for n in names]
    steps = ur_session(ip)
    out = [reach]
    dash = steps.get("dashboard")
    if dash is None:
        why = _step_failure(steps, "dashboard", ip) or _step_failure(steps, "import", ip) or f"{ip}: {steps}"
        return (
            out
            + [Check("controller_version", FAIL, why, name)]
            + [Check(n, SKIP, "no dashboard answer", name) for n in names[1:]]
        )
    out += [judge_version(dash, ip, name), judge_remote(dash, ip, name)]
    # F/T
    refused = control_refused(dash)
    if "ft" in steps:
        out.append(judge_ft(steps["ft"]["zeroed"], steps["ft"]["samples"], ip, name))
    elif refused is not None:
        out.append(Check("ft_sensor", FAIL, f"{ip}: not checked: {refused}", name))
    else:
        out.append(Check("ft_sensor", FAIL, _step_failure(steps, "control", ip) or f"{ip}: no F/T reading", name))
    # joints and the TCP
    recv = steps.get("receive")
    if recv is None:
        why = _step_failure(steps, "receive", ip) or f"{ip}: no joint positions"
        return out + [Check("joints", FAIL, why, name), Check("tcp_workspace", SKIP, "no joint positions", name)]
    from actors.backends.ur_rtde import ur_tool_offset
    from core.robot import Kinematics

    q = np.array(recv["q"], float)
    kin = Kinematics(ur_tool_offset(params.tcp_z_m))
    start, start_from = start_pose(config, params, name)
    out.append(judge_joints(q, kin.lower, kin.upper, start, params.start_tolerance_rad, start_from, name))
    p = kin.fk(q).translation
    out.append(judge_workspace(p, params.safety.workspace_min, params.safety.workspace_max, params.tcp_z_m, name))
    return out
