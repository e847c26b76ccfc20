"""The real UR5e follower through RTDE (SDU's `ur_rtde`): servoJ at 500 Hz. UNTESTED ON HARDWARE.

No robot is reachable from where this project is developed: the backend runs against
`tools/emulators/ur/`, a UR e-Series controller whose robot is the simulated UR5e, through the
real ur_rtde 1.6.5 client (tests/test_ur_emulator.py); a real controller has never driven it. Try it
first with the robot in reduced mode and a hand on the e-stop.

The client runs in a process of its own (actors/backends/ur_client.py): this arm reads its shared
state and hands it servoJ targets, and replaces it (`reconnect`) when its connection closed or it is
wedged, without this process ever calling into ur_rtde.

Set-up expected on the robot: the TCP configured as the flange (all zero) so that
`getActualTCPForce()` is the wrench at the flange, in base axes; the payload set to the tool's mass,
so the controller's own gravity compensation matches. `zeroFtSensor()` runs once per sitting, with
the tool in free space and the arm still; the backend then averages the sensor for TARE_S and
removes what is left. The controller's tare is taken from the reading of one moment, so it keeps that
moment's noise as a bias (measured on the emulator, whose sensor is the sim's, 1 N noise: 1.7 N,
which FDCC's 300 N/m turns into 5.7 mm of tool offset in free space); the average leaves ~0.1 N.

The zero is the sitting's (`SensorZero`): kept across client restarts (the controller keeps its own
zero while it runs) and across a restart of the follower within one launch of the rig (a file beside
the recordings), so a restarted follower never takes a tool in contact for zero. A new launch, or a
controller that restarted since (its clock began again), zeroes afresh.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from actors.backends.ur_client import CONNECTED, HEARTBEAT_STALE_S, RECEIVED, ClientState, UrClient
from core.fdcc import FdccGains, WrenchFilter
from core.follower import ControllerSettings
from core.robot import Kinematics
from core.timing import CONTROL_RATE_HZ

__all__ = ["RECEIVED", "SensorZero", "UrRtdeArm", "flange_wrench_from_base", "ur_tool_offset"]

RUNTIME_PLAYING = 2  # runtime_state: the control script is running
SAFETY_BIT_PROTECTIVE_STOP, SAFETY_BIT_ROBOT_ESTOP, SAFETY_BIT_ESTOP = 1 << 2, 1 << 6, 1 << 7  # safety_status_bits
# No new data package for this long (500 Hz: 25 packages) = the controller is not reachable. A late
# package or two (a loaded robot PC, a switch) must not stop the arm; a pulled cable must.
STALE_DATA_S = 0.05
SCRIPT_START_S = 1.0  # a re-uploaded control script must be running within this
READING_S = 0.0005  # a reading of the client's state serves every call within this (a quarter period)
CONNECT_TIMEOUT_S = 15.0  # the first connection at start (the control interface uploads its script)
ZERO_REFUSE_N = 15.0  # no zeroing while the sensor reads more than this (a tool in contact)
TARE_S = 0.2  # after zeroFtSensor: the sensor averaged this long (100 packages), the rest subtracted
BOOT_TOLERANCE_S = 5.0  # the controller's start time, as seen from two sittings' clocks, agrees within this


def ur_tool_offset(tcp_z_m: float = 0.08) -> pin.SE3:
    """Flange -> TCP of the real tool (a straight tool along the flange's z axis)."""
    return pin.SE3(np.eye(3), np.array([0.0, 0.0, tcp_z_m]))


def flange_wrench_from_base(wrench_base: np.ndarray, rot_base_flange: np.ndarray) -> np.ndarray:
    """RTDE's TCP force (flange origin, base axes) into the sensor frame FDCC expects (flange axes)."""
    w = np.asarray(wrench_base, float)
    return np.concatenate([rot_base_flange.T @ w[:3], rot_base_flange.T @ w[3:]])


@dataclass(frozen=True)
class SensorZero:
    """The sitting's zero of the F/T sensor: the controller's zeroFtSensor, then `ft_bias` (flange
    axes) subtracted by the follower. `controller_boot_unix`: when the controller started (wall
    clock less its own time), which tells a controller that restarted (and lost its zero)."""

    robot_ip: str
    launch: str
    controller_boot_unix: float
    ft_bias: tuple[float, ...]
    zeroed_unix: float

    @staticmethod
    def load(path: Path, robot_ip: str, launch: str, controller_time_s: float) -> SensorZero | None:
        """The zero saved at `path` if it is this sitting's (this launch, this controller since its
        start), else None."""
        if not launch or not path.is_file():
            return None
        try:
            z = SensorZero(**json.loads(path.read_text()))
        except (ValueError, TypeError) as exc:
            raise ValueError(f"{path}: not a sensor zero ({exc}); delete it to zero afresh") from None
        boot = time.time() - controller_time_s
        same = z.robot_ip == robot_ip and z.launch == launch and abs(z.controller_boot_unix - boot) <= BOOT_TOLERANCE_S
        return z if same and len(z.ft_bias) == 6 else None

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(asdict(self)))
        tmp.replace(path)


class UrRtdeArm:
    """The `ArmBackend` of core/follower.py for a real UR e-Series arm, over a client process.

    `zero_file` (with `launch`): where the sitting's sensor zero is kept (None: zeroed at every start)."""

    def __init__(
        self,
        robot_ip: str,
        rate_hz: float = CONTROL_RATE_HZ,
        tcp_z_m: float = 0.08,
        zero_file: Path | None = None,
        launch: str = "",
    ) -> None:
        if not robot_ip:
            raise ValueError("follower backend ur_rtde needs robot_ip (e.g. 192.168.1.10)")
        import importlib.util

        if importlib.util.find_spec("rtde_control") is None:
            raise RuntimeError("the ur_rtde backend needs the ur-rtde package: pip install 'hasten[ur]'")
        self.robot_ip, self.rate_hz = robot_ip, rate_hz
        self.tcp_offset = ur_tool_offset(tcp_z_m)
        self.dt = 1.0 / rate_hz
        self.kin = Kinematics()
        self.client: UrClient | None = None
        self.clients_started = 0
        self._last: ClientState | None = None  # the last reading of a live client (what q() and wrench() report)
        self._read: ClientState | None = None  # the last `_reading` and when it was taken
        self._read_at = -1.0
        self._connect_now(CONNECT_TIMEOUT_S)
        self.ft_bias = np.zeros(6)
        kept = SensorZero.load(zero_file, robot_ip, launch, self.controller_time()) if zero_file else None
        if kept is not None:
            self.ft_bias = np.array(kept.ft_bias)
            self.zero_kept = True
        else:
            self._zero()
            self.zero_kept = False
            if zero_file is not None:
                boot = time.time() - self.controller_time()
                SensorZero(robot_ip, launch, boot, tuple(map(float, self.ft_bias)), time.time()).save(zero_file)

    # --- the client process -------------------------------------------------------------------------
    def _connect_now(self, timeout_s: float) -> None:
        """A client connected within `timeout_s`, or RuntimeError with the reason."""
        self.reconnect()
        deadline = time.monotonic() + timeout_s
        while (up := self.poll_reconnect()) is None:
            if time.monotonic() > deadline:
                self.client.kill()
                raise RuntimeError(
                    f"{self.robot_ip}: no RTDE connection within {timeout_s:g} s (is the controller on and reachable?)"
                )
            time.sleep(0.01)
        if not up:
            error = self.client.connect_error
            self.client.kill()
            raise RuntimeError(f"could not connect to the robot controller: {error}")

    def reconnect(self) -> None:
        """End the client (whatever it is doing) and start a new one, connecting in the background
        (`poll_reconnect`). The controller holds the arm at its last target meanwhile."""
        if self.client is not None:
            self.client.kill()
        self._read_at = -1.0  # nothing read from the old client is served again
        self.client = UrClient(self.robot_ip, self.rate_hz)
        self.clients_started += 1

    def poll_reconnect(self) -> bool | None:
        """The new client: True connected, False failed (`connect_error`), None still connecting."""
        up = self.client.connected()
        if up:
            s = self.client.state()
            if s.phase == CONNECTED and s.stamp_seen_at > 0:
                self._last = s
                return True
            return None  # connected, its first data package not yet read
        return up

    def connect_error(self) -> str | None:
        return self.client.connect_error if self.client is not None else None

    def connecting_s(self) -> float:
        """How long the current client has been connecting (or running)."""
        return time.monotonic() - self.client.started_at

    def _reading(self, fresh: bool = False) -> ClientState | None:
        """The client's state, or None when there is no live client to read. Within READING_S of
        the last reading the same one (one control step's fault check, q and wrench then come from
        one data package, read once), unless `fresh`."""
        now = time.monotonic()
        if not fresh and now - self._read_at < READING_S:
            return self._read
        c = self.client
        s = None if c is None or c.connected() is not True or not c.alive() else c.state()
        if s is not None and s.phase == CONNECTED:
            self._last = s
        self._read, self._read_at = s, now
        return s

    # --- zeroing (once per sitting) -----------------------------------------------------------------
    def _zero(self) -> None:
        # Zeroing a tool that presses on something would take that force for zero (FDCC would then
        # press harder by as much): refuse while the reading, with the controller's last zero, is large.
        force = float(np.linalg.norm(self._last.tcp_force[:3]))
        if force > ZERO_REFUSE_N:
            self.close()
            raise RuntimeError(
                f"{self.robot_ip}: the TCP force reads {force:.1f} N before zeroing (limit {ZERO_REFUSE_N:g} N): is the tool"
                " touching something? Free it (or check the payload setting), then start the follower again"
            )
        reply = self.client.request("zero_ft")
        if not reply.get("ok"):
            self.close()
            raise RuntimeError(
                f"{self.robot_ip}: zeroFtSensor failed (is the controller's program running, the arm out of a protective stop?)"
                + (f": {reply['error']}" if reply.get("error") else "")
            )
        self.ft_bias = self._mean_wrench(TARE_S)

    def _mean_wrench(self, duration_s: float) -> np.ndarray:
        """The sensor's reading (flange axes, before `ft_bias`) averaged over the packages of `duration_s`."""
        samples, last = [], None
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            s = self._reading(fresh=True)
            if s is not None and s.stamp != last:
                samples.append(self._flange_wrench(s))
                last = s.stamp
            time.sleep(self.dt / 4)
        if not samples:
            raise RuntimeError(f"{self.robot_ip}: no data from the controller while taring the sensor")
        return np.mean(samples, axis=0)

    def _flange_wrench(self, s: ClientState) -> np.ndarray:
        rot = self.kin.fk(s.q, "flange_site").rotation
        return flange_wrench_from_base(s.tcp_force, rot)

    def controller_settings(self, gains: FdccGains | None = None, rate_hz: float = CONTROL_RATE_HZ) -> ControllerSettings:
        """The real arm's control tick: the paper's gains (or `gains`), the 10 Hz Butterworth at the
        loop's rate, and no zeroing of our own (the controller's zeroFtSensor and the tare at start)."""
        return ControllerSettings(self.tcp_offset, gains or FdccGains(), WrenchFilter(rate_hz=rate_hz), zero_each_session=False)

    # --- what the controller reports ----------------------------------------------------------------
    def controller_time(self) -> float:
        """The controller's time of the last data package (s since it started)."""
        self._reading()
        return float(self._last.stamp) if self._last is not None else 0.0

    def data_age_s(self) -> float:
        """How long ago (wall clock) the last new data package was seen."""
        return time.monotonic() - self._last.stamp_seen_at if self._last is not None else float("inf")

    def servoj_counts(self) -> tuple[int, int]:
        """servoJ commands the current client sent, and those it held back (stale data, a link down)."""
        self._reading()
        return (self._last.servoj_sent, self._last.servoj_refused) if self._last is not None else (0, 0)

    def wedged(self) -> bool:
        """Whether the client's own loop has stopped (stuck inside a ur_rtde call)."""
        s = self._reading()
        return s is not None and time.monotonic() - s.heartbeat > HEARTBEAT_STALE_S

    def fault(self) -> str | None:
        """What stops this arm now, as the follower's status names it, or None: `disconnected` (no
        live client, a connection down, no package for STALE_DATA_S), `emergency_stop`,
        `protective_stop` (safety status bits), `script_stopped` (the control script is not running)."""
        s = self._reading()
        if s is None or not (s.receive_connected and s.control_connected) or time.monotonic() - s.stamp_seen_at > STALE_DATA_S:
            return "disconnected"
        if s.safety_bits & (SAFETY_BIT_ROBOT_ESTOP | SAFETY_BIT_ESTOP):
            return "emergency_stop"
        if s.safety_bits & SAFETY_BIT_PROTECTIVE_STOP:
            return "protective_stop"
        return None if s.runtime_state == RUNTIME_PLAYING else "script_stopped"

    def connection_closed(self) -> bool:
        """Whether the client's connection has closed (not merely gone quiet) or the client is gone.
        ur_rtde 1.6.5 cannot open a closed connection again: its control interface would reconnect
        in a loop, restarting the script several times a second; a new client process does it."""
        s = self._reading()
        return s is None or not (s.receive_connected and s.control_connected)

    def restart_script(self) -> None:
        """After the controller stopped the program (a protective stop, the Stop button): upload the
        control script again and wait until it runs. Raises with the reason when it does not."""
        s = self._reading()
        if s is None:
            raise RuntimeError(f"{self.robot_ip}: not connected to the controller")
        if s.safety_bits & (SAFETY_BIT_PROTECTIVE_STOP | SAFETY_BIT_ROBOT_ESTOP | SAFETY_BIT_ESTOP):
            raise RuntimeError(f"{self.robot_ip}: the controller is still stopped: clear the stop on the teach pendant first")
        reply = self.client.request("reupload_script")
        if not reply.get("ok"):
            raise RuntimeError(f"{self.robot_ip}: re-uploading the control script failed {reply.get('error', '')}".rstrip())
        # Running once the packages show it: fault() reads them, and on a loaded machine they arrive
        # a few periods after the script started.
        deadline = time.monotonic() + SCRIPT_START_S
        while (s := self._reading(fresh=True)) is None or s.runtime_state != RUNTIME_PLAYING:
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"{self.robot_ip}: the control script did not start within {SCRIPT_START_S} s (remote control on?)"
                )
            time.sleep(0.005)

    # --- the ArmBackend ---------------------------------------------------------------------------------
    def q(self) -> np.ndarray:
        self._reading()
        return self._last.q.copy()

    def wrench(self) -> np.ndarray:
        self._reading()
        return self._flange_wrench(self._last) - self.ft_bias

    def command(self, q: np.ndarray) -> None:
        # Only to a live client: it sends the servoJ only over live connections on fresh data.
        if self.client is not None and self.client.connected() is True:
            self.client.command(q)

    def step(self) -> None:
        """Nothing to advance: the follower actor's loop keeps the 500 Hz period."""

    def close(self) -> None:
        """Stop servoing and the control script over a live connection, then end the client."""
        if self.client is not None:
            self.client.stop()
