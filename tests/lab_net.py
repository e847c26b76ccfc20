"""A lab of several machines on one: one network namespace per host, each joined by a veth pair to
a bridge in a "switch" namespace (one subnet, like a lab's switch). Cutting a host's link takes its
veth down: packets stop, sockets stay open (a pulled cable, not a closed connection). Needs root
and iproute2; `LabNet.create` skips the test where namespaces cannot be made."""

from __future__ import annotations

import os
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SUBNET = "10.231.8"  # addresses of our own namespaces only


def sh(*args: str) -> None:
    subprocess.run(args, check=True, capture_output=True)


class LabNet:
    def __init__(self, hosts: list[str]) -> None:
        tag = uuid.uuid4().hex[:5]
        self.switch = f"hs{tag}"
        self.ns = {h: f"h{i}{tag}" for i, h in enumerate(hosts)}
        self.dev = {h: f"v{i}{tag}" for i, h in enumerate(hosts)}
        self.ip = {h: f"{SUBNET}.{i + 1}" for i, h in enumerate(hosts)}
        self.procs: list[subprocess.Popen] = []

    @classmethod
    def create(cls, hosts: list[str]) -> LabNet:
        net = cls(hosts)
        try:
            sh("ip", "netns", "add", net.switch)
        except (subprocess.CalledProcessError, FileNotFoundError) as exc:
            pytest.skip(f"cannot create network namespaces here: {exc}")
        try:
            sh("ip", "-n", net.switch, "link", "add", "br0", "type", "bridge")
            sh("ip", "-n", net.switch, "link", "set", "br0", "up")
            for i, h in enumerate(hosts):
                ns, dev = net.ns[h], net.dev[h]
                sh("ip", "netns", "add", ns)
                sh("ip", "link", "add", dev, "type", "veth", "peer", "name", f"s{i}{dev[1:]}")
                sh("ip", "link", "set", dev, "netns", ns)
                sh("ip", "link", "set", f"s{i}{dev[1:]}", "netns", net.switch)
                sh("ip", "-n", net.switch, "link", "set", f"s{i}{dev[1:]}", "master", "br0")
                sh("ip", "-n", net.switch, "link", "set", f"s{i}{dev[1:]}", "up")
                sh("ip", "-n", ns, "addr", "add", f"{net.ip[h]}/24", "dev", dev)
                sh("ip", "-n", ns, "link", "set", dev, "up")
                sh("ip", "-n", ns, "link", "set", "lo", "up")
        except BaseException:
            net.destroy()
            raise
        return net

    def cut(self, host: str) -> None:
        """Pull the host's cable."""
        sh("ip", "-n", self.ns[host], "link", "set", self.dev[host], "down")

    def restore(self, host: str) -> None:
        sh("ip", "-n", self.ns[host], "link", "set", self.dev[host], "up")

    def run(self, host: str, *args: str, log: Path | None = None, **kw) -> subprocess.Popen:
        """`python -m tools.cli ARGS` inside the host's namespace; stderr to `log`."""
        cmd = ["ip", "netns", "exec", self.ns[host], sys.executable, "-m", "tools.cli", *args]
        err = open(log, "w") if log is not None else subprocess.PIPE  # noqa: SIM115 - closed with the process
        proc = subprocess.Popen(
            cmd, cwd=ROOT, env=dict(os.environ, MUJOCO_GL="egl"), stdout=subprocess.PIPE, stderr=err, text=True, **kw
        )
        self.procs.append(proc)
        return proc

    def python(self, host: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
        """`python ARGS` inside the host's namespace, to completion."""
        cmd = ["ip", "netns", "exec", self.ns[host], sys.executable, *args]
        return subprocess.run(
            cmd, cwd=ROOT, env=dict(os.environ, MUJOCO_GL="egl"), capture_output=True, text=True, timeout=timeout
        )

    def destroy(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        for ns in [*self.ns.values(), self.switch]:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def lab_config(
    path: Path,
    net: LabNet,
    actors: str,
    security: str = "mtls",
    clock: str = "lockstep",
    task: str = "peg-in-hole",
    exit_with: str = "leader",
    port: int = 7447,
    extra_zenoh: str = "",
) -> Path:
    """A lab config: every host of `net` with its router, the first host the hub the others link to."""
    hosts = list(net.ns)
    text = (
        f'[rig]\nnamespace = "lab/rig1"\nclock = "{clock}"\ntask = "{task}"\nout_dir = "{path.parent / "runs"}"\n'
        'profile = "ideal"\n'
        f'[zenoh]\nsecurity = "{security}"\nkeys = "{path.parent / "keys"}"\noperators = ["alice"]\n'
        f'viewers = ["viewer"]\n{extra_zenoh}\n'
    )
    for i, h in enumerate(hosts):
        links = "" if i == 0 else f'links = ["{hosts[0]}"]\n'
        text += f'[hosts.{h}]\naddress = "{net.ip[h]}"\nrouter_port = {port}\n{links}'
    text += f'[supervisor]\nexit_with = "{exit_with}"\n{actors}'
    path.write_text(text)
    return path
