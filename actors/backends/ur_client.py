"""ur_rtde in a process of its own, so that nothing it does can freeze or end the follower.

ur_rtde 1.6.5's Python calls hold the GIL while they block (a servoJ on a connection that is going,
the control interface's constructor), its control interface reconnects in an endless loop once its
connection closed (re-uploading the control script ~8 times a second), and a servoJ in flight at a
drop can crash the process (SIGSEGV, 1 drop in 8 on the emulator). Here the client lives in a child
process (`python -m actors.backends.ur_client`) that the follower can kill at any moment and start
again; the follower itself never imports ur_rtde.

Between the two:
- **state**, child -> follower, through shared memory: the last data package (controller time,
  joints, TCP force, status bits, runtime state), both interfaces' connection flags, the child's
  heartbeat and phase. A seqlock (an even count around each write) lets the follower read it
  without a lock the child could die holding.
- **commands**, follower -> child: the servoJ target in the same shared memory (a seqlock of its
  own) and one byte on a pipe that wakes the child at once; the child sends it only over live
  connections on fresh data (`COMMAND_STALE_S`), and counts what it sent.
- **requests** (zero the sensor, re-upload the script, stop), over the child's stdin and stdout as
  JSON lines, each answered; the follower waits with a timeout.
All times are CLOCK_MONOTONIC, which Linux shares between processes.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import select
import subprocess
import sys
import time
from dataclasses import dataclass
from multiprocessing import resource_tracker, shared_memory

import numpy as np

# The RTDE outputs the client reads (names as ur_rtde's receive interface knows them).
RECEIVED = ["timestamp", "actual_q", "actual_TCP_force", "robot_status_bits", "safety_status_bits", "runtime_state"]
SERVOJ_LOOKAHEAD_S = 0.1  # ur_rtde defaults: lookahead 0.03-0.2 s, gain 100-2000
SERVOJ_GAIN = 300
COMMAND_STALE_S = 0.01  # no servoJ on data older than this (5 packages): the connection may be going
POLL_S = 0.0005  # the child's loop: a command wakes it at once; new data is looked for this often
FLAGS_EVERY_S = 0.005  # without new data, the connection flags are asked this often
HEARTBEAT_STALE_S = 0.5  # a child whose loop has not passed for this long is wedged (inside a ur_rtde call)
REQUEST_TIMEOUT_S = 5.0

# Phases of a client process, as the shared state reports them.
CONNECTING, CONNECTED, FAILED, CLOSED = 0.0, 1.0, 2.0, 3.0
# The state block (float64 slots). A float64 holds every count and status bit here exactly.
S_SEQ, S_HEARTBEAT, S_PHASE, S_RECV_UP, S_CTRL_UP, S_STAMP, S_STAMP_SEEN, S_RUNTIME, S_SAFETY, S_ROBOT = range(10)
S_Q, S_FORCE, S_SENT, S_REFUSED = 10, 16, 22, 23
STATE_SLOTS = 24
# The command block, after the state block.
C_SEQ, C_COUNT, C_Q, C_WRITTEN_AT = 0, 1, 2, 8
COMMAND_SLOTS = 9


@dataclass(frozen=True)
class ClientState:
    """One consistent reading of the shared state."""

    phase: float
    heartbeat: float  # monotonic time of the child's last loop pass
    receive_connected: bool
    control_connected: bool
    stamp: float  # controller time of the last data package (s since it started)
    stamp_seen_at: float  # monotonic time at which that package was first seen
    runtime_state: int
    safety_bits: int
    robot_bits: int
    q: np.ndarray
    tcp_force: np.ndarray  # base axes, at the TCP (flange), as RTDE reports it
    servoj_sent: int
    servoj_refused: int  # commands the child did not send (stale data, a connection down)


def _write(block: np.ndarray, values: dict[int, float | np.ndarray]) -> None:
    """A seqlock write: the count odd while the slots change, even again after."""
    block[0] += 1
    for slot, value in values.items():
        if isinstance(value, np.ndarray):
            block[slot : slot + len(value)] = value
        else:
            block[slot] = value
    block[0] += 1


def _read(block: np.ndarray) -> np.ndarray:
    """A seqlock read: a copy taken between two equal, even counts."""
    for _ in range(10_000):
        seq = block[0]
        if seq % 2 == 0:
            copy = block.copy()
            if copy[0] == seq and block[0] == seq:
                return copy
        time.sleep(0)
    raise RuntimeError("ur_client: the shared state never settled (a writer died mid-write?)")


def _attach(name: str) -> shared_memory.SharedMemory:
    """An existing segment, not registered with this process's resource tracker (its owner unlinks it)."""
    shm = shared_memory.SharedMemory(name=name)
    with contextlib.suppress(Exception):  # nothing registered: nothing to undo
        resource_tracker.unregister(shm._name, "shared_memory")  # noqa: SLF001 - Python < 3.13 has no track=False
    return shm


# --- the child -------------------------------------------------------------------------------------
class _Child:
    def __init__(self, shm_name: str, wake_fd: int, robot_ip: str, rate_hz: float) -> None:
        self.shm = _attach(shm_name)
        buf = np.ndarray((STATE_SLOTS + COMMAND_SLOTS,), np.float64, self.shm.buf)
        self.state, self.cmd = buf[:STATE_SLOTS], buf[STATE_SLOTS:]
        self.wake_fd = wake_fd
        self.robot_ip, self.rate_hz, self.dt = robot_ip, rate_hz, 1.0 / rate_hz
        self.control = self.receive = None
        self.last_stamp = None
        self.stamp_seen_at = 0.0
        self.flags_at = 0.0
        self.last_count = 0.0
        self.sent = self.refused = 0

    def reply(self, **fields) -> None:
        sys.stdout.write(json.dumps(fields) + "\n")
        sys.stdout.flush()

    def connect(self) -> None:
        import rtde_control
        import rtde_receive

        self.control = rtde_control.RTDEControlInterface(self.robot_ip, self.rate_hz)
        # Only what the follower reads (the default asks for every output the client knows).
        self.receive = rtde_receive.RTDEReceiveInterface(self.robot_ip, self.rate_hz, RECEIVED)
        self.last_count = self.cmd[C_COUNT]  # a command written before this client existed is not sent

    def publish(self, phase: float) -> None:
        """The state block: the heartbeat each pass; the package's fields when a new one came; the
        connection flags with each package and every FLAGS_EVERY_S without one (fewer calls per pass)."""
        r, c = self.receive, self.control
        try:
            stamp = float(r.getTimestamp())
            now = time.monotonic()
            values: dict[int, float | np.ndarray] = {S_HEARTBEAT: now, S_PHASE: phase}
            if stamp != self.last_stamp or now - self.flags_at >= FLAGS_EVERY_S or phase != CONNECTED:
                values |= {S_RECV_UP: bool(r.isConnected()), S_CTRL_UP: bool(c.isConnected())}
                self.flags_at = now
            if stamp != self.last_stamp:
                self.last_stamp, self.stamp_seen_at = stamp, now
                values |= {
                    S_STAMP: stamp,
                    S_STAMP_SEEN: now,
                    S_RUNTIME: float(r.getRuntimeState()),
                    S_SAFETY: float(r.getSafetyStatusBits()),
                    S_ROBOT: float(r.getRobotStatus()),
                    S_Q: np.asarray(r.getActualQ(), float),
                    S_FORCE: np.asarray(r.getActualTCPForce(), float),
                }
        except Exception:  # noqa: BLE001 - ur_rtde throws from a connection its threads gave up on
            values = {S_HEARTBEAT: time.monotonic(), S_PHASE: phase, S_RECV_UP: 0.0, S_CTRL_UP: 0.0}
        _write(self.state, values)

    def servo(self) -> None:
        count = self.cmd[C_COUNT]
        if count == self.last_count:
            return
        cmd = _read(self.cmd)
        self.last_count = cmd[C_COUNT]
        r, c = self.receive, self.control
        # Only over live connections on fresh data: a servoJ on a connection that is going makes
        # ur_rtde reconnect inside the call (the script re-uploaded). The follower reconnects instead.
        fresh = time.monotonic() - self.stamp_seen_at <= COMMAND_STALE_S
        if fresh and r.isConnected() and c.isConnected():
            try:
                ok = c.servoJ(list(map(float, cmd[C_Q : C_Q + 6])), 0.0, 0.0, self.dt, SERVOJ_LOOKAHEAD_S, SERVOJ_GAIN)
            except Exception:  # noqa: BLE001 - a connection lost during the call
                ok = False
        else:
            ok = False
        if ok:
            self.sent += 1
        else:
            self.refused += 1
        _write(self.state, {S_SENT: self.sent, S_REFUSED: self.refused})

    def request(self, line: str) -> bool:
        """One request from the follower; False: the child is to end."""
        try:
            req = json.loads(line)
            name = req["name"]
        except (ValueError, KeyError, TypeError):
            self.reply(ok=False, error=f"bad request {line!r}")
            return True
        c, r = self.control, self.receive
        try:
            if name == "zero_ft":
                self.reply(ok=bool(c.zeroFtSensor()))
            elif name == "reupload_script":
                self.reply(ok=bool(c.reuploadScript()))
            elif name == "program_running":
                self.reply(ok=True, value=bool(c.isProgramRunning()))
            elif name == "stop":
                # Only over a live connection: a servoStop on a closed one reconnects inside the call.
                if c.isConnected() and r.isConnected() and c.isProgramRunning():
                    c.servoStop()
                    c.stopScript()
                c.disconnect()
                r.disconnect()
                self.reply(ok=True)
                return False
            else:
                self.reply(ok=False, error=f"unknown request {name!r}")
        except Exception as exc:  # noqa: BLE001 - the follower gets the reason
            self.reply(ok=False, error=f"{type(exc).__name__}: {exc}")
        return True

    def run(self) -> int:
        _write(self.state, {S_HEARTBEAT: time.monotonic(), S_PHASE: CONNECTING})
        try:
            self.connect()
        except Exception as exc:  # noqa: BLE001 - the follower retries
            _write(self.state, {S_HEARTBEAT: time.monotonic(), S_PHASE: FAILED})
            self.reply(ok=False, error=f"{self.robot_ip}: {type(exc).__name__}: {exc}", connect=True)
            return 1
        self.publish(CONNECTED)
        self.reply(ok=True, connect=True)
        stdin = sys.stdin.fileno()
        try:
            while True:
                ready, _, _ = select.select([self.wake_fd, stdin], [], [], POLL_S)
                if self.wake_fd in ready:
                    os.read(self.wake_fd, 4096)
                self.publish(CONNECTED)
                self.servo()
                if stdin in ready:
                    line = sys.stdin.readline()
                    if not line or not self.request(line):  # the follower's end of the pipe closed, or `stop`
                        break
        finally:
            self.publish(CLOSED)
        return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m actors.backends.ur_client", description=__doc__.split("\n")[0])
    ap.add_argument("--shm", required=True)
    ap.add_argument("--wake-fd", type=int, required=True)
    ap.add_argument("--robot-ip", required=True)
    ap.add_argument("--rate-hz", type=float, required=True)
    args = ap.parse_args(argv)
    return _Child(args.shm, args.wake_fd, args.robot_ip, args.rate_hz).run()


# --- the follower's side ---------------------------------------------------------------------------
class UrClient:
    """One client process (started at construction, connecting in the background). `state()` reads
    what it last saw; `command(q)` hands it a servoJ target; `request` asks it something and waits;
    `kill()` ends it whatever it is doing."""

    def __init__(self, robot_ip: str, rate_hz: float) -> None:
        self.robot_ip = robot_ip
        self.shm = shared_memory.SharedMemory(create=True, size=8 * (STATE_SLOTS + COMMAND_SLOTS))
        buf = np.ndarray((STATE_SLOTS + COMMAND_SLOTS,), np.float64, self.shm.buf)
        buf[:] = 0.0
        self._state, self._cmd = buf[:STATE_SLOTS], buf[STATE_SLOTS:]
        self._state[S_HEARTBEAT] = time.monotonic()
        wake_read, self._wake = os.pipe()
        os.set_blocking(self._wake, False)  # a child that stopped reading never blocks the control loop
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "actors.backends.ur_client", "--shm", self.shm.name, "--wake-fd", str(wake_read),
             "--robot-ip", robot_ip, "--rate-hz", repr(float(rate_hz))],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            pass_fds=(wake_read,),
            text=True,
            bufsize=1,
        )  # fmt: skip
        os.close(wake_read)
        self.started_at = time.monotonic()
        self.connect_error: str | None = None
        self._connect_reply: dict | None = None

    def state(self) -> ClientState:
        s = _read(self._state)
        return ClientState(
            phase=s[S_PHASE],
            heartbeat=s[S_HEARTBEAT],
            receive_connected=bool(s[S_RECV_UP]),
            control_connected=bool(s[S_CTRL_UP]),
            stamp=float(s[S_STAMP]),
            stamp_seen_at=float(s[S_STAMP_SEEN]),
            runtime_state=int(s[S_RUNTIME]),
            safety_bits=int(s[S_SAFETY]),
            robot_bits=int(s[S_ROBOT]),
            q=s[S_Q : S_Q + 6].copy(),
            tcp_force=s[S_FORCE : S_FORCE + 6].copy(),
            servoj_sent=int(s[S_SENT]),
            servoj_refused=int(s[S_REFUSED]),
        )

    def alive(self) -> bool:
        return self.proc.poll() is None

    def connected(self) -> bool | None:
        """True once connected, False when connecting failed (`connect_error` says why), None meanwhile."""
        if self._connect_reply is None:
            if not self._readable(0.0):
                if self.alive():
                    return None
                self._connect_reply = {"ok": False, "error": "the client process ended while connecting"}
                self.connect_error = self._connect_reply["error"]
                return False
            line = self.proc.stdout.readline()
            try:
                self._connect_reply = (
                    json.loads(line) if line else {"ok": False, "error": "the client process ended while connecting"}
                )
            except ValueError:
                self._connect_reply = {"ok": False, "error": f"unreadable reply {line!r}"}
            if not self._connect_reply.get("ok"):
                self.connect_error = self._connect_reply.get("error", "connecting failed")
        return bool(self._connect_reply.get("ok"))

    def _readable(self, timeout_s: float) -> bool:
        try:
            return bool(select.select([self.proc.stdout], [], [], timeout_s)[0])
        except (OSError, ValueError):
            return False

    def command(self, q: np.ndarray) -> None:
        c = self._cmd
        _write(c, {C_COUNT: c[C_COUNT] + 1, C_Q: np.asarray(q, float), C_WRITTEN_AT: time.monotonic()})
        # A full pipe (the child is not reading: wedged) or a gone one: the watch sees it.
        with contextlib.suppress(OSError):
            os.write(self._wake, b"\0")

    def request(self, name: str, timeout_s: float = REQUEST_TIMEOUT_S) -> dict:
        """Ask the connected child `name` and wait for its answer; RuntimeError when none comes."""
        if not self.alive() or self.connected() is not True:
            raise RuntimeError(f"{self.robot_ip}: the RTDE client is not connected")
        try:
            self.proc.stdin.write(json.dumps({"name": name}) + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError) as exc:
            raise RuntimeError(f"{self.robot_ip}: the RTDE client is gone ({exc})") from None
        if not self._readable(timeout_s):
            raise RuntimeError(f"{self.robot_ip}: the RTDE client did not answer {name!r} within {timeout_s:g} s")
        line = self.proc.stdout.readline()
        try:
            return json.loads(line) if line else {"ok": False, "error": "the client process ended"}
        except ValueError:
            return {"ok": False, "error": f"unreadable reply {line!r}"}

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop servoing and the script over a live connection, then end the process (killed if it must be)."""
        try:
            if self.alive() and self.connected():
                self.request("stop", timeout_s)
        except RuntimeError:
            pass
        self.kill(wait_s=timeout_s)

    def kill(self, wait_s: float = 0.0) -> None:
        """End the child now (SIGKILL after `wait_s`: ur_rtde's threads are never joined) and free the memory."""
        if self.alive() and wait_s > 0:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(wait_s)
        if self.alive():
            self.proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(2.0)
        for f in (self.proc.stdin, self.proc.stdout):
            with contextlib.suppress(OSError):
                f.close()
        with contextlib.suppress(OSError):
            os.close(self._wake)
        self._state = self._cmd = None
        try:
            self.shm.close()
            self.shm.unlink()
        except (FileNotFoundError, BufferError):
            pass


if __name__ == "__main__":
    sys.exit(main())
