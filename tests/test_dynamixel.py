"""The dynamixel backend against the protocol-2.0 emulator on a pty, with the real dynamixel-sdk."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import zenoh

from actors.backends.dynamixel import DynamixelError, DynamixelLeaderArm, LeaderCalibration
from actors.runtime import free_local_port, router_config, zenoh_config
from core.config import ZenohConfig
from core.messages import FollowerState, decode, encode
from core.robot import HOME_Q, Kinematics
from core.sim.demos import tool_down_rotation
from core.sim.scenes import build_scene
from tools.cli.rig_configs import derive_config
from tools.emulators.dynamixel import (
    ADDR_BUS_WATCHDOG,
    ADDR_OPERATING_MODE,
    ADDR_TORQUE_ENABLE,
    DxlBusEmulator,
    Servo,
    crc16,
    leader_bus,
    status_packet,
    stuff,
    unstuff,
)

pytestmark = pytest.mark.wallclock  # realtime rigs / emulators / namespaces: see conftest.py


def test_crc_and_stuffing_match_the_e_manual():
    assert crc16(bytes.fromhex("FFFFFD000103000 1".replace(" ", ""))) == 0x4E19  # ping ID 1 -> 19 4E
    assert crc16(bytes.fromhex("FFFFFD00FE0900828400040001 02".replace(" ", ""))) == 0xFACE
    body = bytes.fromhex("55 00 FF FF FD 01".replace(" ", ""))
    assert stuff(body) == bytes.fromhex("5500FFFFFDFD01") and unstuff(stuff(body)) == body
    assert status_packet(1, 0, bytes.fromhex("A6000000"))[-2:] == bytes.fromhex("8CC0")


@pytest.fixture
def bus():
    b = leader_bus().start()
    yield b
    b.close()


def dynamixel_rig(path: Path, ns: str, port: int, bus_port: str, actors: list[str]) -> Path:
    """sim-teleop's `actors` on the ideal peg in realtime, its leader on the Dynamixel bus at
    `bus_port`; each actor is started on its own (no exit_with, the leader restarted by default), the
    follower without a camera."""
    return derive_config(
        "sim-teleop",
        path,
        namespace=ns,
        port=port,
        clock="realtime",
        actors=actors,
        remove=[
            "supervisor.exit_with",
            "actors.leader.restart",
            *(f"actors.follower.{k}" for k in ("camera_rate_hz", "camera_width", "camera_height") if "follower" in actors),
        ],
        changes={
            "rig.profile": "ideal",
            "rig.task": "peg-in-hole",
            "actors.leader.backend": "dynamixel",
            "actors.leader.port": bus_port,
        },
    )


def test_backend_configures_reads_and_commands_the_servos(bus):
    cal = LeaderCalibration(offsets=(0.0, -1.5708, 0.0, -1.5708, 0.0, 0.0), signs=(1, 1, -1, 1, 1, 1), gravity_gain=0.0)
    arm = DynamixelLeaderArm(bus.port, calibration=cal)
    try:
        for i in range(1, 7):
            assert bus.value(i, ADDR_OPERATING_MODE, 1) == 0  # current control
            assert bus.value(i, ADDR_TORQUE_ENABLE, 1) == 1
            assert bus.value(i, ADDR_BUS_WATCHDOG, 1) == 5  # 100 ms
        # The operator moves the arm: the host reads the angles through offsets and signs.
        target = np.array([0.3, -1.2, 1.4, -1.0, -1.57, 0.5])
        for k, i in enumerate(range(1, 7)):
            raw = (target[k] - cal.offsets[k]) * cal.signs[k]
            bus.set_position(i, raw)
        q = arm.read()
        assert np.abs(q - target).max() < 2 * np.pi / 4096  # one encoder tick
        # Torques become Goal Current in each model's units, clipped to its Current Limit.
        units = arm.command_torque(np.array([1.0, -0.5, 0.2, 0.1, -0.1, 5.0]))
        time.sleep(0.05)
        assert bus.goal_current(1) == units[0] == round(1.0 * 1000 / 2.69)
        assert bus.goal_current(3) == units[2] == -round(0.2 * 1000 / 2.69)  # sign -1 on joint 3
        assert bus.goal_current(4) == round(0.1 * 1158.73)
        assert bus.goal_current(6) == units[5] == 910  # clipped to the XC330's limit
        assert arm.read() is not None and arm.current[0] == units[0]  # present current follows
    finally:
        arm.close()
    assert bus.value(1, ADDR_TORQUE_ENABLE, 1) == 0


def test_gravity_compensation_pushes_against_gravity(bus):
    arm = DynamixelLeaderArm(bus.port, calibration=LeaderCalibration(coulomb_nm=0.0, viscous_nm_s=0.0))
    try:
        q = np.array([0.0, -0.5, 0.5, -1.57, -1.57, 0.0])  # shoulder lift holding the arm out
        tau = arm.compensation_torque(q, np.zeros(6))
        assert abs(tau[1]) > 0.05 and abs(tau[0]) < 1e-9  # shoulder pan carries no gravity load
    finally:
        arm.close()


def test_bus_watchdog_drops_torque_when_the_host_goes_quiet(bus):
    arm = DynamixelLeaderArm(bus.port)
    try:
        arm.command_torque(np.full(6, 0.2))
        time.sleep(0.02)
        assert bus.goal_current(1) != 0
        time.sleep(0.3)  # no traffic for longer than the 100 ms watchdog
        assert bus.goal_current(1) == 0
        assert bus.value(1, ADDR_BUS_WATCHDOG, 1) == 0xFF
    finally:
        arm.close()


def test_missing_servo_is_a_clear_error():
    bus = DxlBusEmulator([Servo(1), Servo(2)]).start()
    try:
        with pytest.raises(DynamixelError, match="ping servo 3"):
            DynamixelLeaderArm(bus.port)
    finally:
        bus.close()


def test_dynamixel_leader_actor_drives_the_simulated_follower(tmp_path):
    """End to end: emulated servos -> dynamixel-sdk -> leader actor -> Zenoh -> follower actor."""
    bus = leader_bus().start()
    port = free_local_port()
    # Hold the emulated leader where the follower starts, then move it 3 cm along x.
    kin = Kinematics(build_scene("peg-in-hole").tcp_offset)
    start = build_scene("peg-in-hole").center + np.array([0.0, 0.0, 0.06])
    q0 = kin.ik(pin.SE3(tool_down_rotation(), start), HOME_Q)
    for k in range(6):
        bus.set_position(k + 1, q0[k])
    cfg = dynamixel_rig(tmp_path / "rig.toml", "test/dxl", port, bus.port, ["follower", "leader"])
    router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, MUJOCO_GL="egl")
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "tools.cli", "actor", name, "--config", str(cfg)],
            cwd=root,
            env=env,
            stdout=subprocess.PIPE,  # Zenoh's own log lines
            stderr=subprocess.PIPE,
            text=True,
        )
        for name in ("follower", "leader")
    ]
    session = zenoh.open(zenoh_config(ZenohConfig(embedded_router=f"tcp/127.0.0.1:{port}")))
    try:
        states = session.declare_subscriber("test/dxl/follower/state", zenoh.handlers.RingChannel(16))
        episodes = session.declare_subscriber("test/dxl/episodes", zenoh.handlers.FifoChannel(16))
        deadline = time.monotonic() + 60
        moved = False
        target = start + np.array([0.03, 0.0, 0.0])
        q1 = kin.ik(pin.SE3(tool_down_rotation(), target), q0)
        last = None
        while time.monotonic() < deadline:
            sample = states.try_recv()
            if sample is None:
                time.sleep(0.01)
                continue
            last = decode(sample.payload.to_bytes())
            if not moved and last.status == "ok" and np.linalg.norm(np.array(last.position) - start) < 0.002:
                for k in range(6):
                    bus.set_position(k + 1, q1[k])  # the operator moves the leader
                moved = True
            if moved and np.linalg.norm(np.array(last.position) - target) < 0.002:
                break
        assert last is not None and moved, "the follower never settled at the leader's start pose"
        assert np.linalg.norm(np.array(last.position) - target) < 0.002, f"follower at {last.position}, leader at {target}"
    finally:
        ended = {}
        for p in reversed(procs):  # the leader first, as a supervisor stops them: the follower streams on
            p.send_signal(signal.SIGTERM)
            ended[p] = p.communicate(timeout=30)
        outputs = [ended[p] for p in procs]
        logs = [err for _, err in outputs]
        markers = []
        while (sample := episodes.try_recv()) is not None:
            markers.append(decode(sample.payload.to_bytes()))
        session.close()
        router.close()
        bus.close()
    # the operator's session is one demonstration, from the first joints to the leader's stop
    assert [(m.event, m.kind, m.method) for m in markers] == [("start", "demo", "teleop"), ("end", "demo", "teleop")]
    assert markers[0].header.tick == 0 and markers[1].header.tick > 10  # ticks of the joints sent between
    assert all(p.returncode == 0 for p in procs), logs
    assert not [
        line for log in logs for line in log.splitlines() if line.startswith("{") and json.loads(line)["event"] == "crashed"
    ]
    # Stopped while the other streams (500 Hz states, 50 Hz joints): no session closes under a live stream.
    assert not [line for out, _ in outputs for line in out.splitlines() if "ERROR" in line]


def test_the_leader_never_renders_a_forged_wrench(tmp_path):
    """Once, a forged follower_state with a 1e4 N wrench would have been rendered on the real
    leader, limited only by the servos' current limits."""
    bus = leader_bus().start()
    port = free_local_port()
    kin = Kinematics(build_scene("peg-in-hole").tcp_offset)
    q0 = kin.ik(pin.SE3(tool_down_rotation(), build_scene("peg-in-hole").center + np.array([0, 0, 0.06])), HOME_Q)
    for k in range(6):
        bus.set_position(k + 1, q0[k])
    cfg = dynamixel_rig(tmp_path / "rig.toml", "test/ff", port, bus.port, ["leader"])  # waits for no one
    router = zenoh.open(router_config(f"tcp/127.0.0.1:{port}"))
    root = Path(__file__).resolve().parents[1]
    leader = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "actor", "leader", "--config", str(cfg)], cwd=root, stderr=subprocess.PIPE, text=True
    )
    session = zenoh.open(zenoh_config(ZenohConfig(embedded_router=f"tcp/127.0.0.1:{port}")))
    pub = session.declare_publisher("test/ff/follower/state", congestion_control=zenoh.CongestionControl.BLOCK)

    def hold(wrench, seconds=0.8):
        state = FollowerState(
            step=0, q=list(q0), position=[-0.45, -0.13, 0.16], rotvec=[3.14, 0, 0], wrench=list(wrench),
            ref_position=[-0.45, -0.13, 0.16], ref_rotvec=[3.14, 0, 0], status="ok", rejected=0,
        )  # fmt: skip
        end = time.monotonic() + seconds
        sent = 0
        while time.monotonic() < end:
            state.step = sent
            pub.put(encode(state))
            sent += 1
            time.sleep(0.005)
        return np.array([bus.goal_current(i) for i in range(1, 7)]), sent

    try:
        time.sleep(4.0)  # the leader is up and talking to the servos
        compensation, _ = hold([0.0] * 6)
        forged, n_forged = hold([1e4, 0, 0, 0, 0, 0])
        plausible, _ = hold([0.0, 0.0, 60.0, 0.0, 0.0, 0.0])
    finally:
        session.close()
        leader.send_signal(signal.SIGTERM)
        _, err = leader.communicate(timeout=30)
        router.close()
        bus.close()
    assert leader.returncode == 0, err[-2000:]
    np.testing.assert_allclose(forged, compensation, atol=2)  # refused: no feedback rendered at all
    limit_units = np.array([1.0 * 1000 / 2.69] * 3 + [0.25 * 1158.73] * 3)  # the default per-joint torque limits
    feedback = np.abs(plausible - compensation)
    assert np.all(feedback <= limit_units + 2) and feedback.max() > 20  # felt, and bounded
    stopped = [json.loads(line) for line in err.splitlines() if '"stopped"' in line][-1]
    received, accepted, rejected, dropped = stopped["inputs"]["test/ff/follower/state"]
    assert rejected == n_forged and received == accepted + rejected + dropped
