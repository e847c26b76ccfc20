"""The controller behind the channels: the simulated UR5e (`SimArm` of core/sim, started at the sim
follower's power-on pose), the register file RTDE and the control script share, the runtime and
safety state with its fault injection, what the arm is told to do (a servo target or a hold) and
the state each tick reports. `actual_TCP_force` is the sim sensor's wrench rotated into base axes
(TCP = flange, as the backend expects), less the offset `zero_ftsensor()` took; `actual_TCP_pose`
is the flange pose of the project's kinematics.

Every channel takes `lock` around what it reads or changes here."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from core.sim.profile import RigProfile


RATE_HZ = 500
DT = 1.0 / RATE_HZ
CONTROLLER_VERSION = (5, 15, 0, 0)  # major, minor, bugfix, build (e-Series, PolyScope 5.15)

# Runtime states, robot modes, safety modes and status bits (UR's RTDE guide).
RUNTIME_STOPPED, RUNTIME_PLAYING, RUNTIME_PAUSED = 1, 2, 4
ROBOT_MODE_RUNNING = 7
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP, SAFETY_ROBOT_EMERGENCY_STOP = 1, 3, 7
ROBOT_POWER_ON, ROBOT_PROGRAM_RUNNING = 1 << 0, 1 << 1
SAFETY_BIT_NORMAL, SAFETY_BIT_PROTECTIVE, SAFETY_BIT_ROBOT_ESTOP, SAFETY_BIT_ESTOP = 1 << 0, 1 << 2, 1 << 6, 1 << 7
JOINT_MODE_RUNNING = 253


class Controller:
    """The simulated robot and the controller's state (see the module docstring)."""

    def __init__(self, task: str, profile: RigProfile, input_names: Iterable[str], log: Callable[[str], None]) -> None:
        from core.robot import Kinematics
        from core.sim.plant import arm_for, power_on_q

        self._log = log
        self.sim = arm_for(task, (0.0, 0.0), profile)  # every plant parameter from the profile
        self.q0 = power_on_q(self.sim.scene)
        self.sim.reset(self.q0)
        self.kin = Kinematics()
        self.lock = threading.RLock()  # the sim, registers and robot state
        # registers, by name
        self.inputs: dict[str, object] = {n: 0 for n in input_names}
        self.inputs["external_force_torque"] = [0.0] * 6
        self.outputs: dict[str, float | int] = {}
        for i in range(48):
            self.outputs[f"output_int_register_{i}"] = 0
            self.outputs[f"output_double_register_{i}"] = 0.0
        # robot state
        self.runtime_state = RUNTIME_STOPPED
        self.safety_mode = SAFETY_NORMAL
        self.safety_bits = SAFETY_BIT_NORMAL
        self.program_stopped_at_s: float | None = None
        self.servoing = False
        self.servo_target = self.q0.copy()
        self.servo_params = (DT, 0.1, 300.0)  # time, lookahead, gain of the last servoJ
        self.hold_q = self.q0.copy()
        self.ft_offset = np.zeros(6)  # sensor frame, taken by zero_ftsensor()
        self.text_messages: list[str] = []
        self.tick = 0
        self.sim_time = 0.0
        self.state: dict[str, object] = {}

    @property
    def program_running(self) -> bool:
        return self.runtime_state == RUNTIME_PLAYING

    def q(self) -> np.ndarray:
        with self.lock:
            return self.sim.q()

    def push_tool(self, force_world: np.ndarray | None, torque_world: np.ndarray | None = None) -> None:
        """An external force (and torque) on the tool, world axes, until called with None."""
        with self.lock:
            body = self.sim._tool_body
            if force_world is None:
                self.sim.data.xfrc_applied[body] = 0.0
            else:
                tq = np.zeros(3) if torque_world is None else np.asarray(torque_world, float)
                self.sim.data.xfrc_applied[body] = np.concatenate([np.asarray(force_world, float), tq])

    # --- runtime and safety ----------------------------------------------------------------------
    def protective_stop(self) -> None:
        """A protective stop: the arm holds where it is, the program stops, safety bits say so."""
        with self.lock:
            self.safety_mode = SAFETY_PROTECTIVE_STOP
            self.safety_bits = SAFETY_BIT_PROTECTIVE
            self.halt_program()

    def emergency_stop(self) -> None:
        with self.lock:
            self.safety_mode = SAFETY_ROBOT_EMERGENCY_STOP
            self.safety_bits = SAFETY_BIT_ROBOT_ESTOP | SAFETY_BIT_ESTOP
            self.halt_program()

    def clear_safety(self) -> None:
        """What `unlock protective stop` (or releasing the e-stop and powering on) does."""
        with self.lock:
            self.safety_mode = SAFETY_NORMAL
            self.safety_bits = SAFETY_BIT_NORMAL

    def play_program(self) -> None:
        """A program starts: the arm holds where it is until the program servos it."""
        self.servoing = False
        self.hold_q = self.sim.q()
        self.runtime_state = RUNTIME_PLAYING

    def halt_program(self) -> None:
        if self.runtime_state != RUNTIME_STOPPED:
            self._log("program stopped")
            # the controller time of the last package that still showed it running (the next shows the stop)
            self.program_stopped_at_s = self.sim_time
        self.runtime_state = RUNTIME_STOPPED
        self.servoing = False
        self.hold_q = self.sim.q()

    # --- the arm, each 2 ms tick (the caller holds the lock) -------------------------------------
    def step(self) -> None:
        if self.servoing and self.safety_mode == SAFETY_NORMAL:
            self.sim.command(self.servo_target)
        else:
            self.sim.command(self.hold_q)
        self.sim.step()
        self.sim_time += DT
        self.tick += 1

    def skip(self, ticks: int) -> None:
        """Ticks dropped from the schedule: the controller's clock (RTDE's `timestamp`, its time
        since start) advances by them as a real controller's does; the arm is not stepped."""
        self.sim_time += ticks * DT
        self.tick += ticks

    def update_state(self) -> None:
        """What the controller reports now (RTDE's output variables by name)."""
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
        self.state = st
