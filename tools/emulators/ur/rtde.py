"""RTDE (protocol 2) on port 30004: big-endian packets `uint16 size, uint8 type, payload`; `V`
protocol version, `v` controller version, `O`/`I` output/input recipes (the types of the names the
controller knows, `NOT_FOUND` for the rest; `IN_USE` for an input another connection owns), `S`/`P`
start/pause, `U` data both ways, `M` text. Several clients at once, each at its own frequency (a
divisor of 500 Hz). Inputs land in the controller's registers by name; outputs are read from its
last tick's state, then its registers."""

from __future__ import annotations

import socket
import struct
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from tools.emulators.ur.controller import RATE_HZ
from tools.emulators.ur.sockets import close_socket

if TYPE_CHECKING:
    from tools.emulators.ur.controller import Controller

RTDE_PORT = 30004

# RTDE packet types
V, CTRL_VERSION, TEXT, DATA, SETUP_OUT, SETUP_IN, START, PAUSE = (ord(c) for c in "VvMUOISP")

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
class RtdeClient:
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


class RtdeServer:
    """The RTDE connections of one controller: their recipes, the inputs each owns, and the data
    package each started client is due at a tick."""

    def __init__(
        self,
        controller: Controller,
        controller_version: tuple[int, int, int, int],
        stopping: threading.Event,
        log: Callable[[str], None],
    ) -> None:
        self.controller = controller
        self.controller_version = controller_version
        self._stopping = stopping
        self._log = log
        self.clients: list[RtdeClient] = []
        self._input_owner: dict[str, RtdeClient] = {}

    def output_recipes(self) -> list[list[str]]:
        """The output variables each connected RTDE client asked for (its recipe)."""
        return [list(c.out_names) for c in list(self.clients) if c.alive and c.out_names]

    def drop_connections(self) -> None:
        """Close every RTDE connection (a cable pulled for a moment)."""
        for c in list(self.clients):
            c.alive = False
            close_socket(c.sock)

    # --- data packages, each tick (the caller holds the controller's lock) ----------------------
    def packages(self, tick: int) -> list[tuple[RtdeClient, bytes]]:
        """The data package of every started client due at `tick`, packed from the controller now."""
        return [
            (c, struct.pack(c.out_fmt, c.out_recipe, *self._flat(c.out_names)))
            for c in self.clients
            if c.started and c.alive and tick % c.every == 0
        ]

    @staticmethod
    def send_packages(packages: list[tuple[RtdeClient, bytes]]) -> None:
        """Send them (outside the lock); a client whose socket fails is marked dead."""
        for c, pkt in packages:
            try:
                c.send(packet(DATA, pkt))
            except OSError:
                c.alive = False

    def _value(self, name: str):
        ctl = self.controller
        v = ctl.state.get(name)
        if v is not None:
            return v
        if name in ctl.outputs:
            return ctl.outputs[name]
        if name in ctl.inputs:
            return ctl.inputs[name]
        code, n = TYPES[OUTPUT_TYPES[name]]
        zero = 0.0 if code == "d" else 0
        return [zero] * n if n > 1 else zero

    def _flat(self, names: list[str]) -> list:
        out: list = []
        for n in names:
            v = self._value(n)
            if isinstance(v, (list, tuple)):
                out.extend(v)
            else:
                out.append(v)
        return out

    # --- one connection --------------------------------------------------------------------------
    def serve(self, sock: socket.socket, addr) -> None:
        c = RtdeClient(sock, addr)
        self.clients.append(c)
        try:
            while not self._stopping.is_set() and c.alive:
                head = _recv_exact(sock, 3)
                if head is None:
                    break
                size, kind = struct.unpack(">HB", head)
                body = _recv_exact(sock, size - 3) if size > 3 else b""
                if body is None:
                    break
                self._request(c, kind, body)
        except OSError:
            pass
        finally:
            c.alive = False
            with self.controller.lock:
                if c in self.clients:
                    self.clients.remove(c)
                for name in c.owned_inputs:
                    if self._input_owner.get(name) is c:
                        del self._input_owner[name]
            close_socket(sock)

    def _request(self, c: RtdeClient, kind: int, body: bytes) -> None:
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
            with self.controller.lock:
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
            self._inputs(c, body)
        elif kind == TEXT:
            self.controller.text_messages.append(body.decode(errors="replace"))
        else:
            self._log(f"unknown RTDE packet type {kind}")

    def _inputs(self, c: RtdeClient, body: bytes) -> None:
        recipe = c.in_recipes.get(body[0]) if body else None
        if recipe is None:
            self._log(f"data package for unknown input recipe {body[:1]!r}")
            return
        names, fmt = recipe
        size = struct.calcsize(fmt)
        if len(body) < size:  # the client packs only what a command needs: zero-fill the rest
            body = body + bytes(size - len(body))
        values = struct.unpack(fmt, body[:size])[1:]
        with self.controller.lock:
            i = 0
            for n in names:
                count = TYPES[INPUT_TYPES[n]][1]
                self.controller.inputs[n] = list(values[i : i + count]) if count > 1 else values[i]
                i += count
