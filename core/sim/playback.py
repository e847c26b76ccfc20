"""Play a TCP reference through FDCC on the simulated arm and measure what happened.

References arrive at 50 Hz and are held between arrivals (zero-order hold, as a ROS target-frame
topic feeds FZI's controller); FDCC and the arm run at 500 Hz. The measured pose is the TCP pose
from the joint encoders at the end of each reference period, so measured sample k pairs with
reference sample k.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from core.fdcc import Fdcc, FdccGains, WrenchFilter
from core.robot import HOME_Q, Kinematics
from core.se3 import PoseTrajectory
from core.sim.env import CONTROL_DT, SimArm

DEFAULT_FORCE_LIMIT_N = 50.0  # protective stop threshold on the filtered F/T force


@dataclass
class Execution:
    measured: PoseTrajectory  # TCP pose per reference sample (up to a protective stop)
    forces: np.ndarray  # (T, 3) filtered F/T force per reference sample, base axes, N
    peak_force_n: float  # max filtered force norm over all control ticks
    protective_stop: bool
    stop_index: int | None  # reference sample at which the protective stop fired
    outcome: dict | None = None  # the task's result after the run (SimArm.outcome)


class SimFollower:
    """The simulated arm with its FDCC controller and F/T filter, ready to execute references."""

    def __init__(self, arm: SimArm, gains: FdccGains | None = None, force_limit_n: float = DEFAULT_FORCE_LIMIT_N) -> None:
        self.arm = arm
        self.kin = Kinematics(arm.scene.tcp_offset)
        self.fdcc = Fdcc(arm.scene.tcp_offset, gains=gains)
        self.filter = WrenchFilter(rate_hz=1.0 / CONTROL_DT)
        self.force_limit_n = force_limit_n
        self.ticks_per_reference = 10

    def start_at(self, reference: PoseTrajectory) -> None:
        """Reset the scene with the TCP at the reference's first pose (sensor noise of this reference)."""
        q0 = self.kin.ik(reference.pose(0), HOME_Q)
        self.arm.reset(q0, noise_run=reference.noise_run())
        self.fdcc.reset(self.arm.q())
        self.filter.reset()

    def execute(self, reference: PoseTrajectory, start: bool = True) -> Execution:
        if start:
            self.start_at(reference)
        arm, fdcc, filt = self.arm, self.fdcc, self.filter
        n = len(reference)
        meas_p = np.empty((n, 3))
        meas_r = np.empty((n, 3, 3))
        forces = np.zeros((n, 3))
        peak = 0.0
        stop_at = None
        limit_sq = self.force_limit_n**2
        w = np.zeros(6)
        for k in range(n):
            p_ref, r_ref = reference.positions[k], reference.rotations[k]
            for _ in range(self.ticks_per_reference):
                w = filt(arm.wrench())
                f_sq = w[:3] @ w[:3]
                if f_sq > peak:
                    peak = f_sq
                if f_sq > limit_sq:
                    stop_at = k
                    break
                arm.command(fdcc.step(arm.q(), p_ref, r_ref, w))
                arm.step()
            pose = self.kin.fk(arm.q())
            meas_p[k], meas_r[k] = pose.translation, pose.rotation
            forces[k] = pose.rotation @ w[:3]  # sensor axes = flange axes = TCP axes
            if stop_at is not None:
                # Protective stop: the arm holds where it is and the run ends here, as on the UR.
                fdcc.reset(arm.q())
                arm.command(arm.q())
                n = k + 1
                meas_p, meas_r, forces = meas_p[:n], meas_r[:n], forces[:n]
                break
        return Execution(
            measured=PoseTrajectory(meas_p, meas_r, reference.rate_hz),
            forces=forces,
            peak_force_n=float(np.sqrt(peak)),
            protective_stop=stop_at is not None,
            stop_index=stop_at,
            outcome=arm.outcome(),
        )
