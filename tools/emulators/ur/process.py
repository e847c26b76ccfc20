"""Running the emulator: on a free loopback address of its own, in a child process driven through a
pipe (`EmulatorProcess`), or from the command line (`python -m tools.emulators.ur`), which takes
faults to inject on stdin, a line each (`FAULTS`: `drop`, `away 10`, ...)."""

from __future__ import annotations

import argparse
import os
import socket
import sys
import threading
import time

from core.sim.profile import DEFAULT_PROFILE
from tools.emulators.ur.dashboard import DASHBOARD_PORT
from tools.emulators.ur.emulator import UrEmulator
from tools.emulators.ur.rtde import RTDE_PORT
from tools.emulators.ur.script import SCRIPT_PORT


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
    ap = argparse.ArgumentParser(
        prog="python -m tools.emulators.ur",
        description="A UR e-Series controller emulator whose robot is the project's simulated UR5e.",
    )
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--task", default="flat-erase")
    ap.add_argument("--profile", default=DEFAULT_PROFILE, help="the simulated robot's plant (default %(default)s)")
    ap.add_argument("--plant", action="append", default=[], metavar="KEY=VALUE", help="override a profile parameter (repeatable)")
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args(argv)
    realtime_priority()
    from core.config import parse_set
    from core.sim.profile import get_profile

    profile = get_profile(args.profile, parse_set(args.plant))
    with UrEmulator(args.host, task=args.task, profile=profile, verbose=args.verbose) as emu:
        print(f"UR emulator on {args.host}: RTDE {RTDE_PORT}, dashboard {DASHBOARD_PORT}, script {SCRIPT_PORT}", flush=True)
        print(f"faults, a line each on stdin: {', '.join(FAULTS)}", flush=True)
        try:
            for line in sys.stdin:
                print(inject_fault(emu, line), flush=True)
            while True:  # stdin closed (run in the background): serve until Ctrl-C
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
        print(f"ticks {emu.tick}, late {emu.late_ticks}, dropped {emu.dropped_ticks}")


# The faults the command line injects, a line each: what a rehearsal of the lab's bad day needs.
FAULTS = {
    "drop": "every RTDE connection closed (a cable pulled for a moment)",
    "away S": "unreachable for S seconds (a cable out, a switch rebooting): connections closed and refused",
    "stall S": "the next data package S seconds late",
    "protective_stop": "a protective stop",
    "emergency_stop": "an emergency stop",
    "clear": "the stop cleared (the pendant's unlock)",
    "stop_program": "the program stopped (the Stop button)",
}


def inject_fault(emu: UrEmulator, line: str) -> str:
    """One fault from a command line (`FAULTS`); what happened, or why nothing did."""
    name, *rest = line.split() or [""]
    try:
        seconds = float(rest[0]) if rest else None
    except ValueError:
        return f"{line.strip()!r}: {rest[0]!r} is not a number of seconds"
    if name in ("away", "stall") and (seconds is None or not 0 < seconds <= 600):
        return f"{line.strip()!r}: {name} takes seconds (0-600), e.g. `{name} 10`"
    actions = {
        "drop": emu.drop_connections,
        "away": lambda: emu.go_away(seconds),
        "stall": lambda: emu.delay_next_package(seconds),
        "protective_stop": emu.protective_stop,
        "emergency_stop": emu.emergency_stop,
        "clear": emu.clear_safety,
        "stop_program": emu.stop_program,
    }
    if name not in actions:
        return f"{line.strip()!r}: not a fault; one of {', '.join(FAULTS)}" if name else ""
    actions[name]()
    return f"injected: {name}" + (f" {seconds:g} s" if seconds is not None else "")
