"""The real ur_rtde client (SDU's `ur-rtde`) against the UR controller emulator (tools/emulators/ur/).

Each emulator gets its own loopback address (tests/ur_emu.py).
The emulator runs in a child process: ur_rtde's bindings hold the GIL in their blocking calls.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

rtde_control = pytest.importorskip("rtde_control", reason="ur-rtde is not installed (pip install ur-rtde==1.6.5)")
rtde_receive = pytest.importorskip("rtde_receive", reason="ur-rtde is not installed (pip install ur-rtde==1.6.5)")

from ur_emu import NOISELESS, start_emulator  # noqa: E402

from core.timing import CycleTimer  # noqa: E402

pytestmark = pytest.mark.wallclock  # realtime rigs / emulators / namespaces: see conftest.py


@pytest.fixture(scope="module")
def emu():
    proc = start_emulator(profile=NOISELESS)
    yield proc
    proc.stop()


@pytest.fixture
def clean(emu):
    emu.clear_safety()
    emu.push_tool(None)
    yield emu
    emu.clear_safety()
    emu.push_tool(None)


def test_real_client_servoj_loop(clean):
    emu = clean
    before = emu.get("commands")
    ctrl = rtde_control.RTDEControlInterface(emu.host, 500.0)
    recv = rtde_receive.RTDEReceiveInterface(emu.host, 500.0)
    try:
        assert ctrl.isConnected() and recv.isConnected()
        assert ctrl.isProgramRunning()
        assert "def rtde_control():" in emu.get("script_text")
        assert ctrl.zeroFtSensor() is True

        q0 = np.array(recv.getActualQ())
        np.testing.assert_allclose(q0, emu.q(), atol=1e-6)
        cmds, reads, starts = [], [], []
        for i in range(250):
            t0 = ctrl.initPeriod()
            starts.append(time.perf_counter())
            q = q0.copy()
            q[5] += 0.2 * i / 249  # 0.2 rad in 0.5 s on the wrist
            q[1] -= 0.05 * i / 249
            assert ctrl.servoJ(list(q), 0.0, 0.0, 0.002, 0.1, 300) is True
            cmds.append(q)
            reads.append(recv.getActualQ())
            ctrl.waitPeriod(t0)
        period_ms = np.diff(starts) * 1e3
        print(
            f"servoJ loop through the emulator: period p50 {np.percentile(period_ms, 50):.3f} ms, "
            f"p99 {np.percentile(period_ms, 99):.3f} ms, max {period_ms.max():.3f} ms"
        )
        assert np.percentile(period_ms, 50) == pytest.approx(2.0, abs=0.2)
        # q read back follows the command within the servo lag, a few periods of the ramp (the
        # median: on a loaded machine a read can catch a stalled emulator now and then)
        err = np.abs(np.array(reads) - np.array(cmds))[50:]
        step = np.abs(cmds[-1] - cmds[-2])
        assert (np.median(err, axis=0) <= 5 * step + 1e-5).all(), np.median(err, axis=0) / (step + 1e-12)
        time.sleep(0.1)
        np.testing.assert_allclose(recv.getActualQ(), cmds[-1], atol=1e-3)
        np.testing.assert_allclose(emu.q(), cmds[-1], atol=1e-3)

        # the wrench: what the sim's sensor reads, in base axes, through the client
        emu.push_tool(np.array([0.0, 0.0, 10.0]))
        time.sleep(0.3)
        wrench = np.array(recv.getActualTCPForce())
        np.testing.assert_allclose(wrench, emu.wrench_base(), atol=0.05)
        assert np.linalg.norm(wrench[:3]) > 5.0  # the push is seen
        emu.push_tool(None)

        assert ctrl.servoStop() is True
        ctrl.stopScript()
        time.sleep(0.02)
        assert not emu.get("program_running")
        assert not ctrl.isProgramRunning()
        commands = emu.get("commands") - before
        assert commands[8] == 1 and commands[16] == 1 and commands[255] == 1 and commands[11] >= 250
        assert emu.get("unsupported_commands") == []
    finally:
        ctrl.disconnect()
        recv.disconnect()


def test_protective_stop_refuses_commands(clean):
    emu = clean
    ctrl = rtde_control.RTDEControlInterface(emu.host, 500.0)
    recv = rtde_receive.RTDEReceiveInterface(emu.host, 500.0)
    try:
        q = recv.getActualQ()
        assert ctrl.servoJ(q, 0.0, 0.0, 0.002, 0.1, 300) is True
        emu.protective_stop()
        time.sleep(0.02)
        assert recv.isProtectiveStopped()
        assert not ctrl.isProgramRunning()
        assert ctrl.servoJ(q, 0.0, 0.0, 0.002, 0.1, 300) is False
        assert ctrl.zeroFtSensor() is False
        emu.clear_safety()
        time.sleep(0.02)
        assert not recv.isProtectiveStopped()
        assert ctrl.reuploadScript()
        deadline = time.monotonic() + 1.0
        while not ctrl.isProgramRunning() and time.monotonic() < deadline:
            time.sleep(0.005)
        assert ctrl.isProgramRunning()
        assert ctrl.servoJ(q, 0.0, 0.0, 0.002, 0.1, 300) is True
        ctrl.servoStop()
        ctrl.stopScript()
    finally:
        ctrl.disconnect()
        recv.disconnect()


def test_backend_ur_rtde_arm_against_emulator(clean):
    """The project's backend, unchanged, on the emulated controller."""
    from actors.backends.ur_rtde import UrRtdeArm

    emu = clean
    arm = UrRtdeArm(emu.host)
    try:
        assert emu.get("commands")[8] >= 1  # zeroFtSensor ran at start
        from actors.backends.ur_rtde import RECEIVED

        assert RECEIVED in emu.output_recipes()  # the receive interface asks for what the backend reads
        q0 = arm.q()
        np.testing.assert_allclose(q0, emu.q(), atol=1e-6)
        w = arm.wrench()
        assert w.shape == (6,) and np.abs(w).max() < 0.5  # zeroed, no noise, no contact
        timer = CycleTimer(500)
        for i in range(100):
            q = q0.copy()
            q[5] += 0.05 * i / 99
            arm.command(q)
            arm.step()
            timer.wait()
        time.sleep(0.1)
        sent, held_back = arm.servoj_counts()
        assert sent >= 95 and held_back <= 5, (sent, held_back)  # through the client process, on fresh data
        np.testing.assert_allclose(arm.q(), q, atol=1e-3)
        # a push in world -z on the tool reads, in flange axes, as the sim sensor's own reading
        emu.push_tool(np.array([0.0, 0.0, -8.0]))
        time.sleep(0.3)
        w = arm.wrench()
        rot = arm.kin.fk(arm.q(), "flange_site").rotation
        np.testing.assert_allclose(rot @ w[:3], emu.wrench_base()[:3], atol=0.05)
        emu.push_tool(None)
    finally:
        arm.close()  # stops the script and disconnects both interfaces
    time.sleep(0.02)
    assert not emu.get("program_running")
    assert not arm.client.alive()  # the client process ended with the arm


def test_backend_refuses_to_zero_a_tool_that_presses(clean):
    """A follower (re)started with the tool pressing on something must not take that force for zero."""
    from actors.backends.ur_rtde import UrRtdeArm

    emu = clean
    emu.push_tool(np.array([0.0, 0.0, 30.0]))
    time.sleep(0.2)
    zeroed = emu.get("commands")[8]
    with pytest.raises(RuntimeError, match="before zeroing"):
        UrRtdeArm(emu.host)
    assert emu.get("commands")[8] == zeroed  # no tare taken
    assert not emu.get("program_running")  # and the control script stopped again


def test_the_command_line_injects_faults_and_names_a_bad_line():
    """What `python -m tools.emulators.ur` does with each line typed on its stdin."""
    import socket

    from ur_emu import free_host

    from tools.emulators.ur import RTDE_PORT, UrEmulator
    from tools.emulators.ur.process import inject_fault

    emu = UrEmulator(free_host(), profile=NOISELESS)
    emu.start()
    try:
        assert inject_fault(emu, "away") == "'away': away takes seconds (0-600), e.g. `away 10`"
        assert inject_fault(emu, "stall soon") == "'stall soon': 'soon' is not a number of seconds"
        assert inject_fault(emu, "unplug").startswith("'unplug': not a fault; one of drop, away S, stall S")
        assert inject_fault(emu, "") == ""
        assert inject_fault(emu, "protective_stop") == "injected: protective_stop"
        assert emu.safety_mode != 1  # SAFETY_NORMAL
        assert inject_fault(emu, "clear") == "injected: clear"
        assert inject_fault(emu, "away 0.5") == "injected: away 0.5 s"
        with pytest.raises(ConnectionRefusedError):  # unreachable: refused
            socket.create_connection((emu.host, RTDE_PORT), timeout=1.0)
        time.sleep(0.8)
        socket.create_connection((emu.host, RTDE_PORT), timeout=1.0).close()  # back
        assert emu.away_count == 1
    finally:
        emu.stop()
