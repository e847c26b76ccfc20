"""Two machines on one: the robot PC and the GPU box as network namespaces joined by a veth pair.

The robot host runs the router, the follower and the recorder; the other host runs the leader and
reaches them only over the veth link (actors in client mode). Needs root and iproute2 (CI has both);
skipped where namespaces cannot be made.
"""

import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from core.io.mcap import read_recording

ROOT = Path(__file__).resolve().parents[1]
ROBOT_IP, GPU_IP = "10.231.7.1", "10.231.7.2"  # addresses of our own namespaces only


def sh(*args: str) -> None:
    subprocess.run(args, check=True, capture_output=True)


@pytest.fixture
def two_hosts():
    tag = uuid.uuid4().hex[:6]
    robot, gpu = f"hr{tag}", f"hg{tag}"
    try:
        sh("ip", "netns", "add", robot)
        sh("ip", "netns", "add", gpu)
    except (subprocess.CalledProcessError, FileNotFoundError) as exc:
        pytest.skip(f"cannot create network namespaces here: {exc}")
    try:
        sh("ip", "link", "add", f"vr{tag}", "type", "veth", "peer", "name", f"vg{tag}")
        sh("ip", "link", "set", f"vr{tag}", "netns", robot)
        sh("ip", "link", "set", f"vg{tag}", "netns", gpu)
        for ns, dev, ip in ((robot, f"vr{tag}", ROBOT_IP), (gpu, f"vg{tag}", GPU_IP)):
            sh("ip", "-n", ns, "addr", "add", f"{ip}/24", "dev", dev)
            sh("ip", "-n", ns, "link", "set", dev, "up")
            sh("ip", "-n", ns, "link", "set", "lo", "up")
        yield robot, gpu
    finally:
        for ns in (robot, gpu):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def test_teleop_across_two_hosts(tmp_path, two_hosts):
    robot, gpu = two_hosts
    cfg = tmp_path / "lab.toml"
    cfg.write_text(
        f'[rig]\nnamespace = "lab/rig1"\nclock = "lockstep"\ntask = "peg-in-hole"\nout_dir = "{tmp_path / "runs"}"\n'
        f'[zenoh]\nmode = "client"\nembedded_router = "tcp/{ROBOT_IP}:7447"\nrouter_host = "robot"\n'
        '[supervisor]\nexit_with = "leader"\n'
        '[actors.recorder]\nkind = "recorder"\nhost = "robot"\n'
        '[actors.follower]\nkind = "follower"\nhost = "robot"\n'
        '[actors.leader]\nkind = "leader"\nhost = "gpu"\nwait_for = ["follower", "recorder"]\n'
    )
    env = dict(os.environ, MUJOCO_GL="egl")

    def launch(ns: str, host: str) -> subprocess.Popen:
        cmd = [
            "ip",
            "netns",
            "exec",
            ns,
            sys.executable,
            "-m",
            "tools.cli",
            "launch",
            str(cfg),
            "--host",
            host,
            "--session",
            "s1",
            "--quiet",
        ]
        return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    robot_proc = launch(robot, "robot")
    try:
        gpu_proc = launch(gpu, "gpu")
        _, gpu_err = gpu_proc.communicate(timeout=240)
        assert gpu_proc.returncode == 0, gpu_err[-3000:]
    finally:
        robot_proc.send_signal(signal.SIGINT)
        _, robot_err = robot_proc.communicate(timeout=60)
    assert '"demo_done"' in gpu_err
    rec = read_recording(tmp_path / "runs" / "s1" / "session.mcap")
    assert not rec.truncated, robot_err[-2000:]
    rates = {c.topic: c for c in rec.channels.values()}
    joints, state = rates["lab/rig1/leader/joints"], rates["lab/rig1/follower/state"]
    assert joints.rate_hz == pytest.approx(50.0, rel=0.01) and state.rate_hz == pytest.approx(500.0, rel=0.01)
    assert np.all(np.diff(state.sequences) == 1)
    assert [e["kind"] for e in rec.episodes] == ["demo"]
