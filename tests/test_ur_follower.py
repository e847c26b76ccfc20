"""The follower actor on the real UR path: `backend = "ur_rtde"`, the real ur_rtde 1.6.5 client, the
UR controller emulator (tools/emulators/ur/) as the robot. Faults the controller reports reach the
follower's status and are driven from outside, as a lab would meet them: a protective stop, the
program stopped, a stall, the connection dropped, the controller gone.
"""

from __future__ import annotations

import signal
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


def wait_new_status(out: Outsider, status: str, since: int, proc, timeout: float = 30.0):
    """The first state after the `since`-th one with `status` (a restarted follower's own)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for s in out.states[since:]:
            if s.status == status:
                return s
        time.sleep(0.01)
    raise AssertionError(f"no {status!r} state from the new follower; its log ends:\n" + proc.log_path.read_text()[-3000:])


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

        # 5. the connections dropped: the client process is replaced, the follower stays up and
        # holds; the stream is followed again (with an approach), the sensor not zeroed again
        zeroed = emu.get("commands")[8]
        emu.drop_connections()
        wait_status(out, "disconnected")
        wait_status(out, "ok", proc=proc)
        assert proc.poll() is None
        assert emu.get("commands")[8] == zeroed
        assert events(proc, "reconnected"), proc.log_path.read_text()[-2000:]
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


def test_a_controller_that_stays_away_past_reconnect_s_ends_the_follower(tmp_path, emu, actor_process):  # noqa: F811 - the fixture of test_hostile
    """The controller gone for good (powered down): the follower tries again and again for
    `reconnect_s`, reporting `disconnected`, then exits non-zero naming the loss (its restart
    policy decides)."""
    port = free_local_port()
    cfg = follower_config(tmp_path, "t/ur2", port, emu.host, {"actors.follower.reconnect_s": 2.0})
    proc = actor_process(cfg, "follower", port)
    out = Outsider(port, "t/ur2")
    try:
        assert out.latest().status == "holding"
        emu.stop()  # the controller powered down
        wait_status(out, "disconnected")
        code = proc.wait(timeout=30)
    finally:
        out.close()
    text = proc.log_path.read_text()
    assert code == 1, (code, text[-2000:])
    assert "the robot controller was lost for" in text and "reconnect_s 2" in text, text[-2000:]
    assert len(events(proc, "reconnect_failed")) >= 2, text[-2000:]
    assert out.latest().status == "disconnected"  # said before it went


def test_the_follower_rides_through_drops_stalls_and_an_absent_controller(tmp_path, emu, actor_process):  # noqa: F811 - the fixture of test_hostile
    """20 dropped connections and 20 stalls at random moments of a followed stream, then the
    controller unreachable for 10 s: the follower never exits, reports `disconnected` each time,
    reconnects (a new client process where the old one's connection closed or stayed silent),
    holds where the arm is and follows the stream again; the sensor is zeroed once, at the start,
    and the arm never jumps. Then the follower killed and started again in the same launch keeps
    the sitting's zero; in a new launch it zeroes afresh."""
    rng = np.random.default_rng(26)
    port = free_local_port()
    cfg = follower_config(tmp_path, "t/ur4", port, emu.host)
    proc = actor_process(cfg, "follower", port, "--launch", "sitting-1")
    out = Outsider(port, "t/ur4")
    stream = None
    lost = {"drop": 0, "stall": 0}
    try:
        s0 = wait_status(out, "holding", proc=proc)
        assert emu.get("commands")[8] == 1  # zeroFtSensor, once
        stream = Stream(out, s0.position, s0.rotvec)
        stream.on.set()
        wait_status(out, "ok", proc=proc)
        for kind in ("drop", "stall"):
            for _ in range(20):
                time.sleep(float(rng.uniform(0.1, 0.8)))  # a random moment of the stream
                if kind == "drop":
                    emu.drop_connections()
                else:
                    emu.delay_next_package(float(rng.uniform(0.1, 1.6)))
                wait_status(out, "disconnected", proc=proc)
                lost[kind] += 1
                wait_status(out, "ok", timeout=30.0, proc=proc)
                assert proc.poll() is None
        # the controller unreachable for 10 s: connections refused all along, then back
        clients = len(events(proc, "reconnecting"))
        emu.go_away(10.0)
        wait_status(out, "disconnected", proc=proc)
        time.sleep(9.0)
        assert out.latest().status == "disconnected" and proc.poll() is None
        servoj_away = emu.get("commands")[CMD_SERVOJ]
        wait_status(out, "ok", timeout=30.0, proc=proc)
        assert len(events(proc, "reconnect_failed")) >= 3  # tried, refused, tried again
        assert len(events(proc, "reconnecting")) > clients
        assert emu.get("commands")[CMD_SERVOJ] > servoj_away  # followed again after it came back
        assert emu.get("commands")[8] == 1  # never zeroed again
        q_before = emu.q()
    finally:
        if stream is not None:
            stream.close()
    states = list(out.states)
    steps = np.linalg.norm(np.diff(np.array([s.position for s in states]), axis=0), axis=1)
    reconnected = len(events(proc, "reconnected"))
    print(f"{lost} losses, {reconnected} reconnections; largest step between states {steps.max() * 1e3:.3f} mm")
    assert lost == {"drop": 20, "stall": 20}
    assert steps.max() < 5e-4, steps.max()  # the stream holds one pose: any motion is a fault's doing
    kept = events(proc, "sensor_zero")[-1]
    assert kept["kept"] is False

    # a follower that dies (SIGKILL: no chance to clean up) and starts again in the same launch
    proc.kill()
    proc.wait(timeout=10)
    again = actor_process(cfg, "follower", port, "--launch", "sitting-1")
    back = wait_new_status(out, "holding", len(out.states), again)
    assert events(again, "sensor_zero")[-1]["kept"] is True
    assert events(again, "sensor_zero")[-1]["bias"] == kept["bias"]
    assert emu.get("commands")[8] == 1
    np.testing.assert_allclose(emu.q(), q_before, atol=2e-3)
    np.testing.assert_allclose(back.position, states[-1].position, atol=5e-4)
    again.send_signal(signal.SIGTERM)
    assert again.wait(timeout=30) == 0
    fresh = actor_process(cfg, "follower", port, "--launch", "sitting-2")
    wait_new_status(out, "holding", len(out.states), fresh)
    assert events(fresh, "sensor_zero")[-1]["kept"] is False
    assert emu.get("commands")[8] == 2
    out.close()
