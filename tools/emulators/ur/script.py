"""The script port (30003) and the control script it runs.

The port accepts the control script ur_rtde uploads; the emulator then does what that script does:
its main loop runs once per 2 ms tick (URScript's `sync()`), reads the command id from
`input_int_register_0` and answers on `output_int_register_0` (1 ready, 2 done with the command;
the client's 0 clears), with realtime commands (servoJ, ...) answered ready at once. Registers are
keyed by name, so the client's recipe numbering does not matter. Commands not emulated stop the
program (as a URScript runtime error would), and are listed in `unsupported_commands`."""

from __future__ import annotations

import re
import socket
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from tools.emulators.ur.controller import RATE_HZ, RUNTIME_PLAYING, SAFETY_NORMAL
from tools.emulators.ur.sockets import close_socket

if TYPE_CHECKING:
    from tools.emulators.ur.controller import Controller

SCRIPT_PORT = 30003

# Control script command ids (ur_rtde's rtde_control.script).
CMD_NONE, CMD_ZERO_FT, CMD_SERVOJ, CMD_SERVO_STOP, CMD_SPEED_STOP, CMD_STOP_SCRIPT = 0, 8, 11, 16, 15, 255
CMD_PROTECTIVE_STOP = 31
REALTIME_CMDS = frozenset({24, 11, 9, 10, 6, 25, 26, 27, 38, 58})  # the script's "process and signal ready"
SCRIPT_STATE_READY, SCRIPT_STATE_DONE = 1, 2


class ControlScript:
    """The program the controller runs: what was uploaded, its register offsets, the commands it
    processed, and one pass of its main loop per tick."""

    def __init__(self, controller: Controller, stopping: threading.Event, log: Callable[[str], None]) -> None:
        self.controller = controller
        self._stopping = stopping
        self._log = log
        self.text = ""
        self.uploads = 0  # programs received on the script port
        self.reg_offset_int = 0
        self.reg_offset_float = 0
        self._executing_cmd = False
        self.commands: Counter[int] = Counter()  # command ids the script processed
        self.unsupported_commands: list[int] = []
        # wall time of each new servoJ package (the last 10 minutes: a serving emulator must not grow)
        self.servoj_times: deque[float] = deque(maxlen=RATE_HZ * 600)
        self.sockets: list[socket.socket] = []  # open script-port connections

    # --- registers, at the script's offsets ------------------------------------------------------
    def _in_int(self, i: int) -> int:
        return int(self.controller.inputs[f"input_int_register_{i + self.reg_offset_int}"])

    def _in_float(self, i: int) -> float:
        return float(self.controller.inputs[f"input_double_register_{i + self.reg_offset_float}"])

    def _write_out_int(self, i: int, v: int) -> None:
        self.controller.outputs[f"output_int_register_{i + self.reg_offset_int}"] = int(v)

    # --- the program -----------------------------------------------------------------------------
    def load(self, text: str) -> None:
        ctl = self.controller
        with ctl.lock:
            self.text = text
            m = re.search(r"reg_offset_int\s*=\s*(\d+)", text)
            self.reg_offset_int = int(m.group(1)) if m else 0
            m = re.search(r"reg_offset_float\s*=\s*(\d+)", text)
            self.reg_offset_float = int(m.group(1)) if m else 0
            if ctl.safety_mode != SAFETY_NORMAL:
                self._log("script refused: robot not in normal safety mode")
                return
            self._executing_cmd = False
            ctl.play_program()
            self._write_out_int(2, 0)  # reset_async_progress
            self._write_out_int(0, SCRIPT_STATE_READY)  # signal_ready()
            self._log("control script started")

    def tick(self) -> None:
        """One pass of the script's main loop (between two `sync()`; the caller holds the lock)."""
        if self.controller.runtime_state != RUNTIME_PLAYING:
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
        ctl = self.controller
        self.commands[cmd] += 1
        if cmd == CMD_SERVOJ:
            q = np.array([self._in_float(i) for i in range(6)])
            if ctl.servo_target is None or not np.array_equal(q, ctl.servo_target) or not ctl.servoing:
                self.servoj_times.append(time.perf_counter())
            ctl.servo_target = q
            ctl.servo_params = (self._in_float(8), self._in_float(9), self._in_float(10))
            ctl.servoing = True
        elif cmd == CMD_ZERO_FT:
            ctl.ft_offset = ctl.sim.wrench().copy()
            ctl.text_messages.append("ftsensor zeroed")
        elif cmd in (CMD_SERVO_STOP, CMD_SPEED_STOP):
            ctl.servoing = False
            ctl.hold_q = ctl.sim.q()
        elif cmd == CMD_PROTECTIVE_STOP:
            ctl.protective_stop()
            return False
        elif cmd == CMD_STOP_SCRIPT:
            ctl.text_messages.append("Received stop script!")
            ctl.halt_program()
            return False
        else:
            self.unsupported_commands.append(cmd)
            self._log(f"command {cmd} is not emulated: the program stops")
            ctl.halt_program()
            return False
        if cmd not in REALTIME_CMDS:
            self._write_out_int(0, SCRIPT_STATE_DONE)  # signal_done_with_cmd()
        return True

    # --- the script port -------------------------------------------------------------------------
    def serve(self, sock: socket.socket, addr) -> None:
        self.sockets.append(sock)
        sock.settimeout(0.05)
        buf = b""
        try:
            while not self._stopping.is_set():
                try:
                    chunk = sock.recv(65536)
                    if not chunk:
                        break
                    buf += chunk
                    if re.search(rb"(^|\n)end[ \t\r]*\n?$", buf) and buf.lstrip().startswith((b"def ", b"sec ")):
                        self.receive(buf.decode(errors="replace"))  # a whole program: run it now
                        buf = b""
                    continue
                except TimeoutError:
                    pass
                if buf:  # a pause after data: one program (or one line of script) is complete
                    self.receive(buf.decode(errors="replace"))
                    buf = b""
        except OSError:
            pass
        finally:
            if buf:
                self.receive(buf.decode(errors="replace"))
            close_socket(sock)
            if sock in self.sockets:
                self.sockets.remove(sock)

    def receive(self, text: str) -> None:
        """What came in on the port: a program (`def` / `sec`) is loaded; a line of script is not emulated."""
        first = text.lstrip().split("\n", 1)[0]
        if first.startswith(("def ", "sec ")):
            self._log(f"program received ({len(text)} chars): {first}")
            self.uploads += 1
            self.load(text)
        else:
            self._log(f"script line received, not emulated: {first[:60]}")
            self.controller.text_messages.append(f"not emulated: {first[:60]}")
