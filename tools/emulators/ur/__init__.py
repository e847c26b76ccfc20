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

The robot: `SimArm` of core/sim (the scene, servo model and F/T sensor of the sim backend, every
parameter from the rig profile it is given: `profile=`, `--profile`/`--plant`; the default profile
otherwise), started at the sim follower's power-on pose. `actual_TCP_force` is the
sim sensor's wrench rotated into base axes (TCP = flange, as the backend expects), less the offset
taken by `zero_ftsensor()`; `actual_TCP_pose` is the flange pose of the project's kinematics.

    python -m tools.emulators.ur --host 127.0.0.1       # serves until Ctrl-C

The package, by protocol and part: `controller` (the simulated robot, registers, runtime and safety
state), `rtde`, `dashboard`, `script` (the three channels), `emulator` (`UrEmulator`: the channels
around one controller, and the 500 Hz loop), `process` (`EmulatorProcess`, a free loopback address,
the command line).
"""

from tools.emulators.ur.controller import (
    CONTROLLER_VERSION,
    DT,
    JOINT_MODE_RUNNING,
    RATE_HZ,
    ROBOT_MODE_RUNNING,
    ROBOT_POWER_ON,
    ROBOT_PROGRAM_RUNNING,
    RUNTIME_PAUSED,
    RUNTIME_PLAYING,
    RUNTIME_STOPPED,
    SAFETY_BIT_ESTOP,
    SAFETY_BIT_NORMAL,
    SAFETY_BIT_PROTECTIVE,
    SAFETY_BIT_ROBOT_ESTOP,
    SAFETY_NORMAL,
    SAFETY_PROTECTIVE_STOP,
    SAFETY_ROBOT_EMERGENCY_STOP,
    Controller,
)
from tools.emulators.ur.dashboard import DASHBOARD_PORT, SERIAL_NUMBER, Dashboard
from tools.emulators.ur.emulator import MAX_CATCH_UP_TICKS, UrEmulator
from tools.emulators.ur.process import EmulatorProcess, free_loopback_host, main, ports_free, realtime_priority
from tools.emulators.ur.rtde import INPUT_TYPES, OUTPUT_TYPES, RTDE_PORT, TYPES, RtdeClient, RtdeServer, packet
from tools.emulators.ur.script import (
    CMD_NONE,
    CMD_PROTECTIVE_STOP,
    CMD_SERVO_STOP,
    CMD_SERVOJ,
    CMD_SPEED_STOP,
    CMD_STOP_SCRIPT,
    CMD_ZERO_FT,
    REALTIME_CMDS,
    SCRIPT_PORT,
    SCRIPT_STATE_DONE,
    SCRIPT_STATE_READY,
    ControlScript,
)

__all__ = [
    "CMD_NONE",
    "CMD_PROTECTIVE_STOP",
    "CMD_SERVOJ",
    "CMD_SERVO_STOP",
    "CMD_SPEED_STOP",
    "CMD_STOP_SCRIPT",
    "CMD_ZERO_FT",
    "CONTROLLER_VERSION",
    "ControlScript",
    "Controller",
    "DASHBOARD_PORT",
    "DT",
    "Dashboard",
    "EmulatorProcess",
    "INPUT_TYPES",
    "JOINT_MODE_RUNNING",
    "MAX_CATCH_UP_TICKS",
    "OUTPUT_TYPES",
    "RATE_HZ",
    "REALTIME_CMDS",
    "ROBOT_MODE_RUNNING",
    "ROBOT_POWER_ON",
    "ROBOT_PROGRAM_RUNNING",
    "RTDE_PORT",
    "RUNTIME_PAUSED",
    "RUNTIME_PLAYING",
    "RUNTIME_STOPPED",
    "RtdeClient",
    "RtdeServer",
    "SAFETY_BIT_ESTOP",
    "SAFETY_BIT_NORMAL",
    "SAFETY_BIT_PROTECTIVE",
    "SAFETY_BIT_ROBOT_ESTOP",
    "SAFETY_NORMAL",
    "SAFETY_PROTECTIVE_STOP",
    "SAFETY_ROBOT_EMERGENCY_STOP",
    "SCRIPT_PORT",
    "SCRIPT_STATE_DONE",
    "SCRIPT_STATE_READY",
    "SERIAL_NUMBER",
    "TYPES",
    "UrEmulator",
    "free_loopback_host",
    "main",
    "packet",
    "ports_free",
    "realtime_priority",
]
