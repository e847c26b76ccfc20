"""The lab deployment across three "hosts" (network namespaces on a bridge; needs root): a router per
host, mutual TLS, the generated access-control list, link cuts. See tests/lab_net.py."""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from lab_net import LabNet, lab_config

from core.config import load_config
from core.recording import decoded, read_recording
from tools.keys import init as keys_init

HOSTS = ["robot", "leader", "gpu"]

TELEOP = (
    '[actors.recorder]\nkind = "recorder"\nhost = "robot"\n'
    '[actors.follower]\nkind = "follower"\nhost = "robot"\n'
    '[actors.leader]\nkind = "leader"\nhost = "leader"\nwait_for = ["follower", "recorder"]\nrestart = "never"\n'
)


def refine_actors(session: Path, out: Path) -> str:
    return (
        f'[actors.recorder]\nkind = "recorder"\nhost = "robot"\npath = "{out / "refine.mcap"}"\n'
        '[actors.follower]\nkind = "follower"\nhost = "robot"\nsource = "pose"\n'
        f'[actors.scheduler]\nkind = "scheduler"\nhost = "gpu"\nsession = "{session}"\nspeeds = [2, 4]\n'
        f'iterations = 1\nout = "{out}"\nwait_for = ["follower", "recorder"]\nrestart = "never"\n'
    )


def single_host(actors: str) -> str:
    """The same actors on one host, open profile on loopback (today's sim configs)."""
    return "\n".join(line for line in actors.splitlines() if not line.startswith("host = "))


@pytest.fixture
def net():
    lab = LabNet.create(HOSTS)
    try:
        yield lab
    finally:
        lab.destroy()


def run_lab(net: LabNet, cfg: Path, ends_on: str, session: str, logs: Path, timeout: float = 240) -> dict[str, str]:
    """Start every host's supervisor (the hub first), wait for `ends_on`'s to exit 0, stop the rest;
    the hosts' logs."""
    procs = {}
    for host in HOSTS:
        procs[host] = net.run(host, "launch", str(cfg), "--host", host, "--session", session, "--quiet",
                              log=logs / f"{host}.log")  # fmt: skip
        if host == HOSTS[0]:
            time.sleep(1.0)  # its router first: the others dial it
    try:
        procs[ends_on].wait(timeout=timeout)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in procs.values():
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
    out = {h: (logs / f"{h}.log").read_text() for h in HOSTS}
    assert procs[ends_on].returncode == 0, out[ends_on][-3000:]
    return out


def events(log: str, event: str) -> list[dict]:
    out = []
    for line in log.splitlines():
        if f'"event": "{event}"' in line:
            with contextlib.suppress(json.JSONDecodeError):
                out.append(json.loads(line))
    return out


def follower_positions(path: Path) -> np.ndarray:
    from core.messages import FollowerState

    rec = read_recording(path, keep_messages=True)
    return np.array([s.position for s in decoded(rec.topic("lab/rig1/follower/state"), FollowerState)])


def test_teleop_and_refinement_across_three_hosts_equal_one_host(tmp_path, net):
    """Lockstep is deterministic, so the secure three-host rig must give exactly what one host gives."""
    lab = tmp_path / "lab"
    lab.mkdir()
    cfg = lab_config(lab / "lab.toml", net, TELEOP)
    keys_init(load_config(cfg, paths=False), lab / "keys")
    logs = run_lab(net, cfg, "leader", "s1", lab)
    assert '"demo_done"' in logs["leader"]
    routers = {h: events(logs[h], "started") for h in HOSTS}
    assert all(any(e["actor"] == f"router:{h}" and e["security"] == "mtls" for e in routers[h]) for h in HOSTS)
    assert not [e for h in HOSTS for e in events(logs[h], "denied")], "a legitimate run was refused something"

    one = tmp_path / "one"
    one.mkdir()
    from actors.runtime import free_local_port

    (one / "one.toml").write_text(
        f'[rig]\nnamespace = "lab/rig1"\nclock = "lockstep"\ntask = "peg-in-hole"\nout_dir = "{one / "runs"}"\n'
        f'profile = "ideal"\n[zenoh]\nembedded_router = "tcp/127.0.0.1:{free_local_port()}"\n'
        f'[supervisor]\nexit_with = "leader"\n{single_host(TELEOP)}'
    )
    from rig import launch_to_end

    launch_to_end(one / "one.toml", "s1")
    lab_states = follower_positions(lab / "runs" / "s1" / "session.mcap")
    one_states = follower_positions(one / "runs" / "s1" / "session.mcap")
    assert len(lab_states) == len(one_states) > 1000
    np.testing.assert_array_equal(lab_states, one_states)

    # A short refinement: the scheduler on the GPU host, the follower on the robot's.
    cfg_r = lab_config(lab / "refine.toml", net, refine_actors(lab / "runs" / "s1" / "session.mcap", lab / "refine"),
                       exit_with="scheduler")  # fmt: skip
    keys_init(load_config(cfg_r, paths=False), lab / "keys", force=True)
    logs = run_lab(net, cfg_r, "gpu", "r1", lab)
    assert not [e for h in HOSTS for e in events(logs[h], "denied")]
    (one / "refine.toml").write_text(
        (one / "one.toml").read_text().split("[actors.")[0].replace('exit_with = "leader"', 'exit_with = "scheduler"')
        + single_host(refine_actors(one / "runs" / "s1" / "session.mcap", one / "refine"))
    )
    launch_to_end(one / "refine.toml", "r1", timeout=300)
    lab_res = json.loads((lab / "refine" / "results.json").read_text())["methods"]
    one_res = json.loads((one / "refine" / "results.json").read_text())["methods"]
    assert lab_res == one_res
