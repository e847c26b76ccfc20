"""The follower actor on the real UR path: `backend = "ur_rtde"`, the real ur_rtde 1.6.5 client, the
UR controller emulator (tools/emulators/ur/) as the robot. Faults the controller reports reach the
follower's status and are driven from outside, as a lab would meet them: a protective stop, the
program stopped, a stall, the connection dropped, the controller gone.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rtde_control", reason="ur-rtde is not installed (pip install ur-rtde==1.6.5)")

from test_hostile import Outsider, actor_process, config, pose_cmd  # noqa: E402, F401 - actor_process: a fixture
from ur_emu import NOISELESS, start_emulator  # noqa: E402

from actors.runtime import free_local_port  # noqa: E402
from tools.adversarial.chaos import log_events  # noqa: E402
from tools.emulators.ur import DT  # noqa: E402

pytestmark = pytest.mark.wallclock  # realtime rigs / emulators / namespaces: see conftest.py

CMD_SERVOJ = 11


@pytest.fixture
def emu():
    proc = start_emulator(profile=NOISELESS)
    yield proc
    proc.stop()


def follower_config(tmp_path: Path, ns: str, port: int, host: str, changes: dict | None = None) -> Path:
    """sim-refine's follower on the ur_rtde backend, its controller at `host`."""
    ur = {"actors.follower.backend": "ur_rtde", "actors.follower.robot_ip": host, **(changes or {})}
    return config(tmp_path, ns, port, "realtime", ["follower"], ur, task="flat-erase")


class Stream:
    """A producer of the wire doc's pose commands at 50 Hz: one pose, ticks counting up."""

    def __init__(self, out: Outsider, position, rotvec) -> None:
        self.pub = out.session.declare_publisher(out.keys.follower_cmd_pose)
        self.position, self.rotvec = list(position), list(rotvec)
        self.tick = 0
        self.sent = 0
        self.on = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self.on.is_set():
                self.tick += 1
                self.pub.put(pose_cmd(self.position, self.rotvec, self.tick))
                self.sent += 1
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def wait_status(out: Outsider, status: str, timeout: float = 20.0, proc=None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = out.latest()
        if s.status == status:
            return s
        time.sleep(0.005)
    log = "" if proc is None else f"; the follower (exit {proc.poll()}) log ends:\n" + proc.log_path.read_text()[-3000:]
    raise AssertionError(f"follower status stayed {out.latest().status!r}, expected {status!r}{log}")


def reset_once_cleared(out: Outsider, timeout: float = 10.0) -> dict:
    """`@rpc/reset` after the controller has cleared a stop: retried while the controller's data
    (the next packages, late on a loaded machine) still shows it, as an operator would."""
    deadline = time.monotonic() + timeout
    while True:
        ok, reply = out.rpc("follower", "reset")
        if ok or "still reports" not in reply.get("error", "") or time.monotonic() > deadline:
            assert ok and reply["cleared"] is True, reply
            return reply
        time.sleep(0.05)


def events(proc, name: str) -> list[dict]:
    return [e for e in log_events(proc.log_path) if e.get("event") == name]


def test_controller_faults_stop_the_follower_and_clear_only_by_reset(tmp_path, emu, actor_process):  # noqa: F811 - the fixture of test_hostile
    port = free_local_port()
    cfg = follower_config(tmp_path, "t/ur", port, emu.host)
    proc = actor_process(cfg, "follower", port)
    out = Outsider(port, "t/ur")
    stream = None
    try:
        s0 = out.latest()
        assert s0.status == "holding"
        np.testing.assert_allclose(s0.q, emu.q(), atol=1e-3)  # the emulated arm, read through RTDE
        stream = Stream(out, s0.position, s0.rotvec)
        stream.on.set()
        wait_status(out, "ok")

        # 1. a protective stop of the controller: status, nothing commanded, commands refused
        emu.protective_stop()
        stopped = wait_status(out, "protective_stop")
        servoj_at_stop = emu.get("commands")[CMD_SERVOJ]
        time.sleep(0.3)
        late = out.latest()
        assert late.status == "protective_stop"
        assert late.rejected >= stopped.rejected + 10  # 0.3 s of the 50 Hz stream, each refused
        assert emu.get("commands")[CMD_SERVOJ] == servoj_at_stop  # the follower sent nothing
        ok, reply = out.rpc("follower", "reset")  # the controller has not cleared it: refused
        assert not ok and "protective_stop" in reply["error"] and "teach pendant" in reply["error"], reply
        assert out.latest().status == "protective_stop"
        emu.clear_safety()  # the operator unlocks it on the pendant; the program stays stopped
        time.sleep(0.1)
        assert out.latest().status == "protective_stop"  # latched: only @rpc/reset clears it
        reset_once_cleared(out)
        assert emu.get("program_running")  # the reset uploaded the control script again
        wait_status(out, "ok")  # the stream is followed again (it starts with an approach)

        # 2. the program stopped by the controller: seen on the first packages that show it
        emu.stop_program()
        wait_status(out, "script_stopped")
        fault = events(proc, "controller_fault")[-1]
        assert fault["fault"] == "script_stopped"
        lag = fault["controller_time_s"] - emu.get("program_stopped_at_s")
        print(f"script stop seen {lag * 1000:.1f} ms (controller time) after the last package showing it running")
        # Checked every control step, so it is the first package the follower reads after the stop: on a quiet
        # machine the next one (2 ms); a loaded machine's late loop reads a later one (6 ms seen with two CPU hogs).
        assert DT * 0.5 < lag <= 10 * DT + 1e-6, lag
        ok, reply = out.rpc("follower", "reset")
        assert ok and reply["cleared"] is True, reply
        wait_status(out, "ok")

        # 3. an emergency stop: its own status, cleared like a protective stop
        emu.emergency_stop()
        wait_status(out, "emergency_stop")
        ok, reply = out.rpc("follower", "reset")
        assert not ok and "emergency_stop" in reply["error"], reply
        emu.clear_safety()
        reset_once_cleared(out)
        wait_status(out, "ok")

        # 4. the controller's data stalls for 0.3 s (a late package): stopped while it lasts, then back
        emu.delay_next_package(0.3)
        wait_status(out, "disconnected")
        wait_status(out, "ok")
        assert events(proc, "connection_back"), proc.log_path.read_text()[-2000:]

        # 5. the connections dropped: ur_rtde cannot reopen them in one process (its control interface
        # reconnects in a loop, restarting the script), so the follower ends: it reports `disconnected`
        # and exits 1 or, when a servoJ was in flight at the drop, ur_rtde's two reconnections at once
        # crash it first (SIGSEGV inside librtde, ~1 run in 8 here). Either way nothing runs on after.
        q_before = emu.q()
        uploads = emu.get("script_uploads")
        emu.drop_connections()
        code = proc.wait(timeout=20)
        text = proc.log_path.read_text()
        assert code in (1, -11), (code, text[-2000:])
        if code == 1:
            lost = events(proc, "crashed")[-1]["error"]
            assert "ControllerLost" in lost and "connection to the robot controller closed" in lost, lost
            assert out.latest().status == "disconnected"  # said before it went
        else:
            assert "Robot is disconnected, reconnecting" in text, text[-2000:]  # ur_rtde's own, in its crash
        time.sleep(0.5)  # with the process gone nothing uploads the control script again
        settled = emu.get("script_uploads")
        time.sleep(0.5)
        assert emu.get("script_uploads") == settled <= uploads + 20
        np.testing.assert_allclose(emu.q(), q_before, atol=2e-3)  # the arm stayed where it was
    finally:
        if stream is not None:
            stream.close()
        out.close()
    statuses = [s.status for s in out.states]
    for name in ("protective_stop", "script_stopped", "disconnected", "emergency_stop"):
        assert name in statuses
    # nowhere did the measured tool jump (the stream holds one pose: any motion is a fault's doing)
    steps = np.linalg.norm(np.diff(np.array([s.position for s in out.states]), axis=0), axis=1)
    assert steps.max() < 5e-4, steps.max()


def test_a_controller_that_stays_away_ends_the_follower(tmp_path, emu, actor_process):  # noqa: F811 - the fixture of test_hostile
    """The controller gone (its connections closed): the follower reports it and exits non-zero
    (its restart policy decides what next)."""
    port = free_local_port()
    cfg = follower_config(tmp_path, "t/ur2", port, emu.host)
    proc = actor_process(cfg, "follower", port)
    out = Outsider(port, "t/ur2")
    try:
        assert out.latest().status == "holding"
        emu.stop()  # the controller powered down
        code = proc.wait(timeout=30)
    finally:
        out.close()
    text = proc.log_path.read_text()
    assert code in (1, -11), (code, text[-2000:])  # -11: ur_rtde crashed in its own reconnection (above)
    if code == 1:
        assert "connection to the robot controller closed" in text, text[-2000:]
        assert out.latest().status == "disconnected"


def test_a_controller_that_goes_quiet_past_reconnect_s_ends_the_follower(tmp_path, emu, actor_process):  # noqa: F811 - the fixture of test_hostile
    """No data on a live connection (a stalled controller) for longer than `reconnect_s`: the same
    exit, naming the silence; shorter stalls are ridden through (the faults test, `connection_back`)."""
    port = free_local_port()
    cfg = follower_config(tmp_path, "t/ur3", port, emu.host, {"actors.follower.reconnect_s": 0.5})
    proc = actor_process(cfg, "follower", port)
    out = Outsider(port, "t/ur3")
    try:
        assert out.latest().status == "holding"
        emu.delay_next_package(3.0)
        wait_status(out, "disconnected")
        assert proc.wait(timeout=30) == 1
    finally:
        out.close()
    text = proc.log_path.read_text()
    assert "no data from the robot controller" in text and "reconnect_s 0.5" in text, text[-2000:]
