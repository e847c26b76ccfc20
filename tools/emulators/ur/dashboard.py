"""The dashboard server (29999): a greeting, then one reply line per command line, for the subset the
client calls (PolyscopeVersion, get serial number, is in remote control, stop, play, running,
programState, robotmode, safetystatus, unlock protective stop, ...)."""

from __future__ import annotations

import socket
from typing import TYPE_CHECKING

from tools.emulators.ur.controller import RUNTIME_PLAYING, SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP
from tools.emulators.ur.sockets import close_socket

if TYPE_CHECKING:
    from tools.emulators.ur.controller import Controller
    from tools.emulators.ur.script import ControlScript

DASHBOARD_PORT = 29999
SERIAL_NUMBER = "20235500001"


class Dashboard:
    """The dashboard server of one controller."""

    def __init__(
        self,
        controller: Controller,
        script: ControlScript,
        controller_version: tuple[int, int, int, int],
        remote_control: bool,
    ) -> None:
        self.controller = controller
        self.script = script
        self.controller_version = controller_version
        self.remote_control = remote_control
        self.sockets: list[socket.socket] = []  # open dashboard connections

    def serve(self, sock: socket.socket, addr) -> None:
        self.sockets.append(sock)
        f = sock.makefile("rwb", buffering=0)
        try:
            f.write(b"Connected: Universal Robots Dashboard Server\n")
            for raw in f:
                line = raw.decode(errors="replace").strip()
                reply = self.reply(line)
                f.write((reply + "\n").encode())
                if line == "quit":
                    break
        except OSError:
            pass
        finally:
            f.close()
            close_socket(sock)
            if sock in self.sockets:
                self.sockets.remove(sock)

    def reply(self, line: str) -> str:
        """The controller's answer to one command line."""
        ctl = self.controller
        major, minor, bugfix, build = self.controller_version
        running = ctl.runtime_state == RUNTIME_PLAYING
        if line == "PolyscopeVersion":
            return f"URSoftware {major}.{minor}.{bugfix}.{build} (Jan 01 2024)"
        if line == "get serial number":
            return SERIAL_NUMBER
        if line == "get robot model":
            return "UR5"
        if line == "is in remote control":
            return "true" if self.remote_control else "false"
        if line == "stop":
            with ctl.lock:
                ctl.halt_program()
            return "Stopped"
        if line == "play":
            return "Starting program" if self.script.text else "Failed to execute: play"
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
                ctl.safety_mode, "ROBOT_EMERGENCY_STOP"
            )
        if line == "safetystatus":
            return "Safetystatus: " + {SAFETY_NORMAL: "NORMAL", SAFETY_PROTECTIVE_STOP: "PROTECTIVE_STOP"}.get(
                ctl.safety_mode, "ROBOT_EMERGENCY_STOP"
            )
        if line == "unlock protective stop":
            if ctl.safety_mode == SAFETY_PROTECTIVE_STOP:
                ctl.clear_safety()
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
