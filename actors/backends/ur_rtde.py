"""The real UR5e follower through RTDE (SDU's `ur_rtde`): servoJ at 500 Hz. UNTESTED ON HARDWARE.

No robot is reachable from where this project is developed: the backend runs against
`tools/emulators/ur/`, a UR e-Series controller whose robot is the simulated UR5e, through the
real ur_rtde 1.6.5 client (tests/test_ur_emulator.py); a real controller has never driven it. Try it
first with the robot in reduced mode and a hand on the e-stop.

Set-up expected on the robot: the TCP configured as the flange (all zero) so that
`getActualTCPForce()` is the wrench at the flange, in base axes; the payload set to the tool's mass,
so the controller's own gravity compensation matches. `zeroFtSensor()` runs once at start, with the
tool in free space and the arm still; the backend then averages the sensor for TARE_S and removes
what is left. The controller's tare is taken from the reading of one moment, so it keeps that
moment's noise as a bias (measured on the emulator, whose sensor is the sim's, 1 N noise: 1.7 N,
which FDCC's 300 N/m turns into 5.7 mm of tool offset in free space); the average leaves ~0.1 N.
"""

from __future__ import annotations

import contextlib
import time

import numpy as np
import pinocchio as pin

from core.fdcc import FdccGains, WrenchFilter
from core.follower import ControllerSettings
from core.robot import Kinematics
from core.timing import CONTROL_RATE_HZ

SERVOJ_LOOKAHEAD_S = 0.1  # ur_rtde defaults: lookahead 0.03-0.2 s, gain 100-2000
SERVOJ_GAIN = 300
# The RTDE outputs the backend reads (names as ur_rtde's receive interface knows them).
RECEIVED = ["timestamp", "actual_q", "actual_TCP_force", "robot_status_bits", "safety_status_bits", "runtime_state"]
RUNTIME_PLAYING = 2  # runtime_state: the control script is running
SAFETY_BIT_PROTECTIVE_STOP, SAFETY_BIT_ROBOT_ESTOP, SAFETY_BIT_ESTOP = 1 << 2, 1 << 6, 1 << 7  # safety_status_bits
# No new data package for this long (500 Hz: 25 packages) = the controller is not reachable. A late
# package or two (a loaded robot PC, a switch) must not stop the arm; a pulled cable must.
STALE_DATA_S = 0.05
COMMAND_STALE_S = 0.01  # no servoJ on data older than this (5 packages): the connection may be going
SCRIPT_START_S = 1.0  # a re-uploaded control script must be running within this
ZERO_REFUSE_N = 15.0  # no zeroing at start while the sensor reads more than this (a tool in contact)
TARE_S = 0.2  # after zeroFtSensor: the sensor averaged this long (100 packages), the rest subtracted


def ur_tool_offset(tcp_z_m: float = 0.08) -> pin.SE3:
    """Flange -> TCP of the real tool (a straight tool along the flange's z axis)."""
    return pin.SE3(np.eye(3), np.array([0.0, 0.0, tcp_z_m]))


def flange_wrench_from_base(wrench_base: np.ndarray, rot_base_flange: np.ndarray) -> np.ndarray:
    """RTDE's TCP force (flange origin, base axes) into the sensor frame FDCC expects (flange axes)."""
    w = np.asarray(wrench_base, float)
    return np.concatenate([rot_base_flange.T @ w[:3], rot_base_flange.T @ w[3:]])


class UrRtdeArm:
    """The `ArmBackend` of core/follower.py for a real UR e-Series arm."""

    def __init__(self, robot_ip: str, rate_hz: float = CONTROL_RATE_HZ, tcp_z_m: float = 0.08) -> None:
        if not robot_ip:
            raise ValueError("follower backend ur_rtde needs robot_ip (e.g. 192.168.1.10)")
        try:
            import rtde_control
            import rtde_receive
        except ImportError as exc:
            raise RuntimeError("the ur_rtde backend needs the ur-rtde package: pip install 'hasten[ur]'") from exc
        self._rtde_control, self._rtde_receive = rtde_control, rtde_receive
        self.robot_ip, self.rate_hz = robot_ip, rate_hz
        self.tcp_offset = ur_tool_offset(tcp_z_m)
        self.dt = 1.0 / rate_hz
        self.control = self.receive = None
        self.abandoned = False  # set by the follower once the link failed: nothing more is sent on it
        self._connect()
        self.kin = Kinematics()
        # Zeroing a tool that presses on something would take that force for zero (FDCC would then
        # press harder by as much): refuse while the reading, with the controller's last zero, is large.
        force = float(np.linalg.norm(self.receive.getActualTCPForce()[:3]))
        if force > ZERO_REFUSE_N:
            self.close()
            raise RuntimeError(
                f"{robot_ip}: the TCP force reads {force:.1f} N before zeroing (limit {ZERO_REFUSE_N:g} N): is the tool"
                " touching something? Free it (or check the payload setting), then start the follower again"
            )
        if not self.control.zeroFtSensor():
            self.close()
            raise RuntimeError(
                f"{robot_ip}: zeroFtSensor failed (is the controller's program running, the arm out of a protective stop?)"
            )
        self.ft_bias = np.zeros(6)
        self.ft_bias = self._mean_wrench(TARE_S)

    def controller_settings(self, gains: FdccGains | None = None, rate_hz: float = CONTROL_RATE_HZ) -> ControllerSettings:
        """The real arm's control tick: the paper's gains (or `gains`), the 10 Hz Butterworth at the
        loop's rate, and no zeroing of our own (the controller's zeroFtSensor and the tare at start)."""
        return ControllerSettings(self.tcp_offset, gains or FdccGains(), WrenchFilter(rate_hz=rate_hz), zero_each_session=False)

    def _mean_wrench(self, duration_s: float) -> np.ndarray:
        """The sensor's reading (flange axes) averaged over the data packages of `duration_s`."""
        samples, last = [], None
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            stamp = self.receive.getTimestamp()
            if stamp != last:
                samples.append(self.wrench())
                last = stamp
            time.sleep(self.dt / 4)
        return np.mean(samples, axis=0) + self.ft_bias

    def _connect(self) -> None:
        """Both RTDE interfaces, new (the control one uploads its script and waits for it to run)."""
        self.control = self._rtde_control.RTDEControlInterface(self.robot_ip, self.rate_hz)
        # Only what this backend reads (the default asks for every output the client knows).
        self.receive = self._rtde_receive.RTDEReceiveInterface(self.robot_ip, self.rate_hz, RECEIVED)
        self._last_stamp, self._stamp_seen_at = self.receive.getTimestamp(), time.monotonic()

    def controller_time(self) -> float:
        """The controller's time of the last data package (s since it started)."""
        return float(self._last_stamp)

    def data_age_s(self) -> float:
        """How long ago (wall clock) the last new data package was seen."""
        return time.monotonic() - self._stamp_seen_at

    def _fresh_data_age(self) -> float:
        """The data's age now: a package with a new controller timestamp resets it."""
        stamp, now = self.receive.getTimestamp(), time.monotonic()
        if stamp != self._last_stamp:
            self._last_stamp, self._stamp_seen_at = stamp, now
        return now - self._stamp_seen_at

    def fault(self) -> str | None:
        """What stops this arm now, as the follower's status names it, or None. Read from the last
        data package (the receive interface's thread keeps it current, 500 Hz): `disconnected`
        (no package for STALE_DATA_S, or a connection down), `emergency_stop`, `protective_stop`
        (safety status bits), `script_stopped` (the control script is not running)."""
        receive = self.receive
        try:
            if not receive.isConnected() or self._fresh_data_age() > STALE_DATA_S or not self.control.isConnected():
                return "disconnected"
            # The runtime state before the safety bits: a package that lands between the two reads
            # then shows a stop's bits with it, never a stopped program without the stop's bits.
            running = receive.getRuntimeState() == RUNTIME_PLAYING
            bits = receive.getSafetyStatusBits()
        except Exception:  # noqa: BLE001 - ur_rtde throws from a connection its threads gave up on
            return "disconnected"
        if bits & (SAFETY_BIT_ROBOT_ESTOP | SAFETY_BIT_ESTOP):
            return "emergency_stop"
        if bits & SAFETY_BIT_PROTECTIVE_STOP:
            return "protective_stop"
        return None if running else "script_stopped"

    def connection_closed(self) -> bool:
        """Whether a connection to the controller has closed (not merely gone quiet). ur_rtde 1.6.5
        cannot open it again in this process: the receive interface stays closed, and the control
        interface's own thread reconnects in a loop (the flag that sends it there is never reset),
        stopping and uploading the control script several times a second (measured on the emulator:
        eight a second, forever). Only the process's end stops that; `close()` then leaves both alone."""
        try:
            return not self.receive.isConnected() or not self.control.isConnected()
        except Exception:  # noqa: BLE001 - ur_rtde throws from a connection its threads gave up on
            return True

    def restart_script(self) -> None:
        """After the controller stopped the program (a protective stop, the Stop button): upload the
        control script again and wait until it runs. Raises with the reason when it does not."""
        if self.receive.getSafetyStatusBits() & (SAFETY_BIT_PROTECTIVE_STOP | SAFETY_BIT_ROBOT_ESTOP | SAFETY_BIT_ESTOP):
            raise RuntimeError(f"{self.robot_ip}: the controller is still stopped: clear the stop on the teach pendant first")
        if not self.control.reuploadScript():
            raise RuntimeError(f"{self.robot_ip}: re-uploading the control script failed")
        # Running once the control interface says so and the data packages show it too: fault() reads
        # the packages, which on a loaded machine arrive a few periods after the script started.
        deadline = time.monotonic() + SCRIPT_START_S
        while not (self.control.isProgramRunning() and self.receive.getRuntimeState() == RUNTIME_PLAYING):
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"{self.robot_ip}: the control script did not start within {SCRIPT_START_S} s (remote control on?)"
                )
            time.sleep(0.005)

    def q(self) -> np.ndarray:
        return np.array(self.receive.getActualQ())

    def wrench(self) -> np.ndarray:
        q = self.q()
        rot = self.kin.fk(q, "flange_site").rotation
        return flange_wrench_from_base(np.array(self.receive.getActualTCPForce()), rot) - self.ft_bias

    def command(self, q: np.ndarray) -> None:
        # Only over a live connection: once the receive side has lost the controller (or its data is
        # late), ur_rtde's control interface is reconnecting in its own thread, and a servoJ then can
        # block, holding the GIL, for as long as that takes (the whole follower stops). A lost
        # connection throws: the next fault() reports it, and nothing is sent again. A servoJ on a
        # control connection already lost makes ur_rtde reconnect it inside the call (script
        # re-uploaded, the GIL held): it is not sent; the follower's own reconnection does that.
        if not self.receive.isConnected() or self._fresh_data_age() > COMMAND_STALE_S or not self.control.isConnected():
            return
        with contextlib.suppress(Exception):
            self.control.servoJ(list(map(float, q)), 0.0, 0.0, self.dt, SERVOJ_LOOKAHEAD_S, SERVOJ_GAIN)

    def step(self) -> None:
        """Nothing to advance: the follower actor's loop keeps the 500 Hz period."""

    def close(self) -> None:
        """Stop servoing and the control script, then disconnect both interfaces (whatever failed)."""
        if self.control is None or self.abandoned or self.connection_closed():
            return  # a closed connection: servoStop would reconnect inside the call; the process's end cleans up
        try:
            if self.control.isConnected() and self.control.isProgramRunning():
                self.control.servoStop()
                self.control.stopScript()
        finally:
            self.control.disconnect()
            self.receive.disconnect()
