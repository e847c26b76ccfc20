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

The package, by subsystem: `check` (the `Check` and the socket helpers), `ur` (the UR controller),
`dynamixel` (the leader's servo bus and calibration), `identity` (keys and certificates: who the
doctor is on the network), `network` (the Zenoh routers and the hosts' clocks), `report` (the whole
report, the table, `main`). Its modules import only the standard library at the top: the ur_rtde
child process imports nothing else.
"""

from tools.lab.doctor.check import CONNECT_TIMEOUT_S, FAIL, OK, SKIP, Check, tcp_connect
from tools.lab.doctor.dynamixel import (
    ADDR_FIRMWARE,
    ADDR_HARDWARE_ERROR,
    HARDWARE_ERRORS,
    MAX_OFFSET_RAD,
    MODEL_NAMES,
    OPERATING_MODES,
    judge_bus,
    judge_calibration,
    leader_checks,
    scan_bus,
)
from tools.lab.doctor.identity import session_config, zenoh_identity
from tools.lab.doctor.network import (
    CLOCK_BOUND_MS,
    CLOCK_PROBE_WAIT_S,
    CLOCK_PROBES,
    ZENOH_TIMEOUT_S,
    RouterTarget,
    check_router,
    clock_key,
    clock_offset,
    judge_clocks,
    listen_state,
    parse_endpoint,
    probe_clock,
    probe_router,
    router_targets,
    zenoh_checks,
)
from tools.lab.doctor.report import load, main, report, run_checks, table
from tools.lab.doctor.ur import (
    DASHBOARD_PORT,
    FT_BIAS_N,
    FT_BIAS_NM,
    FT_NOISE_N,
    FT_NOISE_NM,
    FT_WINDOW_S,
    MIN_POLYSCOPE,
    REMOTE_CONTROL_SINCE,
    ROBOT_MODE_RUNNING,
    RTDE_PORT,
    SAFETY_NORMAL,
    STEP_WHAT,
    UR_RECEIVED,
    UR_SESSION_TIMEOUT_S,
    control_refused,
    judge_ft,
    judge_joints,
    judge_remote,
    judge_version,
    judge_workspace,
    parse_version,
    robot_checks,
    robot_reachable,
    start_pose,
    ur_session,
)

__all__ = [
    "ADDR_FIRMWARE",
    "ADDR_HARDWARE_ERROR",
    "CLOCK_BOUND_MS",
    "CLOCK_PROBES",
    "CLOCK_PROBE_WAIT_S",
    "CONNECT_TIMEOUT_S",
    "Check",
    "DASHBOARD_PORT",
    "FAIL",
    "FT_BIAS_N",
    "FT_BIAS_NM",
    "FT_NOISE_N",
    "FT_NOISE_NM",
    "FT_WINDOW_S",
    "HARDWARE_ERRORS",
    "MAX_OFFSET_RAD",
    "MIN_POLYSCOPE",
    "MODEL_NAMES",
    "OK",
    "OPERATING_MODES",
    "REMOTE_CONTROL_SINCE",
    "ROBOT_MODE_RUNNING",
    "RTDE_PORT",
    "RouterTarget",
    "SAFETY_NORMAL",
    "SKIP",
    "STEP_WHAT",
    "UR_RECEIVED",
    "UR_SESSION_TIMEOUT_S",
    "ZENOH_TIMEOUT_S",
    "check_router",
    "clock_key",
    "clock_offset",
    "control_refused",
    "judge_bus",
    "judge_calibration",
    "judge_clocks",
    "judge_ft",
    "judge_joints",
    "judge_remote",
    "judge_version",
    "judge_workspace",
    "leader_checks",
    "listen_state",
    "load",
    "main",
    "parse_endpoint",
    "parse_version",
    "probe_clock",
    "probe_router",
    "report",
    "robot_checks",
    "robot_reachable",
    "router_targets",
    "run_checks",
    "scan_bus",
    "session_config",
    "start_pose",
    "table",
    "tcp_connect",
    "ur_session",
    "zenoh_checks",
    "zenoh_identity",
]
