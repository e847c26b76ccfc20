"""`hasten doctor --config CFG [--host H] [--json]`: before a session on hardware, what this machine
can reach, and what is wrong, said plainly.

Each check is a `Check`: `ok`, `fail` or `skip` (not checked here, and why), a detail that names the
thing (address and port, joint, servo id, file, value and its bound) and the values measured:

- `robot_reachable` (each `ur_rtde` follower on this host): the dashboard server (TCP 29999) answers
  with its greeting, the RTDE port (30004) accepts a connection; plain sockets, 2 s each.
- `controller_version`: the dashboard's PolyScope version through the real ur_rtde client; e-Series
  (PolyScope >= 5.0) is required: the follower's servoJ runs at 500 Hz, which ur_rtde and RTDE give
  only on e-Series controllers (a CB3, PolyScope 3.x, runs RTDE at 125 Hz). Robot mode and safety
  status are reported beside it.
- `remote_control`: on (PolyScope >= 5.6, where the mode exists): ur_rtde's control interface
  uploads its script through the controller's script port, which only remote control allows.
- `ft_sensor`: with the control interface, `zeroFtSensor()` succeeds, then the TCP force read over
  0.2 s is below the bounds (mean 5 N / 0.3 Nm, RMS noise 5 N / 0.3 Nm): zeroing removes a constant
  load, so what this catches is a load that changes after zeroing (a hand, a cable pulling, a tool
  not at rest) and a noisy sensor. Then `servoStop()`, `stopScript()`, disconnect. No motion command
  is ever sent (no servoJ, no move): the doctor never moves the robot.
- `joints`: `getActualQ()` within the arm's joint limits (core/robot.py Kinematics, the UR5e model)
  and within `start_tolerance_rad` of the start (`start_q`, or the sim follower's power-on pose of
  the rig's task scene); `tcp_workspace`: the TCP (tool offset `tcp_z_m`) inside the follower's
  safety workspace box.
- `dynamixel_bus` (each `dynamixel` leader on this host): a broadcast ping and a ping of every
  configured id; per servo its model, firmware, operating mode, Current Limit (against the current
  the leader commands at its feedback clip), torque and hardware-error status. Reads only: nothing
  is written to a servo.
- `leader_calibration`: offsets and signs plausible (6 each, signs +-1, offsets finite within one
  turn), and not all offsets zero (that is an uncalibrated leader).
- `zenoh_router`: a client session to the router of this host (`--host`, over loopback as the actors
  connect) or of every host, with the config's security profile (mtls: this host's router identity,
  else an operator's); on a config without [hosts], the endpoints the actors use.
- `clocks`: each reachable host's clock against this machine's, through its router's timestamps
  (`probe_clock`), within `CLOCK_BOUND_MS`.

A step that hangs is cut off: ur_rtde's blocking calls hold the GIL, so the whole ur_rtde session runs
in a child process that is killed after `UR_SESSION_TIMEOUT_S`; Zenoh probes run in a thread.

This module imports only the standard library at the top: the ur_rtde child process imports
nothing else.
"""

from __future__ import annotations

import contextlib
import errno
import math
import re
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from core.config import ActorConfig, LaunchConfig, LeaderParams
    from core.network import Identity

OK, FAIL, SKIP = "ok", "fail", "skip"

DASHBOARD_PORT, RTDE_PORT = 29999, 30004
CONNECT_TIMEOUT_S = 2.0  # a socket's connect and the dashboard's greeting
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

# Dynamixel control table (XM430-W350 and XC330-T288; the rest is in actors/backends/dynamixel.py).
ADDR_FIRMWARE, ADDR_HARDWARE_ERROR = 6, 70
MODEL_NAMES = {1020: "XM430-W350", 1220: "XC330-T288"}
OPERATING_MODES = {0: "current", 1: "velocity", 3: "position", 4: "extended position", 5: "current-based position", 16: "PWM"}
HARDWARE_ERRORS = {0: "input voltage", 2: "overheating", 3: "motor encoder", 4: "electrical shock", 5: "overload"}
MAX_OFFSET_RAD = 2 * math.pi  # a calibration offset beyond one turn is a typo, not a calibration

ZENOH_TIMEOUT_S = 3.0
CLOCK_PROBES = 10
CLOCK_PROBE_WAIT_S = 0.5
# Recordings merge the hosts' wall-clock stamps (each message's header t_ns is taken where it is
# made) and datasets pair a leader reference with the follower state of its 20 ms tick: 5 ms is a
# quarter tick, so merged streams keep their order; it is far below the follower's 80 ms lab watchdog
# (which runs on its own monotonic clock) and far above what NTP or chrony holds on a lab network
# (well under 1 ms), so a synchronised lab passes with margin and an unsynchronised one does not.
CLOCK_BOUND_MS = 5.0


@dataclass
class Check:
    name: str
    status: str  # ok | fail | skip
    detail: str
    target: str = ""  # the actor or host it is about
    values: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "status": self.status, "detail": self.detail, "target": self.target or None, **self.values}


def _r(x: float, digits: int = 4) -> float:
    return round(float(x), digits)


def _fmt_vec(v, digits: int = 3) -> str:
    return "[" + ", ".join(f"{float(x):.{digits}f}" for x in v) + "]"


# --- sockets ------------------------------------------------------------------------------------------
def tcp_connect(host: str, port: int, timeout_s: float = CONNECT_TIMEOUT_S) -> socket.socket:
    """A connected socket, or OSError (ConnectionRefusedError, TimeoutError, ...)."""
    return socket.create_connection((host, port), timeout=timeout_s)


def _why(exc: BaseException) -> str:
    if isinstance(exc, ConnectionRefusedError):
        return "connection refused (nothing listens there)"
    if isinstance(exc, (TimeoutError, socket.timeout)):
        return "no answer (timed out)"
    return f"{type(exc).__name__}: {exc}"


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


# --- the Dynamixel leader ---------------------------------------------------------------------------
def scan_bus(port: str, baudrate: int, ids: tuple[int, ...]) -> dict[str, Any]:
    """A broadcast ping and, per configured id, ping + reads of the control table. Reads only."""
    from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

    from actors.backends.dynamixel import ADDR_CURRENT_LIMIT, ADDR_OPERATING_MODE, ADDR_TORQUE_ENABLE

    if port.startswith("/") and not Path(port).exists():
        return {"error": f"{port}: no such serial port (is the U2D2 plugged in?)"}
    handler = PortHandler(port)
    try:
        opened = handler.openPort()
    except Exception as exc:  # pyserial's SerialException, OSError
        return {"error": f"{port}: cannot open the serial port ({exc})"}
    if not opened:
        return {"error": f"{port}: cannot open the serial port"}
    try:
        if not handler.setBaudRate(baudrate):
            return {"error": f"{port}: cannot set {baudrate} baud"}
        ph = PacketHandler(2.0)
        found, _ = ph.broadcastPing(handler)
        servos: dict[int, dict[str, Any]] = {}
        reads = (
            ("firmware", ADDR_FIRMWARE, 1),
            ("operating_mode", ADDR_OPERATING_MODE, 1),
            ("current_limit", ADDR_CURRENT_LIMIT, 2),
            ("torque_enabled", ADDR_TORQUE_ENABLE, 1),
            ("hardware_error", ADDR_HARDWARE_ERROR, 1),
        )
        for i in ids:
            model, res, _err = ph.ping(handler, i)
            if res != COMM_SUCCESS:
                servos[i] = {"id": i, "answers": False, "error": ph.getTxRxResult(res)}
                continue
            info: dict[str, Any] = {"id": i, "answers": True, "model_number": model}
            for key, addr, size in reads:
                fn = ph.read1ByteTxRx if size == 1 else ph.read2ByteTxRx
                value, res, _err = fn(handler, i, addr)
                info[key] = value if res == COMM_SUCCESS else None
            servos[i] = info
        return {"broadcast": {int(k): list(v) for k, v in found.items()}, "servos": servos}
    finally:
        handler.closePort()


def _hardware_errors(bits: int) -> str:
    return ", ".join(name for bit, name in HARDWARE_ERRORS.items() if bits & (1 << bit)) or f"0x{bits:02x}"


def _group(rows: list[tuple[int, str]]) -> str:
    """[(1, "a"), (2, "a"), (3, "b")] -> "ids 1, 2: a; id 3: b"."""
    groups: dict[str, list[int]] = {}
    for i, text in rows:
        groups.setdefault(text, []).append(i)
    return "; ".join(f"id{'s' if len(ids) > 1 else ''} {', '.join(map(str, ids))}: {text}" for text, ids in groups.items())


def judge_bus(scan: dict, params: LeaderParams, target: str = "") -> Check:
    from actors.backends.dynamixel import MODE_CURRENT, UNITS_PER_NM

    where = f"{params.port} at {params.baudrate} baud"
    if "error" in scan:
        return Check("dynamixel_bus", FAIL, scan["error"], target, {"port": params.port})
    servos, problems, rows = scan["servos"], [], []
    missing = [i for i in params.ids if not servos[i]["answers"]]
    unexpected = sorted(set(scan["broadcast"]) - set(params.ids))
    if missing:
        problems.append(
            "no answer from servo id " + ", ".join(map(str, missing)) + f" (configured ids {list(params.ids)}: cable, power, id?)"
        )
    if unexpected:
        problems.append("unexpected servo id " + ", ".join(map(str, unexpected)) + " on the bus (not in ids)")
    clip = params.feedback.torque_limit_nm
    for k, i in enumerate(params.ids):
        s = servos[i]
        if not s["answers"]:
            continue
        model = s["model_number"]
        s["model"] = MODEL_NAMES.get(model)
        s["joint"] = k
        s["operating_mode_name"] = OPERATING_MODES.get(s["operating_mode"])
        if model not in UNITS_PER_NM:
            problems.append(f"servo {i} (joint {k}): model number {model} is neither XM430-W350 (1020) nor XC330-T288 (1220)")
            continue
        needed = math.ceil(clip[k] * UNITS_PER_NM[model])
        s["current_needed"] = needed
        limit = s["current_limit"]
        if limit is None or s["firmware"] is None or s["operating_mode"] is None:
            problems.append(f"servo {i} (joint {k}): its control table could not be read")
            continue
        if limit < needed:
            problems.append(
                f"servo {i} (joint {k}): Current Limit {limit} (address 38) is below the {needed} units of the"
                f" {clip[k]:g} Nm feedback clip (feedback.torque_limit_nm[{k}])"
            )
        if s["hardware_error"]:
            problems.append(f"servo {i} (joint {k}): hardware error ({_hardware_errors(s['hardware_error'])}): power-cycle it")
        mode = f"{s['operating_mode']} ({s['operating_mode_name'] or 'unknown'})"
        rows.append((i, f"{s['model']}, firmware {s['firmware']}, mode {mode}, Current Limit {limit} >= {needed}"))
    values = {
        "port": params.port,
        "baudrate": params.baudrate,
        "ids": list(params.ids),
        "missing": missing,
        "unexpected": unexpected,
        "servos": [servos[i] for i in params.ids],
    }
    if problems:
        return Check("dynamixel_bus", FAIL, f"{where}: " + "; ".join(problems), target, values)
    return Check(
        "dynamixel_bus",
        OK,
        f"{where}: ids {list(params.ids)} answer, no other id: {_group(rows)} (the leader sets mode {MODE_CURRENT} = current"
        " at start; the limit against the units of its feedback clip)",
        target,
        values,
    )


def judge_calibration(params: LeaderParams, target: str = "") -> Check:
    """The leader's offsets and signs (inline in the config: the leader reads no calibration file)."""
    offsets, signs = list(params.offsets), list(params.signs)
    values = {"offsets": offsets, "signs": signs, "source": "config"}
    problems = []
    if len(offsets) != 6 or len(signs) != 6:
        problems.append(f"expected 6 offsets and 6 signs, got {len(offsets)} and {len(signs)}")
    bad_signs = [k for k, s in enumerate(signs) if s not in (-1, 1)]
    if bad_signs:
        problems.append("signs[" + ", ".join(map(str, bad_signs)) + "] are not +1 or -1")
    bad = [k for k, o in enumerate(offsets) if not (math.isfinite(o) and abs(o) <= MAX_OFFSET_RAD)]
    if bad:
        problems.append(
            "offsets["
            + ", ".join(map(str, bad))
            + f"] = {[offsets[k] for k in bad]} rad are beyond one turn (+-{MAX_OFFSET_RAD:.3f})"
        )
    if offsets and all(o == 0.0 for o in offsets):
        problems.append(f"all 6 offsets are 0: the leader is not calibrated (set actors.{target or '<leader>'}.offsets)")
    where = "actors.{}.offsets/signs".format(target or "leader")
    if problems:
        return Check("leader_calibration", FAIL, f"{where}: " + "; ".join(problems), target, values)
    return Check(
        "leader_calibration",
        OK,
        f"{where}: offsets {_fmt_vec(offsets)} rad, signs {signs} (from the config; the leader reads no calibration file)",
        target,
        values,
    )


def leader_checks(actor: ActorConfig) -> list[Check]:
    p = actor.params
    return [judge_bus(scan_bus(p.port, p.baudrate, p.ids), p, actor.name), judge_calibration(p, actor.name)]


# --- Zenoh ------------------------------------------------------------------------------------------
def _in_thread(fn, timeout_s: float, what: str):
    """fn() on a daemon thread, at most `timeout_s` (a hung Zenoh call is left behind, not waited for)."""
    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["value"] = fn()
        except BaseException as exc:  # re-raised in the caller
            box["error"] = exc

    t = threading.Thread(target=run, daemon=True, name="doctor-zenoh")
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        raise TimeoutError(f"no answer within {timeout_s:g} s while {what}")
    if "error" in box:
        raise box["error"]
    return box["value"]


def parse_endpoint(endpoint: str) -> tuple[str, str, int] | None:
    """'tcp/127.0.0.1:7447' -> ('tcp', '127.0.0.1', 7447); None for what is no IP endpoint."""
    m = re.match(r"^(tcp|tls|quic|udp)/\[?([^\]]+?)\]?:(\d+)(?:[?#].*)?$", endpoint)
    return (m[1], m[2], int(m[3])) if m else None


@dataclass(frozen=True)
class RouterTarget:
    name: str  # a host of [hosts], or the [zenoh] key it comes from
    endpoint: str
    local: bool  # this machine runs it (when it does not answer: can it listen there?)
    listen: tuple[str, int] | None = None  # the address it listens on (local targets)


def router_targets(config: LaunchConfig, host: str | None, every_host: bool) -> list[RouterTarget]:
    """The routers to check: with [hosts], this host's (over loopback, as its actors connect) or, with
    `every_host`, every host's (this host's over loopback, the others at their addresses); without
    [hosts], the endpoints the actors use."""
    from core.network import _endpoint, _proto, local_router

    z = config.zenoh
    if config.hosts:
        out = []
        for name, h in config.hosts.items():
            if name == host:
                out.append(RouterTarget(name, local_router(config, name), True, (h.address, h.router_port)))
            elif every_host or host is None:
                out.append(RouterTarget(name, _endpoint(_proto(config), h.address, h.router_port), False))
        return out
    out = [RouterTarget("zenoh.connect", ep, False) for ep in z.connect]
    if z.embedded_router:
        local = not z.router_host or host is None or host == z.router_host
        parsed = parse_endpoint(z.embedded_router)
        name = f"embedded_router ({z.router_host})" if z.router_host else "embedded_router"
        out.append(RouterTarget(name, z.embedded_router, local, parsed[1:] if parsed else None))
    return out


def zenoh_identity(config: LaunchConfig, host: str | None) -> tuple[Identity | None, str]:
    """Who the doctor is on the rig's network. Open profile: nobody in particular. mtls: this host's
    router identity (its key is on this host; the router role may publish the clock probe), else the
    first operator with credentials here; else None and the files that are missing."""
    from core.network import Identity, ca_path

    z = config.zenoh
    if z.security != "mtls":
        return Identity("operator", "doctor"), "open profile"
    candidates = ([Identity("router", host)] if host in config.hosts else []) + [Identity("operator", o) for o in z.operators]
    missing: list[str] = []
    if not ca_path(z.keys).exists():
        return None, f"{ca_path(z.keys)}: no such file (the lab CA certificate)"
    for ident in candidates:
        absent = [str(p) for p in (ident.cert_path(z.keys), ident.key_path(z.keys)) if not p.exists()]
        if not absent:
            return ident, f"{ident.role} {ident.name}"
        missing += absent
    if not candidates:
        return None, "no identity to connect with: give --host (this host's router key) or name [zenoh] operators"
    return None, "no credentials: " + ", ".join(missing) + ": no such file"


def session_config(config: LaunchConfig, ident: Identity, endpoint: str) -> dict[str, Any]:
    """A client session's Zenoh configuration connecting to `endpoint` only, with the config's
    security profile (mtls: `ident`'s certificate)."""
    from core.network import session_zenoh_config

    if config.hosts:
        cfg = session_zenoh_config(config, ident, next(iter(config.hosts)))
    else:
        cfg = {"scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
    cfg["mode"] = "client"
    cfg["connect"] = {"endpoints": [endpoint]}
    return cfg


def _open(cfg: dict):
    import json

    import zenoh

    return zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))


def probe_router(cfg: dict, timeout_s: float = ZENOH_TIMEOUT_S) -> dict[str, Any]:
    """Open a client session with `cfg`: the router's (or peer's) id. Raises on failure."""

    def go() -> dict[str, Any]:
        session = _open(cfg)
        try:
            info = session.info
            return {"routers": [str(z) for z in info.routers_zid()], "peers": [str(z) for z in info.peers_zid()]}
        finally:
            session.close()

    return _in_thread(go, timeout_s, "opening a client session")


def listen_state(address: str, port: int) -> str | None:
    """None if this machine can listen on address:port now, else why not."""
    with socket.socket(socket.AF_INET6 if ":" in address else socket.AF_INET) as s:
        try:
            s.bind((address, port))
        except OSError as exc:
            if exc.errno == errno.EADDRNOTAVAIL:
                return f"this machine has no address {address}"
            if exc.errno == errno.EADDRINUSE:
                return f"port {port} of {address} is in use by another program"
            return f"cannot listen on {address}:{port}: {exc}"
    return None


def check_router(config: LaunchConfig, ident: Identity, t: RouterTarget) -> tuple[Check, bool]:
    """One router target: (the check, whether a session to it opened)."""
    values: dict[str, Any] = {"endpoint": t.endpoint, "security": config.zenoh.security}
    parsed = parse_endpoint(t.endpoint)
    if parsed is not None and parsed[0] in ("tcp", "tls"):
        try:
            tcp_connect(parsed[1], parsed[2], CONNECT_TIMEOUT_S).close()
        except ConnectionRefusedError:
            runs = "the supervisor starts it (hasten launch" + (f" ... --host {t.name})" if config.hosts else ")")
            if t.local and t.listen is not None:
                why = listen_state(*t.listen)
                if why is not None:
                    return Check("zenoh_router", FAIL, f"nothing listens at {t.endpoint}, and {why}", t.name, values), False
                return Check(
                    "zenoh_router",
                    SKIP,
                    f"no router runs at {t.endpoint} yet: {runs}; {t.listen[0]}:{t.listen[1]} is free",
                    t.name,
                    values,
                ), False
            return Check("zenoh_router", SKIP, f"no router runs at {t.endpoint} yet: {runs}", t.name, values), False
        except OSError as exc:
            return Check("zenoh_router", FAIL, f"{t.endpoint}: {_why(exc)} (network, firewall, address?)", t.name, values), False
    try:
        ids = probe_router(session_config(config, ident, t.endpoint))
    except Exception as exc:  # zenoh.ZError, TimeoutError
        hint = " (is the certificate signed by the lab's CA, named in its ACL?)" if config.zenoh.security == "mtls" else ""
        return Check("zenoh_router", FAIL, f"{t.endpoint}: a client session did not open: {exc}{hint}", t.name, values), False
    values.update(ids)
    if ids["routers"]:
        as_who = f" as {ident.role} {ident.name}" if config.zenoh.security == "mtls" else ""
        return Check("zenoh_router", OK, f"{t.endpoint}: router {ids['routers'][0]} answers{as_who}", t.name, values), True
    if ids["peers"]:
        return Check("zenoh_router", OK, f"{t.endpoint}: a peer answers (no router)", t.name, values), False
    return Check("zenoh_router", FAIL, f"{t.endpoint}: the session opened but sees no router", t.name, values), False


def clock_key(config: LaunchConfig) -> str:
    """Where the clock probe publishes: a verbatim `@` chunk, which no data subscription (the
    recorder's `<ns>/**`) matches, inside what the router role's ACL allows (`<ns>/*/@rpc/**`)."""
    return f"{config.rig.namespace}/doctor/@rpc/clock"


def probe_clock(
    cfg: dict, key: str, probes: int = CLOCK_PROBES, timeout_s: float = ZENOH_TIMEOUT_S
) -> list[tuple[int, int, int]]:
    """(sent, stamped, received) in ns per probe: a Zenoh router stamps a sample that arrives without
    a timestamp with its own clock (HLC, `timestamping.enabled.router`, on by default), so a put from
    one client session seen by a second client session of the same router carries the router's time,
    taken between this machine's send and receive times (one session does not do: its own
    subscriber gets the sample locally, unstamped)."""

    def go() -> list[tuple[int, int, int]]:
        import zenoh

        pub_session, sub_session = _open(cfg), _open(cfg)
        got: list[tuple[bytes, int, int | None]] = []
        cond = threading.Condition()

        def on_sample(sample: zenoh.Sample) -> None:
            now = time.time_ns()
            ts = sample.timestamp
            with cond:
                got.append((sample.payload.to_bytes(), now, None if ts is None else ts.get_time_as_ntp64().as_nanos()))
                cond.notify_all()

        try:
            sub = sub_session.declare_subscriber(key, on_sample)
            pub = pub_session.declare_publisher(key)
            deadline = time.monotonic() + 1.0
            while not pub.matching_status.matching and time.monotonic() < deadline:
                time.sleep(0.01)
            out = []
            for n in range(probes):
                nonce = f"{n}:{time.monotonic_ns()}".encode()
                sent = time.time_ns()
                pub.put(nonce)
                with cond:
                    cond.wait_for(lambda nonce=nonce: any(g[0] == nonce for g in got), CLOCK_PROBE_WAIT_S)
                    hit = next((g for g in got if g[0] == nonce), None)
                if hit is not None and hit[2] is not None:
                    out.append((sent, hit[2], hit[1]))
            sub.undeclare()
            pub.undeclare()
            return out
        finally:
            pub_session.close()
            sub_session.close()

    return _in_thread(go, timeout_s + probes * CLOCK_PROBE_WAIT_S, "probing the router's clock")


def clock_offset(probes: list[tuple[int, int, int]]) -> dict[str, float] | None:
    """The router's clock minus this machine's, from the probe with the shortest round trip:
    offset = stamped - (sent + received) / 2, uncertain by half that round trip."""
    if not probes:
        return None
    sent, stamped, received = min(probes, key=lambda p: p[2] - p[0])
    rtt = received - sent
    return {
        "offset_ms": _r((stamped - (sent + received) / 2) / 1e6, 3),
        "uncertainty_ms": _r(rtt / 2e6, 3),
        "round_trip_ms": _r(rtt / 1e6, 3),
        "probes": len(probes),
    }


def judge_clocks(
    measured: dict[str, dict], unmeasured: dict[str, str], this_host: str | None = None, bound_ms: float = CLOCK_BOUND_MS
) -> Check:
    """The hosts' clocks within `bound_ms` of each other. Each was measured against this machine's;
    `this_host` (the doctor runs on it) counts at offset 0 if its router was not measured. A host
    that could not be measured is named: with the others in time, the check is a skip."""
    values: dict[str, Any] = {"bound_ms": bound_ms, "hosts": measured, "unmeasured": unmeasured}
    parts = [f"{h} {m['offset_ms']:+.2f} ms ± {m['uncertainty_ms']:.2f}" for h, m in measured.items()]
    missing = "; ".join(f"{h} not measured: {w}" for h, w in unmeasured.items())
    if not measured:
        return Check("clocks", SKIP, f"not measured: {missing or 'no router to measure'}", "", values)
    offsets = {h: m["offset_ms"] for h, m in measured.items()}
    if this_host is not None and this_host not in offsets:
        offsets[this_host] = 0.0
    spread = max(offsets.values()) - min(offsets.values())
    values["spread_ms"] = _r(spread, 3)
    problems = []
    coarse = [h for h, m in measured.items() if m["uncertainty_ms"] > bound_ms]
    if coarse:
        problems.append(f"round trip to {', '.join(coarse)} too long to measure to {bound_ms:g} ms")
    if spread > bound_ms:
        hi, lo = max(offsets, key=offsets.get), min(offsets, key=offsets.get)
        problems.append(
            f"{hi} and {lo} are {spread:.2f} ms apart (bound {bound_ms:g} ms): synchronise the hosts' clocks (chrony / NTP)"
        )
    text = ", ".join(parts) + " (against this machine)" + (f"; {missing}" if missing else "")
    if problems:
        return Check("clocks", FAIL, "; ".join(problems) + ": " + text, "", values)
    if unmeasured:
        return Check("clocks", SKIP, f"measured within {bound_ms:g} ms: " + text, "", values)
    return Check("clocks", OK, f"within {bound_ms:g} ms: " + text, "", values)


def zenoh_checks(config: LaunchConfig, host: str | None) -> list[Check]:

    z = config.zenoh
    if not config.hosts and not z.connect and not z.embedded_router:
        why = "no router in this config" + (" (peer mode, multicast scouting)" if z.multicast_scouting else " (peer mode)")
        return [Check("zenoh_router", SKIP, why), Check("clocks", SKIP, "no router in this config")]
    ident, who = zenoh_identity(config, host)
    if ident is None:
        return [
            Check("zenoh_router", FAIL, f"zenoh.keys: {who}", host or "", {"security": z.security}),
            Check("clocks", SKIP, who),
        ]
    checks, reachable = [], {}
    for t in router_targets(config, host, every_host=False):
        check, opened = check_router(config, ident, t)
        checks.append(check)
        if opened:
            reachable[t.name] = t
    # the clocks: every host's router (others at their addresses); without [hosts], the routers above
    clock_targets = router_targets(config, host, every_host=True) if config.hosts else list(reachable.values())
    hosts_run = {a.common.host for a in config.actors.values()}
    if not config.hosts and len(hosts_run) < 2:
        checks.append(Check("clocks", SKIP, f"every actor runs on one host ({next(iter(hosts_run))}): one clock"))
        return checks
    if z.security == "mtls" and ident.role != "router":
        checks.append(
            Check(
                "clocks",
                SKIP,
                f"mtls: {ident.role} {ident.name} may not publish (the ACL); the clock probe needs this host's router"
                " identity: run the doctor with --host H on a host holding router/H.pem",
            )
        )
        return checks
    measured, unmeasured = {}, {}
    key = clock_key(config)
    for t in clock_targets:
        if t.name not in reachable:
            check, opened = check_router(config, ident, t)
            if not opened:
                unmeasured[t.name] = check.detail
                continue
        try:
            result = clock_offset(probe_clock(session_config(config, ident, t.endpoint), key))
        except Exception as exc:  # zenoh.ZError, TimeoutError
            unmeasured[t.name] = f"{t.endpoint}: {exc}"
            continue
        if result is None:
            unmeasured[t.name] = f"{t.endpoint}: no timestamped sample came back (router timestamping off?)"
        else:
            measured[t.name] = result
    checks.append(judge_clocks(measured, unmeasured, host))
    return checks


# --- the whole report -------------------------------------------------------------------------------
def load(config_path: str, host: str | None) -> LaunchConfig:
    """The config, validated (files the actors read are checks here, not config errors)."""
    from core.config import ConfigError, load_config

    config = load_config(config_path, paths=False)
    if host is not None:
        if config.hosts and host not in config.hosts:
            raise ConfigError(f"{config_path}: --host {host!r} is not one of the [hosts] ({', '.join(config.hosts)})")
        hosts_run = sorted({a.common.host for a in config.actors.values()})
        if not config.hosts and host not in hosts_run and host != config.zenoh.router_host:
            raise ConfigError(f"{config_path}: no actor runs on host {host!r} (actors' hosts: {', '.join(hosts_run)})")
    return config


def run_checks(config: LaunchConfig, host: str | None) -> list[Check]:
    actors = config.actors_on(host)
    followers = [a for a in actors if a.kind == "follower" and a.params.backend == "ur_rtde"]
    leaders = [a for a in actors if a.kind == "leader" and a.params.backend == "dynamixel"]
    where = f" on host {host}" if host else ""
    checks: list[Check] = []
    for a in followers:
        checks += robot_checks(config, a)
    if not followers:
        checks.append(Check("robot_reachable", SKIP, f"no follower with backend ur_rtde{where}"))
    for a in leaders:
        checks += leader_checks(a)
    if not leaders:
        checks.append(Check("dynamixel_bus", SKIP, f"no leader with backend dynamixel{where}"))
    checks += zenoh_checks(config, host)
    return checks


def report(config_path: str, host: str | None) -> dict[str, Any]:
    """The doctor's JSON object (raises ConfigError on a bad config)."""
    config = load(config_path, host)
    checks = run_checks(config, host)
    return {
        "ok": not any(c.status == FAIL for c in checks),
        "config": str(config_path),
        "host": host,
        "checks": [c.to_json() for c in checks],
    }


def table(rep: dict[str, Any]) -> str:
    """One line per check: status, name (target), detail; then a summary."""
    lines = [f"hasten doctor: {rep['config']}" + (f", host {rep['host']}" if rep["host"] else "")]
    rows = [(c["status"], c["name"] + (f" [{c['target']}]" if c.get("target") else ""), c["detail"]) for c in rep["checks"]]
    width = max([len(r[1]) for r in rows] + [4])
    for status, name, detail in rows:
        lines.append(f"  {status.upper() if status == FAIL else status:<4}  {name:<{width}}  {detail}")
    failed = [r[1] for r in rows if r[0] == FAIL]
    skipped = sum(r[0] == SKIP for r in rows)
    more = f", {skipped} skipped" if skipped else ""
    lines.append(
        f"{len(failed)} failed: {', '.join(failed)}{more}" if failed else f"nothing failed ({len(rows) - skipped} ok{more})"
    )
    return "\n".join(lines)


def main(config_path: str, host: str | None, as_json: bool) -> int:
    """`hasten doctor`: 0 nothing failed, 1 a check failed, 2 a config error (its message printed)."""
    import sys

    from core.config import ConfigError
    from tools.cli.common import print_json, stdout_to_stderr

    try:
        with stdout_to_stderr(as_json):  # what the SDKs print (dynamixel_sdk, ur_rtde's child process)
            rep = report(config_path, host)
    except ConfigError as exc:
        print(f"hasten doctor: {exc}", file=sys.stderr)
        if as_json:
            print_json({"ok": False, "config": str(config_path), "host": host, "error": str(exc), "checks": []})
        return 2
    with contextlib.suppress(BrokenPipeError):
        print_json(rep) if as_json else print(table(rep))
    return 0 if rep["ok"] else 1
