"""`UrEmulator`: the controller (tools/emulators/ur/controller.py) behind its three channels (RTDE,
the dashboard server, the script port), served on one host, and the 500 Hz loop that steps it.

The loop runs on an absolute schedule (drift-free): a late tick is caught up, physics and all, and
counted (`late_ticks`); one later than `MAX_CATCH_UP_TICKS` periods is dropped from the schedule
(`dropped_ticks`). After each tick every started RTDE client due at it gets its data package."""

from __future__ import annotations

import contextlib
import socket
import threading
import time

import numpy as np

from core.sim.profile import DEFAULT_PROFILE, RigProfile, get_profile
from tools.emulators.ur.controller import CONTROLLER_VERSION, DT, Controller
from tools.emulators.ur.dashboard import DASHBOARD_PORT, Dashboard
from tools.emulators.ur.rtde import INPUT_TYPES, RTDE_PORT, RtdeServer
from tools.emulators.ur.script import SCRIPT_PORT, ControlScript
from tools.emulators.ur.sockets import close_socket

MAX_CATCH_UP_TICKS = 10  # a tick later than this many periods is dropped from the schedule instead


def _read(part: str, name: str) -> property:
    """A read-only attribute of one of the emulator's parts, under the emulator's own name (what
    tests read through `EmulatorProcess.get`)."""
    return property(lambda self: getattr(getattr(self, part), name))


class UrEmulator:
    """An emulated UR e-Series controller (see the package docstring). `start()` / `stop()`, or use
    it as a context manager. Everything a test inspects or injects goes through its methods."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        task: str = "flat-erase",
        profile: RigProfile | str = DEFAULT_PROFILE,
        rtde_port: int = RTDE_PORT,
        dashboard_port: int = DASHBOARD_PORT,
        script_port: int = SCRIPT_PORT,
        controller_version: tuple[int, int, int, int] = CONTROLLER_VERSION,
        remote_control: bool = True,
        verbose: bool = False,
    ) -> None:
        self.host = host
        self.ports = {"rtde": rtde_port, "dashboard": dashboard_port, "script": script_port}
        self.controller_version = controller_version
        self.verbose = verbose
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._servers: list[socket.socket] = []
        self.controller = Controller(task, get_profile(profile), INPUT_TYPES, self._log)
        self.script = ControlScript(self.controller, self._stop, self._log)
        self.rtde = RtdeServer(self.controller, controller_version, self._stop, self._log)
        self.dashboard = Dashboard(self.controller, self.script, controller_version, remote_control)
        # timing
        self.late_ticks = 0
        self.dropped_ticks = 0
        self._delay_once = 0.0
        self._t_start = 0.0
        self._away_until = 0.0
        self.away_count = 0  # times the controller went unreachable (`go_away`)

    sim = _read("controller", "sim")
    q0 = _read("controller", "q0")
    tick = _read("controller", "tick")
    sim_time = _read("controller", "sim_time")
    runtime_state = _read("controller", "runtime_state")
    safety_mode = _read("controller", "safety_mode")
    program_running = _read("controller", "program_running")
    program_stopped_at_s = _read("controller", "program_stopped_at_s")
    text_messages = _read("controller", "text_messages")
    script_text = _read("script", "text")
    script_uploads = _read("script", "uploads")
    commands = _read("script", "commands")
    unsupported_commands = _read("script", "unsupported_commands")
    servoj_times = _read("script", "servoj_times")
    remote_control = _read("dashboard", "remote_control")

    # --- lifecycle -------------------------------------------------------------------------------
    def __enter__(self) -> UrEmulator:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def start(self) -> None:
        self._listen()
        with self.controller.lock:
            self.controller.update_state()
        self._spawn(self._sender)

    def _listen(self) -> None:
        for name, handler in (("rtde", self.rtde.serve), ("dashboard", self.dashboard.serve), ("script", self.script.serve)):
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

    def stop(self) -> None:
        self._stop.set()
        self._close_listeners()
        self.drop_connections()
        for s in list(self.dashboard.sockets) + list(self.script.sockets):
            close_socket(s)
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()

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
        return self.rtde.output_recipes()

    def q(self) -> np.ndarray:
        return self.controller.q()

    def wrench_base(self) -> np.ndarray:
        """What `actual_TCP_force` reports now (the last tick's value)."""
        with self.controller.lock:
            return np.array(self.controller.state["actual_TCP_force"])

    def push_tool(self, force_world: np.ndarray | None, torque_world: np.ndarray | None = None) -> None:
        """An external force (and torque) on the tool, world axes, until called with None."""
        self.controller.push_tool(force_world, torque_world)

    # --- fault injection -------------------------------------------------------------------------
    def protective_stop(self) -> None:
        """A protective stop: the arm holds where it is, the program stops, safety bits say so."""
        self.controller.protective_stop()

    def emergency_stop(self) -> None:
        self.controller.emergency_stop()

    def clear_safety(self) -> None:
        """What `unlock protective stop` (or releasing the e-stop and powering on) does."""
        self.controller.clear_safety()

    def stop_program(self) -> None:
        """The controller stops the program (as the Stop button, or a runtime error)."""
        with self.controller.lock:
            self.controller.halt_program()

    def drop_connections(self) -> None:
        """Close every RTDE connection (a cable pulled for a moment)."""
        self.rtde.drop_connections()

    def go_away(self, seconds: float) -> None:
        """The controller unreachable for `seconds` (a cable out, a switch rebooting): every
        connection closed and none accepted (refused) until then; the controller runs on, the
        program holding the arm at its last target, and its zero of the F/T sensor stays."""
        self._away_until = time.monotonic() + float(seconds)
        self._close_listeners()
        self.drop_connections()
        for s in list(self.dashboard.sockets) + list(self.script.sockets):
            close_socket(s)
        self.away_count += 1

        def back() -> None:
            while not self._stop.is_set() and time.monotonic() < self._away_until:
                time.sleep(0.01)
            if not self._stop.is_set():
                self._listen()

        self._spawn(back)

    def _close_listeners(self) -> None:
        for s in self._servers:
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)
            s.close()
        self._servers.clear()

    def delay_next_package(self, seconds: float) -> None:
        """The next data package goes out `seconds` late (the schedule then catches up)."""
        self._delay_once = float(seconds)

    # --- the 500 Hz loop -------------------------------------------------------------------------
    def _step(self) -> None:
        self.script.tick()
        self.controller.step()

    def _sender(self) -> None:
        ctl = self.controller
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
                with ctl.lock:
                    ctl.skip(behind)  # the arm is not stepped, but the controller's clock keeps time
                behind = 0
            with ctl.lock:
                for _ in range(1 + behind):
                    self._step()
                self.late_ticks += behind
                ctl.update_state()
                packages = self.rtde.packages(ctl.tick)
            self.rtde.send_packages(packages)
            next_t += (1 + behind) * DT
