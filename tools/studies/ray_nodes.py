"""Ray nodes started as processes of this machine (`ray start --block`): the cluster of the cluster
test and of `hasten bench studies`, a head and workers that are real Ray nodes, each its own raylet,
joined over TCP as nodes on other machines would be. A lab's cluster is started the same way by hand
(docs/studies.md); this module is not needed for it."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RAY = str(Path(sys.executable).with_name("ray"))  # the venv's: the nodes run the same Python and hasten
START_TIMEOUT_S = 90.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _descendants(pid: int) -> list[int]:
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            children = (task / "children").read_text().split()
        except OSError:
            continue
        for c in map(int, children):
            out += [c, *_descendants(c)]
    return out


class RayNode:
    """One `ray start --block` and everything it starts (its raylet, its workers)."""

    def __init__(self, args: list[str], cpus: float, log: Path) -> None:
        self.log = log
        self.proc = subprocess.Popen(
            [RAY, "start", "--block", "--num-cpus", f"{cpus:g}", "--disable-usage-stats", *args],
            stdout=log.open("w"),
            stderr=subprocess.STDOUT,
            env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"},
            start_new_session=True,
        )

    def stop(self) -> None:
        """As `ray stop` would, for this node alone: it leaves the cluster at once."""
        left = [self.proc.pid, *_descendants(self.proc.pid)]
        self.proc.terminate()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=30)
        for pid in left:  # what did not go with it
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)

    def kill(self) -> None:
        """As a machine that dies: its whole process tree at once (the workers are not in its group)."""
        for pid in [self.proc.pid, *_descendants(self.proc.pid)]:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        self.proc.wait(timeout=30)


def alive_nodes(address: str) -> int:
    run = subprocess.run([RAY, "status", "--address", address], capture_output=True, text=True, timeout=60)
    active = run.stdout.split("Active:")[-1].split("Pending:")[0] if "Active:" in run.stdout else ""
    return sum(1 for line in active.splitlines() if "node_" in line)


def wait_nodes(address: str, n: int, starting: RayNode | None = None) -> None:
    """Until the cluster at `address` has `n` live nodes (`starting`: fail at once if it died)."""
    deadline = time.monotonic() + START_TIMEOUT_S
    while alive_nodes(address) != n:
        if starting is not None and starting.proc.poll() is not None:
            raise RuntimeError(f"ray start exited {starting.proc.returncode}: {starting.log.read_text()[-2000:]}")
        if time.monotonic() > deadline:
            raise TimeoutError(f"the Ray cluster at {address} never had {n} node(s)")
        time.sleep(0.5)


class LocalCluster:
    """A head on 127.0.0.1 and `add_worker()` nodes joined to it; `close()` kills them all."""

    def __init__(self, cpus: float) -> None:
        self.cpus = cpus
        self.temp = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # short: Ray's unix sockets live under it
        port = free_port()
        self.address = f"127.0.0.1:{port}"
        args = ["--head", "--port", str(port), "--node-ip-address", "127.0.0.1", "--include-dashboard", "false"]
        self.head = RayNode([*args, "--temp-dir", str(self.temp)], cpus, self.temp / "head.log")
        self.workers: list[RayNode] = []
        wait_nodes(self.address, 1, self.head)

    def add_worker(self) -> RayNode:
        node = RayNode(
            ["--address", self.address, "--node-ip-address", "127.0.0.1"],
            self.cpus,
            self.temp / f"worker-{len(self.workers)}.log",
        )
        self.workers.append(node)
        wait_nodes(self.address, 1 + sum(w.proc.poll() is None for w in self.workers), node)
        return node

    def close(self) -> None:
        import shutil

        for node in [*self.workers, self.head]:
            if node.proc.poll() is None:
                node.stop()
        shutil.rmtree(self.temp, ignore_errors=True)
