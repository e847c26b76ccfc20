"""A UR e-Series controller emulator whose robot is the project's simulated UR5e.

The real `ur_rtde` client (SDU, PyPI `ur-rtde`) talks to it as to a controller: RTDE on 30004, the
dashboard server on 29999 and the script port 30003, on any loopback address (ur_rtde 1.6 has no
port argument, so tests run each emulator on its own 127.x.y.z address at the standard ports).

- RTDE (protocol 2): big-endian packets `uint16 size, uint8 type, payload`; `V` protocol version,
  `v` controller version, `O`/`I` output/input recipes (the types of the names the controller knows,
  `NOT_FOUND` for the rest; `IN_USE` for an input another connection owns), `S`/`P` start/pause, `U`
  data both ways, `M` text. Several clients at once, each at its own frequency (a divisor of 500 Hz).
- A sender thread steps the simulated arm at 500 Hz on an absolute schedule (drift-free; a late tick
  is caught up, physics and all, and counted) and sends each started client its data package.
- The script port accepts the control script ur_rtde uploads and emulates what that script does:
  its main loop runs once per 2 ms tick (URScript's `sync()`), reads the command id from
  `input_int_register_0` and answers on `output_int_register_0` (1 ready, 2 done with the command;
  the client's 0 clears), with realtime commands (servoJ, ...) answered ready at once. Registers are
  keyed by name, so the client's recipe numbering does not matter. Commands not emulated stop the
  program (as a URScript runtime error would), and are listed in `unsupported_commands`.
- The dashboard subset the client calls (PolyscopeVersion, get serial number, is in remote control,
  stop, play, running, programState, robotmode, safetystatus, unlock protective stop, ...).
- Robot and safety status bits, runtime state (2 = playing), and fault injection: protective stop,
  emergency stop, the program stopped, connections dropped, one late package.

The robot: `SimArm` of core/sim (the scene, servo model and F/T sensor of the sim backend, rig
profile "ideal" by default), started at the sim follower's power-on pose. `actual_TCP_force` is the
sim sensor's wrench rotated into base axes (TCP = flange, as the backend expects), less the offset
taken by `zero_ftsensor()`; `actual_TCP_pose` is the flange pose of the project's kinematics.

    python -m tools.emulators.ur --host 127.0.0.1       # serves until Ctrl-C
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import socket
import struct
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT = 30004, 29999, 30003
RATE_HZ = 500
DT = 1.0 / RATE_HZ
CONTROLLER_VERSION = (5, 15, 0, 0)  # major, minor, bugfix, build (e-Series, PolyScope 5.15)
SERIAL_NUMBER = "20235500001"
MAX_CATCH_UP_TICKS = 10  # a tick later than this many periods is dropped from the schedule instead

# RTDE packet types
V, CTRL_VERSION, TEXT, DATA, SETUP_OUT, SETUP_IN, START, PAUSE = (ord(c) for c in "VvMUOISP")

# Runtime states, robot modes, safety modes and status bits (UR's RTDE guide).
RUNTIME_STOPPED, RUNTIME_PLAYING, RUNTIME_PAUSED = 1, 2, 4
ROBOT_MODE_RUNNING = 7
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP, SAFETY_ROBOT_EMERGENCY_STOP = 1, 3, 7
ROBOT_POWER_ON, ROBOT_PROGRAM_RUNNING = 1 << 0, 1 << 1
SAFETY_BIT_NORMAL, SAFETY_BIT_PROTECTIVE, SAFETY_BIT_ROBOT_ESTOP, SAFETY_BIT_ESTOP = 1 << 0, 1 << 2, 1 << 6, 1 << 7
JOINT_MODE_RUNNING = 253

# Control script command ids (ur_rtde's rtde_control.script).
CMD_NONE, CMD_ZERO_FT, CMD_SERVOJ, CMD_SERVO_STOP, CMD_SPEED_STOP, CMD_STOP_SCRIPT = 0, 8, 11, 16, 15, 255
CMD_PROTECTIVE_STOP = 31
REALTIME_CMDS = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58})  # the script's "process and signal ready"
SCRIPT_STATE_READY, SCRIPT_STATE_DONE = 1, 2

# RTDE type name -> (struct code, count)
TYPES = {
    "VECTOR6D": ("d", 6),
    "VECTOR3D": ("d", 3),
    "DOUBLE": ("d", 1),
    "INT32": ("i", 1),
    "UINT32": ("I", 1),
    "UINT64": ("Q", 1),
    "VECTOR6INT32": ("i", 6),
    "VECTOR6UINT32": ("I", 6),
    "BOOL": ("?", 1),
    "UINT8": ("B", 1),
}


def _output_types() -> dict[str, str]:
    t = dict.fromkeys(
        [
            "target_q", "target_qd", "target_qdd", "target_current", "target_moment", "actual_q", "actual_qd",
            "actual_current", "joint_control_output", "actual_TCP_pose", "actual_TCP_speed", "actual_TCP_force",
            "target_TCP_pose", "target_TCP_speed", "joint_temperatures", "actual_joint_voltage", "ft_raw_wrench",
            "payload_inertia", "actual_current_window", "target_current_window",
        ],
        "VECTOR6D",
    )  # fmt: skip
    t.update(dict.fromkeys(["actual_tool_accelerometer", "elbow_position", "elbow_velocity", "payload_cog"], "VECTOR3D"))
    t.update(
        dict.fromkeys(
            [
                "timestamp", "actual_execution_time", "speed_scaling", "target_speed_fraction", "actual_momentum",
                "actual_main_voltage", "actual_robot_voltage", "actual_robot_current", "standard_analog_input0",
                "standard_analog_input1", "standard_analog_output0", "standard_analog_output1", "io_current",
                "tool_analog_input0", "tool_analog_input1", "tool_output_current", "tool_temperature",
                "tcp_force_scalar", "payload", "actual_robot_energy_consumed",
            ],
            "DOUBLE",
        )
    )  # fmt: skip
    t.update(dict.fromkeys(["robot_mode", "safety_mode", "safety_status", "tool_output_voltage"], "INT32"))
    t.update(
        dict.fromkeys(
            [
                "runtime_state", "robot_status_bits", "safety_status_bits", "analog_io_types", "tool_mode",
                "tool_analog_input_types", "output_bit_registers0_to_31", "output_bit_registers32_to_63",
                "input_bit_registers0_to_31", "input_bit_registers32_to_63", "script_control_line",
            ],
            "UINT32",
        )
    )  # fmt: skip
    t.update(dict.fromkeys(["actual_digital_input_bits", "actual_digital_output_bits"], "UINT64"))
    t["joint_mode"] = "VECTOR6INT32"
    for i in range(48):
        t[f"output_int_register_{i}"] = t[f"input_int_register_{i}"] = "INT32"
        t[f"output_double_register_{i}"] = t[f"input_double_register_{i}"] = "DOUBLE"
    return t


OUTPUT_TYPES = _output_types()

INPUT_TYPES: dict[str, str] = {
    "speed_slider_mask": "UINT32",
    "speed_slider_fraction": "DOUBLE",
    "standard_digital_output_mask": "UINT8",
    "standard_digital_output": "UINT8",
    "configurable_digital_output_mask": "UINT8",
    "configurable_digital_output": "UINT8",
    "tool_digital_output_mask": "UINT8",
    "tool_digital_output": "UINT8",
    "standard_analog_output_mask": "UINT8",
    "standard_analog_output_type": "UINT8",
    "standard_analog_output_0": "DOUBLE",
    "standard_analog_output_1": "DOUBLE",
    "input_bit_registers0_to_31": "UINT32",
    "input_bit_registers32_to_63": "UINT32",
    "external_force_torque": "VECTOR6D",
}
for _i in range(48):
    INPUT_TYPES[f"input_int_register_{_i}"] = "INT32"
    INPUT_TYPES[f"input_double_register_{_i}"] = "DOUBLE"


def _fmt(types: list[str]) -> str:
    return ">B" + "".join(str(n) + c if n > 1 else c for c, n in (TYPES[t] for t in types))


def packet(kind: int, payload: bytes = b"") -> bytes:
    return struct.pack(">HB", 3 + len(payload), kind) + payload


def _recv_exact(sock: socket.socket, n: int) -> bytes | None:
    buf = bytearray()
    while len(buf) < n:
        chunk = sock.recv(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return bytes(buf)


@dataclass
class _RtdeClient:
    sock: socket.socket
    addr: tuple
    send_lock: threading.Lock = field(default_factory=threading.Lock)
    out_names: list[str] = field(default_factory=list)
    out_fmt: str = ">B"
    out_recipe: int = 0
    every: int = 1  # send every n-th tick (500 Hz / frequency)
    started: bool = False
    next_recipe: int = 1
    in_recipes: dict[int, tuple[list[str], str]] = field(default_factory=dict)
    owned_inputs: set[str] = field(default_factory=set)
    alive: bool = True

    def send(self, data: bytes) -> None:
        with self.send_lock:
            self.sock.sendall(data)


class UrEmulator:
    """An emulated UR e-Series controller (see the module docstring). `start()` / `stop()`, or use
    it as a context manager. Everything a test inspects or injects goes through its methods."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        task: str = "flat-erase",
        profile: str = "ideal",
        noise=None,
        rtde_port: int = RTDE_PORT,
        dashboard_port: int = DASHBOARD_PORT,
        script_port: int = SCRIPT_PORT,
        controller_version: tuple[int, int, int, int] = CONTROLLER_VERSION,
        remote_control: bool = True,
        verbose: bool = False,
    ) -> None:
        from core.robot import Kinematics
        from core.sim.plant import arm_for, power_on_q
        from core.sim.profile import get_profile

        self.host = host
        self.ports = {"rtde": rtde_port, "dashboard": dashboard_port, "script": script_port}
        self.controller_version = controller_version
        self.remote_control = remote_control
        self.verbose = verbose
        self.sim = arm_for(task, (0.0, 0.0), get_profile(profile), noise)
        self.q0 = power_on_q(self.sim.scene)
        self.sim.reset(self.q0)
        self.kin = Kinematics()
        self._lock = threading.RLock()  # the sim, registers and robot state
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._servers: list[socket.socket] = []
        self._clients: list[_RtdeClient] = []
        self._other_socks: list[socket.socket] = []
        # registers, by name
        self.inputs: dict[str, object] = {n: 0 for n in INPUT_TYPES}
        self.inputs["external_force_torque"] = [0.0] * 6
        self.outputs: dict[str, float | int] = {}
        for i in range(48):
            self.outputs[f"output_int_register_{i}"] = 0
            self.outputs[f"output_double_register_{i}"] = 0.0
        self._input_owner: dict[str, _RtdeClient] = {}
        # robot state
        self.runtime_state = RUNTIME_STOPPED
        self.safety_mode = SAFETY_NORMAL
        self.safety_bits = SAFETY_BIT_NORMAL
        self.script_text = ""
        self.script_uploads = 0  # programs received on the script port
        self.program_stopped_at_s: float | None = None
        self.reg_offset_int = 0
        self.reg_offset_float = 0
        self._executing_cmd = False
        self.servoing = False
        self.servo_target = self.q0.copy()
        self.servo_params = (DT, 0.1, 300.0)  # time, lookahead, gain of the last servoJ
        self.hold_q = self.q0.copy()
        self.ft_offset = np.zeros(6)  # sensor frame, taken by zero_ftsensor()
        self.commands: Counter[int] = Counter()  # command ids the script processed
        self.unsupported_commands: list[int] = []
        self.text_messages: list[str] = []
        # wall time of each new servoJ package (the last 10 minutes: a serving emulator must not grow)
        self.servoj_times: deque[float] = deque(maxlen=RATE_HZ * 600)
        # timing
        self.tick = 0
        self.late_ticks = 0
        self.dropped_ticks = 0
        self._delay_once = 0.0
        self.sim_time = 0.0
        self._t_start = 0.0
        self._state: dict[str, object] = {}

    # --- lifecycle -------------------------------------------------------------------------------
    def __enter__(self) -> UrEmulator:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        for name, handler in (("rtde", self._serve_rtde), ("dashboard", self._serve_dashboard), ("script", self._serve_script)):
            srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                srv.bind((self.host, self.ports[name]))
            except OSError:
                srv.close()
                self.stop()
                raise
            srv.listen(8)
            self._servers.append(srv)
            self._spawn(self._accept_loop, srv, handler)
        with self._lock:
            self._update_state()
        self._spawn(self._sender)

    def stop(self) -> None:
        self._stop.set()
        for s in self._servers:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()
        self.drop_connections()
        for s in list(self._other_socks):
            _close(s)
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        self._servers.clear()

    def _spawn(self, target, *args) -> None:
        t = threading.Thread(target=target, args=args, daemon=True, name=f"ur-emu-{target.__name__}")
        self._threads.append(t)
        t.start()

    def _accept_loop(self, srv: socket.socket, handler) -> None:
        while not self._stop.is_set():
            try:
                conn, addr = srv.accept()
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._spawn(handler, conn, addr)

    def _log(self, msg: str) -> None:
        if self.verbose:
            print(f"[ur_emulator] {msg}", flush=True)

    # --- what a test reads -----------------------------------------------------------------------
    def output_recipes(self) -> list[list[str]]:
        """The output variables each connected RTDE client asked for (its recipe)."""
        return [list(c.out_names) for c in list(self._clients) if c.alive and c.out_names]

    def q(self) -> np.ndarray:
        with self._lock:
            return self.sim.q()

    def wrench_base(self) -> np.ndarray:
        """What `actual_TCP_force` reports now (the last tick's value)."""
        with self._lock:
            return np.array(self._state["actual_TCP_force"])

    @property
    def program_running(self) -> bool:
        return self.runtime_state == RUNTIME_PLAYING

    def script_state(self) -> int:
        return int(self.outputs[f"output_int_register_{self.reg_offset_int}"])

    def push_tool(self, force_world: np.ndarray | None, torque_world: np.ndarray | None = None) -> None:
        """An external force (and torque) on the tool, world axes, until called with None."""
        with self._lock:
            body = self.sim._tool_body
            if force_world is None:
                self.sim.data.xfrc_applied[body] = 0.0
            else:
                tq = np.zeros(3) if torque_world is None else np.asarray(torque_world, float)
                self.sim.data.xfrc_applied[body] = np.concatenate([np.asarray(force_world, float), tq])

    # --- fault injection -------------------------------------------------------------------------
    def protective_stop(self) -> None:
        """A protective stop: the arm holds where it is, the program stops, safety bits say so."""
        with self._lock:
            self.safety_mode = SAFETY_PROTECTIVE_STOP
            self.safety_bits = SAFETY_BIT_PROTECTIVE
            self._halt_program()

    def emergency_stop(self) -> None:
        with self._lock:
            self.safety_mode = SAFETY_ROBOT_EMERGENCY_STOP
            self.safety_bits = SAFETY_BIT_ROBOT_ESTOP | SAFETY_BIT_ESTOP
            self._halt_program()

    def clear_safety(self) -> None:
        """What `unlock protective stop` (or releasing the e-stop and powering on) does."""
        with self._lock:
            self.safety_mode = SAFETY_NORMAL
            self.safety_bits = SAFETY_BIT_NORMAL

    def stop_program(self) -> None:
        """The controller stops the program (as the Stop button, or a runtime error)."""
        with self._lock:
            self._halt_program()

    def drop_connections(self) -> None:
        """Close every RTDE connection (a cable pulled for a moment)."""
        for c in list(self._clients):
            c.alive = False
            _close(c.sock)

    def delay_next_package(self, seconds: float) -> None:
        """The next data package goes out `seconds` late (the schedule then catches up)."""
        self._delay_once = float(seconds)

    # --- the control script ----------------------------------------------------------------------
    def _load_script(self, text: str) -> None:
        with self._lock:
            self.script_text = text
            m = re.search(r"reg_offset_int\s*=\s*(\d+)", text)
            self.reg_offset_int = int(m.group(1)) if m else 0
            m = re.search(r"reg_offset_float\s*=\s*(\d+)", text)
            self.reg_offset_float = int(m.group(1)) if m else 0
            if self.safety_mode != SAFETY_NORMAL:
                self._log("script refused: robot not in normal safety mode")
                return
            self._executing_cmd = False
            self.servoing = False
            self.hold_q = self.sim.q()
            self.runtime_state = RUNTIME_PLAYING
            self._write_out_int(2, 0)  # reset_async_progress
            self._write_out_int(0, SCRIPT_STATE_READY)  # signal_ready()
            self._log("control script started")

    def _halt_program(self) -> None:
        if self.runtime_state != RUNTIME_STOPPED:
            self._log("program stopped")
            # the controller time of the last package that still showed it running (the next shows the stop)
            self.program_stopped_at_s = self.sim_time
        self.runtime_state = RUNTIME_STOPPED
        self.servoing = False
        self.hold_q = self.sim.q()

    def _in_int(self, i: int) -> int:
        return int(self.inputs[f"input_int_register_{i + self.reg_offset_int}"])

    def _in_float(self, i: int) -> float:
        return float(self.inputs[f"input_double_register_{i + self.reg_offset_float}"])

    def _write_out_int(self, i: int, v: int) -> None:
        self.outputs[f"output_int_register_{i + self.reg_offset_int}"] = int(v)

    def _script_tick(self) -> None:
        """One pass of the script's main loop (between two `sync()`)."""
        if self.runtime_state != RUNTIME_PLAYING:
            return
        cmd = self._in_int(0)
        if cmd in REALTIME_CMDS:
            keep = self._process(cmd)
            if keep:
                self._write_out_int(0, SCRIPT_STATE_READY)
        elif cmd == CMD_NONE:
            self._executing_cmd = False
            self._write_out_int(0, SCRIPT_STATE_READY)
        elif not self._executing_cmd:
            self._process(cmd)
            self._executing_cmd = True

    def _process(self, cmd: int) -> bool:
        """`process_cmd` of the script: False when the program ends."""
        self.commands[cmd] += 1
        if cmd == CMD_SERVOJ:
            q = np.array([self._in_float(i) for i in range(6)])
            if self.servo_target is None or not np.array_equal(q, self.servo_target) or not self.servoing:
                self.servoj_times.append(time.perf_counter())
            self.servo_target = q
            self.servo_params = (self._in_float(8), self._in_float(9), self._in_float(10))
            self.servoing = True
        elif cmd == CMD_ZERO_FT:
            self.ft_offset = self.sim.wrench().copy()
            self.text_messages.append("ftsensor zeroed")
        elif cmd in (CMD_SERVO_STOP, CMD_SPEED_STOP):
            self.servoing = False
            self.hold_q = self.sim.q()
        elif cmd == CMD_PROTECTIVE_STOP:
            self.protective_stop()
            return False
        elif cmd == CMD_STOP_SCRIPT:
            self.text_messages.append("Received stop script!")
            self._halt_program()
            return False
        else:
            self.unsupported_commands.append(cmd)
            self._log(f"command {cmd} is not emulated: the program stops")
            self._halt_program()
            return False
        if cmd not in REALTIME_CMDS:
            self._write_out_int(0, SCRIPT_STATE_DONE)  # signal_done_with_cmd()
        return True

    # --- the 500 Hz loop -------------------------------------------------------------------------
    def _step(self) -> None:
        self._script_tick()
        if self.servoing and self.safety_mode == SAFETY_NORMAL:
            self.sim.command(self.servo_target)
        else:
            self.sim.command(self.hold_q)
        self.sim.step()
        self.sim_time += DT
        self.tick += 1

    def _update_state(self) -> None:
        sim = self.sim
        q = sim.q()
        qd = sim.data.qvel[sim._dadr].copy()
        flange = self.kin.fk(q, "flange_site")
        rot = flange.rotation
        import pinocchio as pin

        w = sim.wrench() - self.ft_offset
        force_base = np.concatenate([rot @ w[:3], rot @ w[3:]])
        pose = np.concatenate([flange.translation, pin.log3(rot)])
        running = self.runtime_state == RUNTIME_PLAYING
        target_q = self.servo_target if self.servoing else self.hold_q
        z6 = [0.0] * 6
        st: dict[str, object] = {
            "timestamp": self.sim_time,
            "target_q": list(target_q),
            "target_qd": z6,
            "target_qdd": z6,
            "target_current": z6,
            "target_moment": z6,
            "actual_q": list(q),
            "actual_qd": list(qd),
            "actual_current": z6,
            "joint_control_output": z6,
            "actual_TCP_pose": list(pose),
            "actual_TCP_speed": z6,
            "actual_TCP_force": list(force_base),
            "target_TCP_pose": list(pose),
            "target_TCP_speed": z6,
            "joint_temperatures": [30.0] * 6,
            "actual_joint_voltage": [48.0] * 6,
            "ft_raw_wrench": list(force_base),
            "payload_inertia": z6,
            "actual_current_window": z6,
            "target_current_window": z6,
            "actual_tool_accelerometer": [0.0, 0.0, -9.81],
            "elbow_position": [0.0, 0.0, 0.0],
            "elbow_velocity": [0.0, 0.0, 0.0],
            "payload_cog": [0.0, 0.0, 0.0],
            "actual_execution_time": 0.1,
            "speed_scaling": 1.0,
            "target_speed_fraction": 1.0,
            "actual_main_voltage": 48.0,
            "actual_robot_voltage": 48.0,
            "actual_robot_current": 1.0,
            "robot_mode": ROBOT_MODE_RUNNING,
            "safety_mode": self.safety_mode,
            "safety_status": self.safety_mode,
            "runtime_state": self.runtime_state,
            "robot_status_bits": ROBOT_POWER_ON | (ROBOT_PROGRAM_RUNNING if running else 0),
            "safety_status_bits": self.safety_bits,
            "joint_mode": [JOINT_MODE_RUNNING] * 6,
        }
        self._state = st

    def _value(self, name: str):
        v = self._state.get(name)
        if v is not None:
            return v
        if name in self.outputs:
            return self.outputs[name]
        if name in self.inputs:
            return self.inputs[name]
        code, n = TYPES[OUTPUT_TYPES[name]]
        zero = 0.0 if code == "d" else 0
        return [zero] * n if n > 1 else zero

    def _sender(self) -> None:
        self._t_start = next_t = time.perf_counter()
        while not self._stop.is_set():
            now = time.perf_counter()
            if now < next_t:
                time.sleep(next_t - now)
            if self._delay_once:
                time.sleep(self._delay_once)
                self._delay_once = 0.0
            behind = int((time.perf_counter() - next_t) / DT)
            if behind > MAX_CATCH_UP_TICKS:
                self.dropped_ticks += behind
                next_t += behind * DT
                behind = 0
            with self._lock:
                for _ in range(1 + behind):
                    self._step()
                self.late_ticks += behind
                self._update_state()
                tick = self.tick
                pkts = [
                    (c, struct.pack(c.out_fmt, c.out_recipe, *self._flat(c.out_names)))
                    for c in self._clients
                    if c.started and c.alive and tick % c.every == 0
                ]
            for c, pkt in pkts:
                try:
                    c.send(packet(DATA, pkt))
                except OSError:
                    c.alive = False
            next_t += (1 + behind) * DT

    def _flat(self, names: list[str]) -> list:
        out: list = []
        for n in names:
            v = self._value(n)
            if isinstance(v, (list, tuple)):
                out.extend(v)
            else:
                out.append(v)
        return out

    # --- RTDE ------------------------------------------------------------------------------------
    def _serve_rtde(self, sock: socket.socket, addr) -> None:
        c = _RtdeClient(sock, addr)
        self._clients.append(c)
        try:
            while not self._stop.is_set() and c.alive:
                head = _recv_exact(sock, 3)
                if head is None:
                    break
                size, kind = struct.unpack(">HB", head)
                body = _recv_exact(sock, size - 3) if size > 3 else b""
                if body is None:
                    break
                self._rtde_request(c, kind, body)
        except OSError:
            pass
        finally:
            c.alive = False
            with self._lock:
                if c in self._clients:
                    self._clients.remove(c)
                for name in c.owned_inputs:
                    if self._input_owner.get(name) is c:
                        del self._input_owner[name]
            _close(sock)

    def _rtde_request(self, c: _RtdeClient, kind: int, body: bytes) -> None:
        if kind == V:
            c.send(packet(V, b"\x01"))
        elif kind == CTRL_VERSION:
            c.send(packet(CTRL_VERSION, struct.pack(">IIII", *self.controller_version)))
        elif kind == SETUP_OUT:
            (freq,) = struct.unpack(">d", body[:8])
            names = [n for n in body[8:].decode().split(",") if n]
            types = [OUTPUT_TYPES.get(n, "NOT_FOUND") for n in names]
            missing = [n for n, t in zip(names, types, strict=True) if t == "NOT_FOUND"]
            if missing:
                self._log(f"output variables not found: {missing}")
            recipe = 0 if missing else c.next_recipe
            if not missing:
                c.next_recipe += 1
                c.out_names, c.out_fmt, c.out_recipe = names, _fmt(types), recipe
                c.every = max(1, round(RATE_HZ / freq)) if freq > 0 else 1
            c.send(packet(SETUP_OUT, bytes([recipe]) + ",".join(types).encode()))
        elif kind == SETUP_IN:
            names = [n for n in body.decode().split(",") if n]
            with self._lock:
                types = []
                for n in names:
                    t = INPUT_TYPES.get(n, "NOT_FOUND")
                    owner = self._input_owner.get(n)
                    if t != "NOT_FOUND" and owner is not None and owner is not c and owner.alive:
                        t = "IN_USE"
                    types.append(t)
                bad = [n for n, t in zip(names, types, strict=True) if t in ("NOT_FOUND", "IN_USE")]
                if bad:
                    self._log(f"input variables refused: {bad}")
                    recipe = 0
                else:
                    recipe = c.next_recipe
                    c.next_recipe += 1
                    c.in_recipes[recipe] = (names, _fmt(types))
                    for n in names:
                        self._input_owner[n] = c
                        c.owned_inputs.add(n)
            c.send(packet(SETUP_IN, bytes([recipe]) + ",".join(types).encode()))
        elif kind == START:
            c.started = bool(c.out_names)
            c.send(packet(START, bytes([int(c.started)])))
        elif kind == PAUSE:
            c.started = False
            c.send(packet(PAUSE, b"\x01"))
        elif kind == DATA:
            self._rtde_inputs(c, body)
        elif kind == TEXT:
            self.text_messages.append(body.decode(errors="replace"))
        else:
            self._log(f"unknown RTDE packet type {kind}")

    def _rtde_inputs(self, c: _RtdeClient, body: bytes) -> None:
        recipe = c.in_recipes.get(body[0]) if body else None
        if recipe is None:
            self._log(f"data package for unknown input recipe {body[:1]!r}")
            return
        names, fmt = recipe
        size = struct.calcsize(fmt)
        if len(body) < size:  # the client packs only what a command needs: zero-fill the rest
            body = body + bytes(size - len(body))
        values = struct.unpack(fmt, body[:size])[1:]
        with self._lock:
            i = 0
            for n in names:
                count = TYPES[INPUT_TYPES[n]][1]
                self.inputs[n] = list(values[i : i + count]) if count > 1 else values[i]
                i += count

    # --- script port -----------------------------------------------------------------------------
    def _serve_script(self, sock: socket.socket, addr) -> None:
        self._other_socks.append(sock)
        sock.settimeout(0.05)
        buf = b""
        try:
            while not self._stop.is_set():
                try:
                    chunk = sock.recv(65536)
                    if not chunk:
                        break
                    buf += chunk
                    if re.search(rb"(^|\n)end[ \t\r]*\n?$", buf) and buf.lstrip().startswith((b"def ", b"sec ")):
                        self._on_script(buf.decode(errors="replace"))  # a whole program: run it now
                        buf = b""
                    continue
                except TimeoutError:
                    pass
                if buf:  # a pause after data: one program (or one line of script) is complete
                    self._on_script(buf.decode(errors="replace"))
                    buf = b""
        except OSError:
            pass
        finally:
            if buf:
                self._on_script(buf.decode(errors="replace"))
            _close(sock)
            if sock in self._other_socks:
                self._other_socks.remove(sock)

    def _on_script(self, text: str) -> None:
        first = text.lstrip().split("\n", 1)[0]
        if first.startswith(("def ", "sec ")):
            self._log(f"program received ({len(text)} chars): {first}")
            self.script_uploads += 1
            self._load_script(text)
        else:
            self._log(f"script line received, not emulated: {first[:60]}")
            self.text_messages.append(f"not emulated: {first[:60]}")

    # --- dashboard -------------------------------------------------------------------------------
    def _serve_dashboard(self, sock: socket.socket, addr) -> None:
        self._other_socks.append(sock)
        f = sock.makefile("rwb", buffering=0)
        try:
            f.write(b"Connected: Universal Robots Dashboard Server\n")
            for raw in f:
                line = raw.decode(errors="replace").strip()
                reply = self._dashboard(line)
                f.write((reply + "\n").encode())
                if line == "quit":
                    break
        except OSError:
            pass
        finally:
            f.close()
            _close(sock)
            if sock in self._other_socks:
                self._other_socks.remove(sock)

    def _dashboard(self, line: str) -> str:
        major, minor, bugfix, build = self.controller_version
        running = self.runtime_state == RUNTIME_PLAYING
        if line == "PolyscopeVersion":
            return f"URSoftware {major}.{minor}.{bugfix}.{build} (Jan 01 2024)"
        if line == "get serial number":
            return SERIAL_NUMBER
        if line == "get robot model":
            return "UR5"
        if line == "is in remote control":
            return "true" if self.remote_control else "false"
        if line == "stop":
            with self._lock:
                self._halt_program()
            return "Stopped"
        if line == "play":
            return "Starting program" if self.script_text else "Failed to execute: play"
        if line == "pause":
            return "Pausing program"
        if line == "running":
            return f"Program running: {'true' if running else 'false'}"
        if line == "programState":
            return ("PLAYING" if running else "STOPPED") + " <unnamed>"
        if line == "robotmode":
            return "Robotmode: RUNNING"
        if line == "safetymode":
            return "Safetymode: " + {SAFETY_NORMAL: "NORMAL", SAFETY_PROTECTIVE_STOP: "PROTECTIVE_STOP"}.get(
                self.safety_mode, "ROBOT_EMERGENCY_STOP"
            )
        if line == "safetystatus":
            return "Safetystatus: " + {SAFETY_NORMAL: "NORMAL", SAFETY_PROTECTIVE_STOP: "PROTECTIVE_STOP"}.get(
                self.safety_mode, "ROBOT_EMERGENCY_STOP"
            )
        if line == "unlock protective stop":
            if self.safety_mode == SAFETY_PROTECTIVE_STOP:
                self.clear_safety()
                return "Protective stop releasing"
            return "Cannot unlock protective stop until 5s after occurrence."
        if line == "close safety popup":
            return "closing safety popup"
        if line == "power on":
            return "Powering on"
        if line == "power off":
            return "Powering off"
        if line == "brake release":
            return "Brake releasing"
        if line == "get loaded program":
            return "No program loaded"
        if line == "quit":
            return "Disconnected"
        if line.startswith(("popup", "close popup", "addToLog", "setUserRole")):
            return "ok"
        return f"could not understand: '{line}'"


def _close(sock: socket.socket) -> None:
    with contextlib.suppress(OSError):
        sock.shutdown(socket.SHUT_RDWR)
    with contextlib.suppress(OSError):
        sock.close()


def ports_free(host: str) -> bool:
    """Whether the controller's three ports can be bound on `host`."""
    for port in (RTDE_PORT, DASHBOARD_PORT, SCRIPT_PORT):
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            s.bind((host, port))
        except OSError:
            return False
        finally:
            s.close()
    return True


def free_loopback_host() -> str | None:
    """A loopback address whose UR ports are free (None: none found). ur_rtde 1.6 connects to the
    standard ports with no port argument, so each emulator gets its own 127.x.y.z (all of 127/8 is
    the loopback on Linux)."""
    import random

    rng = random.Random(os.getpid() ^ time.time_ns())
    for _ in range(20):
        host = f"127.{rng.randint(1, 254)}.{rng.randint(0, 255)}.{rng.randint(1, 254)}"
        if ports_free(host):
            return host
    return "127.0.0.1" if ports_free("127.0.0.1") else None


def realtime_priority() -> bool:
    """Run this process ahead of the others, if allowed. A real controller is a machine of its own
    with a real-time kernel; an emulator sharing a loaded laptop or CI box with the rig it serves
    would otherwise stall for tens of ms (measured: 200 ms, 107 ticks dropped, in a teleop run on
    2 cores), which the follower rightly treats as a lost connection."""
    try:
        os.nice(-10)
    except OSError:
        return False
    return True


def _child(conn, kwargs: dict) -> None:
    realtime_priority()
    emu = UrEmulator(**kwargs)
    try:
        emu.start()
    except OSError as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ok", None))
    try:
        while True:
            msg = conn.recv()
            if msg is None:
                break
            name, args = msg
            try:
                attr = getattr(emu, name)
                conn.send(("ok", attr(*args) if callable(attr) else attr))
            except Exception as exc:  # the caller gets it back
                conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        emu.stop()


class EmulatorProcess:
    """A `UrEmulator` in a child process, driven through a pipe: `emu.q()`, `emu.protective_stop()`,
    `emu.get("late_ticks")`. ur_rtde's Python bindings hold the GIL inside their blocking calls
    (the control interface's constructor, servoJ's wait for the script), so an emulator in the
    client's own process would never get to answer: it must run in another process."""

    def __init__(self, **kwargs) -> None:
        self.kwargs = kwargs
        self.host = kwargs.get("host", "127.0.0.1")
        self._proc = None
        self._conn = None
        self._call_lock = threading.Lock()

    def start(self, timeout_s: float = 60.0) -> EmulatorProcess:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_child, args=(child, self.kwargs), daemon=True, name="ur-emulator")
        self._proc.start()
        if not self._conn.poll(timeout_s):
            self.stop()
            raise RuntimeError("the UR emulator did not start in time")
        status, detail = self._conn.recv()
        if status != "ok":
            self.stop()
            raise OSError(detail)
        return self

    def call(self, name: str, *args):
        with self._call_lock:
            self._conn.send((name, args))
            status, value = self._conn.recv()
        if status != "ok":
            raise RuntimeError(value)
        return value

    def get(self, name: str):
        return self.call(name)

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        return lambda *args: self.call(name, *args)

    def stop(self) -> None:
        if self._proc is None:
            return
        try:
            if self._proc.is_alive():
                self._conn.send(None)
        except OSError:
            pass
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=2.0)
        self._proc = None

    def __enter__(self) -> EmulatorProcess:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--task", default="flat-erase")
    ap.add_argument("--profile", default="ideal")
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args(argv)
    realtime_priority()
    with UrEmulator(args.host, task=args.task, profile=args.profile, verbose=args.verbose) as emu:
        print(f"UR emulator on {args.host}: RTDE {RTDE_PORT}, dashboard {DASHBOARD_PORT}, script {SCRIPT_PORT}", flush=True)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        print(f"ticks {emu.tick}, late {emu.late_ticks}, dropped {emu.dropped_ticks}")


if __name__ == "__main__":
    main()
