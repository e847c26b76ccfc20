"""`hasten doctor` against the emulators: the UR controller (tools/emulators/ur/, through the real
ur_rtde client), the Dynamixel bus (tools/emulators/dynamixel.py, through the real dynamixel_sdk) and a real
Zenoh router (`hasten router`), loopback only."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rtde_control", reason="ur-rtde is not installed (pip install ur-rtde==1.6.5)")

import ur_emu  # noqa: E402
from ur_emu import NOISELESS, free_host  # noqa: E402

from actors.runtime import free_local_port, wait_listening  # noqa: E402
from core.config import load_config  # noqa: E402
from tools.emulators.dynamixel import ADDR_CURRENT_LIMIT, ADDR_HW_ERROR, leader_bus  # noqa: E402
from tools.emulators.ur import EmulatorProcess  # noqa: E402
from tools.lab import doctor  # noqa: E402

pytestmark = pytest.mark.wallclock  # realtime rigs / emulators / namespaces: see conftest.py

ROOT = Path(__file__).resolve().parents[1]
NAMES = {
    "robot_reachable",
    "controller_version",
    "remote_control",
    "ft_sensor",
    "joints",
    "tcp_workspace",
    "dynamixel_bus",
    "leader_calibration",
    "zenoh_router",
    "clocks",
}


def write_config(
    path: Path, robot_ip: str, port: str, router_port: int, follower: str = "", leader: str = "", zenoh: str = ""
) -> Path:
    path.write_text(
        f'[rig]\nnamespace = "lab/rig1"\nclock = "realtime"\ntask = "flat-erase"\nprofile = "ideal"\n'
        f"[zenoh]\n{zenoh}\n"
        f'[hosts.robot]\naddress = "127.0.0.1"\nrouter_port = {router_port}\n'
        f'[actors.follower]\nkind = "follower"\nhost = "robot"\nbackend = "ur_rtde"\nrobot_ip = "{robot_ip}"\n{follower}\n'
        f'[actors.leader]\nkind = "leader"\nhost = "robot"\nbackend = "dynamixel"\nport = "{port}"\n'
        f"offsets = [0.0, -1.5708, 0.0, -1.5708, 0.0, 0.0]\nsigns = [1, -1, 1, 1, 1, 1]\n{leader}\n"
    )
    return path


def start_emulator(**kwargs) -> EmulatorProcess:
    return ur_emu.start_emulator(profile=NOISELESS, **kwargs)


def start_router(cfg: Path, host: str, port: int, log: Path) -> subprocess.Popen:
    with open(log, "w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", "router", "--config", str(cfg), "--host", host], cwd=ROOT, stderr=err
        )
    wait_listening(port, proc, "the test's router")
    return proc


def stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@pytest.fixture(scope="module")
def emu():
    proc = start_emulator()
    yield proc
    proc.stop()


@pytest.fixture(scope="module")
def bus():
    b = leader_bus().start()
    yield b
    b.close()


@pytest.fixture(scope="module")
def rig(tmp_path_factory, emu, bus):
    """A config of the emulators and its host's router, running."""
    tmp = tmp_path_factory.mktemp("doctor")
    port = free_local_port()
    cfg = write_config(tmp / "rig.toml", emu.host, bus.port, port)
    router = start_router(cfg, "robot", port, tmp / "router.log")
    yield {"cfg": cfg, "port": port, "tmp": tmp}
    stop(router)


@pytest.fixture
def clean(emu):
    emu.clear_safety()
    emu.push_tool(None)
    yield emu
    emu.push_tool(None)


def by_name(checks) -> dict[str, doctor.Check]:
    return {c.name: c for c in checks}


def follower_checks(cfg: Path) -> dict[str, doctor.Check]:
    config = load_config(cfg, paths=False)
    return by_name(doctor.robot_checks(config, config.actors["follower"]))


def test_every_check_ok_against_the_emulators(rig, clean):
    out = subprocess.run(
        [sys.executable, "-m", "tools.cli", "doctor", "--config", str(rig["cfg"]), "--host", "robot", "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stdout + out.stderr
    rep = json.loads(out.stdout)  # exactly one object on stdout
    assert rep["ok"] is True and rep["host"] == "robot" and rep["config"] == str(rig["cfg"])
    checks = {c["name"]: c for c in rep["checks"]}
    assert set(checks) == NAMES
    assert all(c["status"] == "ok" for c in rep["checks"]), [c for c in rep["checks"] if c["status"] != "ok"]
    assert checks["controller_version"]["polyscope"] == "5.15.0.0"
    assert checks["ft_sensor"]["force_n"] < 0.1 and checks["ft_sensor"]["samples"] > 20
    assert checks["joints"]["max_deviation_rad"] < 0.1
    assert [s["model"] for s in checks["dynamixel_bus"]["servos"]] == ["XM430-W350"] * 3 + ["XC330-T288"] * 3
    assert f"tcp/127.0.0.1:{rig['port']}" in checks["zenoh_router"]["detail"]
    # the router's clock is this machine's: the offset is within the measurement's uncertainty (plus slack)
    robot = checks["clocks"]["hosts"]["robot"]
    assert abs(robot["offset_ms"]) <= robot["uncertainty_ms"] + 1.0


def test_an_absent_robot_fails_fast_naming_its_address(tmp_path, rig):
    ip = free_host()  # nothing listens there
    cfg = write_config(tmp_path / "absent.toml", ip, "/dev/null-no-such-port", rig["port"])
    checks = follower_checks(cfg)
    assert checks["robot_reachable"].status == "fail"
    assert f"{ip}:29999" in checks["robot_reachable"].detail and "connection refused" in checks["robot_reachable"].detail
    assert all(c.status == "skip" for n, c in checks.items() if n != "robot_reachable")
    # the human table and the exit code, through the command line
    from tools.cli.main import main

    assert main(["doctor", "--config", str(cfg), "--host", "robot"]) == 1


def test_remote_control_off_is_named(tmp_path, rig):
    emu = start_emulator(remote_control=False)
    try:
        checks = follower_checks(write_config(tmp_path / "remote.toml", emu.host, "/dev/hasten-no-tty", rig["port"]))
    finally:
        emu.stop()
    assert checks["controller_version"].status == "ok"
    assert checks["remote_control"].status == "fail"
    assert emu.host in checks["remote_control"].detail and "remote control is off" in checks["remote_control"].detail
    # the control interface is never opened, so the F/T sensor cannot be checked; the joints can
    assert checks["ft_sensor"].status == "fail" and "remote control is off" in checks["ft_sensor"].detail
    assert checks["joints"].status == "ok"


def test_a_joint_far_from_the_start_and_a_tcp_outside_the_box_are_named(tmp_path, rig, clean):
    q = clean.q()
    start = q.copy()
    start[3] += 0.5
    follower = f"start_q = {list(map(float, start))}\n[actors.follower.safety]\nworkspace_max = [-0.15, 0.25, 0.10]\n"
    checks = follower_checks(
        write_config(tmp_path / "far.toml", clean.host, "/dev/hasten-no-tty", rig["port"], follower=follower)
    )
    joints = checks["joints"]
    assert joints.status == "fail"
    assert "joint 3 (wrist_1_joint)" in joints.detail and "0.500 rad from the start" in joints.detail
    assert "joint 2" not in joints.detail and joints.values["start_from"] == "actors.follower.start_q"
    ws = checks["tcp_workspace"]
    assert ws.status == "fail" and "z 0.160 m > 0.1" in ws.detail  # the TCP is 0.16 m up
    assert checks["ft_sensor"].status == "ok"  # the rest is unaffected


def test_ft_zeroing_removes_a_constant_load_but_not_one_after_it(tmp_path, rig, clean):
    cfg = write_config(tmp_path / "ft.toml", clean.host, "/dev/hasten-no-tty", rig["port"])
    clean.push_tool(np.array([0.0, 0.0, 10.0]))  # a constant load, there before zeroing
    time.sleep(1.5)  # settled before the zeroing (0.5 s left 0.58 N once on a loaded machine)
    ft = follower_checks(cfg)["ft_sensor"]
    assert ft.status == "ok", ft.detail
    assert ft.values["force_n"] < 0.5
    clean.push_tool(None)
    time.sleep(0.5)

    # a load that comes after zeroing (a hand on the tool): pushed as soon as the controller has zeroed
    zeroed_before = clean.get("text_messages").count("ftsensor zeroed")

    def push_after_zeroing() -> None:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            if clean.get("text_messages").count("ftsensor zeroed") > zeroed_before:
                clean.push_tool(np.array([0.0, 0.0, 30.0]))
                return
            time.sleep(0.005)

    pusher = threading.Thread(target=push_after_zeroing, daemon=True)
    pusher.start()
    ft = follower_checks(cfg)["ft_sensor"]
    pusher.join()
    assert ft.status == "fail", ft.detail
    assert ft.values["force_n"] > doctor.FT_BIAS_N
    assert f"N after zeroing (bound {doctor.FT_BIAS_N:g} N" in ft.detail and clean.host in ft.detail


def test_a_controller_that_stops_answering_is_cut_off(tmp_path, rig, monkeypatch):
    """A dashboard that answers and an RTDE port that accepts but says nothing: ur_rtde's receive
    interface blocks (holding the GIL); the child process is killed at the session timeout."""
    host = free_host()
    replies = {
        "PolyscopeVersion": "URSoftware 5.15.0.0 (Jan 01 2024)",
        "get serial number": "20235500001",
        "is in remote control": "true",
        "robotmode": "Robotmode: RUNNING",
        "safetystatus": "Safetystatus: NORMAL",
    }
    servers, conns = [], []

    def serve(port: int, dashboard: bool) -> None:
        srv = socket.socket()
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind((host, port))
        srv.listen(4)
        servers.append(srv)

        def talk(c: socket.socket) -> None:
            c.sendall(b"Connected: Universal Robots Dashboard Server\n")
            with c.makefile("rwb", buffering=0) as f:
                for line in f:
                    f.write((replies.get(line.decode().strip(), "?") + "\n").encode())

        def accept() -> None:
            while True:
                try:
                    c, _ = srv.accept()
                except OSError:
                    return
                conns.append(c)
                if dashboard:
                    threading.Thread(target=talk, args=(c,), daemon=True).start()

        threading.Thread(target=accept, daemon=True).start()

    serve(29999, True)
    serve(30004, False)
    monkeypatch.setattr(doctor.ur, "UR_SESSION_TIMEOUT_S", 3.0)  # where ur_session reads it
    try:
        checks = follower_checks(write_config(tmp_path / "hung.toml", host, "/dev/hasten-no-tty", rig["port"]))
    finally:
        for s in servers + conns:
            s.close()
    assert checks["robot_reachable"].status == "ok" and checks["controller_version"].status == "ok"
    joints = checks["joints"]
    assert joints.status == "fail"
    assert f"{host}: no answer within 3 s while opening the RTDE receive interface" in joints.detail


def test_missing_unexpected_and_misconfigured_servos_are_named():
    from core.config import LeaderParams

    b = leader_bus((1, 2, 3, 4, 5, 6)).start()
    try:
        b.servos[2].put(ADDR_CURRENT_LIMIT, 2, 100)  # below the 372 units of the 1 Nm feedback clip
        b.servos[5].put(ADDR_HW_ERROR, 1, 1 << 5)  # overload: the servo has shut down
        params = LeaderParams(backend="dynamixel", port=b.port, ids=(1, 2, 3, 4, 5, 7), offsets=(0.1,) * 6)
        check = doctor.judge_bus(doctor.scan_bus(params.port, params.baudrate, params.ids), params, "leader")
    finally:
        b.close()
    assert check.status == "fail"
    assert check.values["missing"] == [7] and check.values["unexpected"] == [6]
    assert "no answer from servo id 7" in check.detail and "unexpected servo id 6" in check.detail
    assert "servo 2 (joint 1): Current Limit 100 (address 38) is below the 372 units" in check.detail
    assert "servo 5 (joint 4): hardware error (overload)" in check.detail
    # and a serial port that is not there
    gone = LeaderParams(backend="dynamixel", port="/dev/hasten-no-such-tty")
    check = doctor.judge_bus(doctor.scan_bus(gone.port, gone.baudrate, gone.ids), gone)
    assert check.status == "fail" and "/dev/hasten-no-such-tty: no such serial port" in check.detail


def test_leader_calibration():
    from core.config import LeaderParams

    ok = doctor.judge_calibration(
        LeaderParams(offsets=(0.0, -1.5708, 0.0, -1.5708, 0.0, 0.0), signs=(1, -1, 1, 1, 1, 1)), "leader"
    )
    assert ok.status == "ok"
    bare = doctor.judge_calibration(LeaderParams(), "leader")
    assert bare.status == "fail" and "all 6 offsets are 0: the leader is not calibrated" in bare.detail
    wild = doctor.judge_calibration(LeaderParams(offsets=(0.0, 0.0, 7.5, 0.0, 0.0, 0.0)), "leader")
    assert wild.status == "fail" and "offsets[2] = [7.5] rad are beyond one turn" in wild.detail


def test_version_and_joint_judgements():
    old = doctor.judge_version({"polyscope": "3.15.7.106331"}, "10.0.0.2")
    assert old.status == "fail" and "3.15.7.106331 is below 5.0" in old.detail
    assert doctor.judge_remote({"polyscope": "5.4.0"}, "10.0.0.2").status == "skip"  # no remote-control mode yet
    lower, upper = -np.pi * np.ones(6), np.pi * np.ones(6)
    q = np.zeros(6)
    q[2] = 3.3
    check = doctor.judge_joints(q, lower, upper, np.zeros(6), 4.0, "start_q")
    assert check.status == "fail" and "joint 2 (elbow_joint) at 3.300 rad is outside its limits -3.142..3.142" in check.detail


def test_clock_offset_and_bound():
    # router stamps 3 ms ahead of this machine, round trips of 1 and 0.4 ms: the shorter one is used
    ms = 1_000_000
    probes = [(0, 3 * ms + ms // 2, ms), (10 * ms, 13 * ms + ms // 5, 10 * ms + 2 * ms // 5)]
    off = doctor.clock_offset(probes)
    assert off == {"offset_ms": 3.0, "uncertainty_ms": 0.2, "round_trip_ms": 0.4, "probes": 2}
    in_time = doctor.judge_clocks({"robot-pc": off, "leader-pc": {"offset_ms": 0.5, "uncertainty_ms": 0.2}}, {})
    assert in_time.status == "ok"
    apart = doctor.judge_clocks({"robot-pc": off, "leader-pc": {"offset_ms": -4.0, "uncertainty_ms": 0.2}}, {})
    assert apart.status == "fail" and "robot-pc and leader-pc are 7.00 ms apart (bound 5 ms)" in apart.detail
    partial = doctor.judge_clocks({"robot-pc": off}, {"gpu-box": "no router runs at tls/10.0.0.4:7447 yet"})
    assert partial.status == "skip" and "gpu-box not measured" in partial.detail


def test_mtls_router_identity_measures_the_clock_an_operator_only_reaches(tmp_path):
    from tools.lab.keys import init as keys_init

    port = free_local_port()
    cfg = tmp_path / "lab.toml"
    cfg.write_text(
        f'[rig]\nnamespace = "lab/rig1"\nclock = "realtime"\n'
        f'[zenoh]\nsecurity = "mtls"\nkeys = "{tmp_path / "keys"}"\noperators = ["alice"]\n'
        f'[hosts.robot]\naddress = "127.0.0.1"\nrouter_port = {port}\n'
        '[actors.recorder]\nkind = "recorder"\nhost = "robot"\n'
    )
    keys_init(load_config(cfg, paths=False), tmp_path / "keys")
    router = start_router(cfg, "robot", port, tmp_path / "router.log")
    try:
        config = load_config(cfg, paths=False)
        as_router = by_name(doctor.zenoh_checks(config, "robot"))
        as_operator = by_name(doctor.zenoh_checks(config, None))
        (tmp_path / "keys" / "operator" / "alice.key").unlink()
        no_key = by_name(doctor.zenoh_checks(config, None))
    finally:
        stop(router)
    assert as_router["zenoh_router"].status == "ok" and "as router robot" in as_router["zenoh_router"].detail
    assert as_router["clocks"].status == "ok", as_router["clocks"].detail
    assert as_operator["zenoh_router"].status == "ok" and "as operator alice" in as_operator["zenoh_router"].detail
    assert as_operator["clocks"].status == "skip" and "may not publish" in as_operator["clocks"].detail
    assert no_key["zenoh_router"].status == "fail"
    assert f"{tmp_path / 'keys' / 'operator' / 'alice.key'}: no such file" in no_key["zenoh_router"].detail
    assert '"denied"' not in (tmp_path / "router.log").read_text()  # the probe is within the router role's ACL


def test_configs_without_a_router_and_config_errors(tmp_path, capsys):
    from tools.cli.main import main

    peer = tmp_path / "peer.toml"
    peer.write_text('[rig]\nclock = "lockstep"\n[actors.follower]\nkind = "follower"\n')
    checks = by_name(doctor.zenoh_checks(load_config(peer, paths=False), None))
    assert checks["zenoh_router"].status == "skip" and "no router in this config" in checks["zenoh_router"].detail
    embedded = tmp_path / "embedded.toml"
    embedded.write_text(f'[zenoh]\nembedded_router = "tcp/127.0.0.1:{free_local_port()}"\n[actors.follower]\nkind = "follower"\n')
    checks = by_name(doctor.zenoh_checks(load_config(embedded, paths=False), None))
    assert checks["zenoh_router"].status == "skip" and "the supervisor starts it" in checks["zenoh_router"].detail
    assert checks["clocks"].status == "skip"

    bad = tmp_path / "bad.toml"
    bad.write_text('[actors.follower]\nkind = "follower"\nbackend = "ur_rtde"\n')
    assert main(["doctor", "--config", str(bad), "--json"]) == 2
    out = capsys.readouterr()
    assert "actors.follower.robot_ip: missing" in out.err
    assert json.loads(out.out)["error"].endswith(
        "actors.follower.robot_ip: missing (the ur_rtde backend connects to the robot's address)"
    )
    assert main(["doctor", "--config", str(peer), "--host", "elsewhere"]) == 2
    assert "no actor runs on host 'elsewhere'" in capsys.readouterr().err
