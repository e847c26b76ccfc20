"""The supervisor: starts the actors a config assigns to this host as processes, restarts them by
policy, stops them all on Ctrl-C (SIGTERM, then SIGKILL), and runs the host's Zenoh router: in this
process for a single-host config (`[zenoh] embedded_router`), or, on a rig with [hosts], as a child
process (actors/router.py, its audit log in the same log) started before the actors and restarted
whenever it exits.

All of a host's actors are started at once; each runs only once the actors of an earlier start
order (core/config.py ACTOR_KINDS: data sinks first, producers last) are up, which the supervisor
tells it in HASTEN_START_AFTER and the actor awaits by their liveliness tokens (actors/runtime.py):
a producer's first message finds the recorder and the dataset writer subscribed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, replace
from pathlib import Path

import zenoh

from actors.runtime import REFUSED_EXIT, START_AFTER_ENV, free_local_port, router_config, wait_listening, write_log_line
from core.config import ACTOR_KINDS, ActorConfig, LaunchConfig
from core.network import endpoint_port, endpoint_with_port


@dataclass
class Child:
    actor: ActorConfig
    proc: subprocess.Popen | None = None
    restarts: int = 0
    restart_at: float | None = None
    done: bool = False


def new_session_id(out_dir: str) -> str:
    base = time.strftime("%Y%m%d-%H%M%S")
    sid, n = base, 1
    while (Path(out_dir) / sid).exists():
        sid, n = f"{base}-{n}", n + 1
    return sid


class Supervisor:
    def __init__(
        self, config: LaunchConfig, host: str | None, session_id: str, extra_args: list[str], log_path: Path | None = None
    ) -> None:
        self.config = config
        if config.hosts and host is None:
            if len(config.hosts) != 1:
                raise ValueError(f"{config.path}: a rig of several hosts: say which this is (--host {'|'.join(config.hosts)})")
            host = next(iter(config.hosts))
        if config.hosts and host not in config.hosts:
            raise ValueError(f"{config.path}: no host named {host!r} (have: {', '.join(config.hosts)})")
        self.config = config
        self.host = host
        self.router_proc: subprocess.Popen | None = None
        self.router_restarts = 0
        self.session_id = session_id
        self.extra_args = extra_args
        # Data sinks first, producers last (the order is the registry's: core/config.py ACTOR_KINDS).
        actors = sorted(config.actors_on(host), key=lambda a: ACTOR_KINDS[a.kind].start_order)
        if not actors and not config.hosts:  # with [hosts], a host may run just its router
            raise ValueError(f"{config.path}: no actors are assigned to host {host!r}")
        self.children = [Child(a) for a in actors]
        # One id for this supervisor run: a restarted actor gets the same, a new launch another
        # (the recorder continues a recording of its own launch and refuses anyone else's).
        self.launch_id = uuid.uuid4().hex[:16]
        self._stop = False
        self.interrupted: str | None = None  # the signal that stopped the run
        # Actors that failed for good (exited non-zero and not restarted, gave up, failed at their
        # stop): any makes the run's exit code 1, whatever the producer did.
        self.failures: list[str] = []
        # Actors' JSON log lines go to stderr, or all into one file (hasten demo keeps the terminal
        # for progress and tables).
        self._log_file = None
        if log_path is not None:
            log_path.parent.mkdir(parents=True, exist_ok=True)
            self._log_file = open(log_path, "a")  # noqa: SIM115 - closed at the end of run()

    def log(self, event: str, **fields: object) -> None:
        line = {"t": round(time.time(), 6), "actor": "supervisor", "event": event, **fields}
        write_log_line(self._log_file or sys.stderr, line)

    def _spawn(self, child: Child) -> None:
        cmd = [sys.executable, "-m", "tools.cli", "actor", child.actor.name, "--config", str(self.config.path)]
        cmd += ["--session", self.session_id, "--launch", self.launch_id, *self.extra_args]
        env = dict(os.environ, **{START_AFTER_ENV: ",".join(self._started_before(child))})
        child.proc = subprocess.Popen(cmd, env=env, stderr=self._log_file)
        child.restart_at = None
        self.log("spawned", name=child.actor.name, pid=child.proc.pid, restarts=child.restarts)

    def _started_before(self, child: Child) -> list[str]:
        """The actors of this host that `child` runs after: those of an earlier start order that
        have not finished for good (one in its restart back-off comes back)."""
        order = ACTOR_KINDS[child.actor.kind].start_order
        return [c.actor.name for c in self.children if ACTOR_KINDS[c.actor.kind].start_order < order and not c.done]

    def _on_signal(self, signum: int, _frame: object) -> None:
        self.log("stopping", signal=signal.Signals(signum).name)
        self.interrupted = signal.Signals(signum).name
        self._stop = True

    def run(self) -> int:
        """Start, watch and stop the actors; the exit code: the `exit_with` actor's, REFUSED_EXIT, or 1
        where any actor failed (`failures`). A signal stops the run (`interrupted` names it) and the
        process's own handlers come back, so that a command of several stages stops as a whole."""
        before = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            return self._run()
        finally:
            for s, handler in before.items():
                signal.signal(s, handler)

    def _run(self) -> int:
        router = None
        self._pick_router_port()
        z = self.config.zenoh
        if z.embedded_router and (not z.router_host or self.host in (None, z.router_host)):
            try:
                router = zenoh.open(router_config(self.config.zenoh.embedded_router))
            except zenoh.ZError as exc:
                raise SystemExit(
                    f"{self.config.path}: [zenoh] embedded_router = {z.embedded_router!r} could not listen ({exc}); "
                    "is another rig with this config running? Stop it, or give this rig another port\n"
                    "(--router-port N, or --router-port 0: a free one)"
                ) from None
            self.log("router", endpoint=self.config.zenoh.embedded_router)
        exit_code = 0
        try:
            if self.config.hosts:
                self._spawn_router()
            for child in self.children:  # each waits for the ones it comes after (_started_before)
                self._spawn(child)
            exit_code = self._watch()
        finally:
            self._stop_all()
            self._stop_router()
            if router is not None:
                router.close()
            if self.failures:
                self.log("failed", actors=self.failures)
            if self._log_file is not None:
                self._log_file.close()
        where = f"; the actors' log: {self._log_file.name}" if self._log_file is not None else ""
        for failure in self.failures:
            print(f"hasten: actor {failure}{where}", file=sys.stderr)
        return exit_code if exit_code != 0 or not self.failures else 1

    def _pick_router_port(self) -> None:
        """`embedded_router` on port 0 (`hasten launch --router-port 0`, `hasten demo`): a port free now, told
        to every actor this supervisor starts, so that rigs of one config can share a machine."""
        z = self.config.zenoh
        if not z.embedded_router or endpoint_port(z.embedded_router) != 0:
            return
        if z.router_host:
            raise SystemExit(
                f"{self.config.path}: [zenoh] embedded_router on port 0 with router_host: the other hosts must know the port"
            )
        endpoint = endpoint_with_port(z.embedded_router, free_local_port())
        self.config = replace(self.config, zenoh=replace(z, embedded_router=endpoint))
        self.extra_args = [*self.extra_args, "--set", f'zenoh.embedded_router="{endpoint}"']
        print(f"the rig's router: {endpoint} (hasten view/replay/reset --router-port {endpoint_port(endpoint)})", file=sys.stderr)

    # --- the host's router (rigs with [hosts]) ---------------------------------------------------
    def _spawn_router(self, wait_s: float = 15.0) -> None:
        cmd = [sys.executable, "-m", "tools.cli", "router", "--config", str(self.config.path), "--host", self.host]
        self.router_proc = subprocess.Popen(cmd, env=dict(os.environ), stderr=self._log_file)
        port = self.config.hosts[self.host].router_port
        self.log("spawned", name="router", pid=self.router_proc.pid, host=self.host, port=port)
        try:  # actors are clients of it: it must listen first
            wait_listening(port, self.router_proc, f"the router of host {self.host}", wait_s)
        except RuntimeError as exc:
            raise SystemExit(f"{self.config.path}: {exc}") from None

    def _check_router(self) -> None:
        """A router that died is started again at once: the actors' sessions wait for it."""
        if self.router_proc is None or self.router_proc.poll() is None:
            return
        self.log("exited", name="router", code=self.router_proc.returncode)
        self.router_restarts += 1
        self._spawn_router()

    def _stop_router(self) -> None:
        if self.router_proc is None or self.router_proc.poll() is not None:
            return
        self.router_proc.send_signal(signal.SIGTERM)
        try:
            self.router_proc.wait(timeout=self.config.supervisor.stop_timeout_s)
        except subprocess.TimeoutExpired:
            self.router_proc.kill()
            self.router_proc.wait()
        self.log("stopped", name="router", code=self.router_proc.returncode)

    def _watch(self) -> int:
        sup = self.config.supervisor
        while not self._stop:
            self._check_router()
            now = time.monotonic()
            for child in self.children:
                if child.done:
                    continue
                if child.proc is None:
                    if child.restart_at is not None and now >= child.restart_at:
                        self._spawn(child)
                    continue
                rc = child.proc.poll()
                if rc is None:
                    continue
                name = child.actor.name
                self.log("exited", name=name, code=rc)
                child.proc = None
                if rc == REFUSED_EXIT:  # it cannot run as configured: the rig cannot either
                    self.log("stopping", reason=f"{name} refused to start (see its error)")
                    self.failures.append(f"{name} refused to start (exit {rc})")
                    return REFUSED_EXIT
                if name == sup.exit_with and rc == 0:
                    self.log("done", reason=f"{name} finished")
                    return 0
                policy = child.actor.common.restart
                if policy == "always" or (policy == "on-failure" and rc != 0):
                    if child.restarts >= child.actor.common.max_restarts:
                        self.log("gave_up", name=name, restarts=child.restarts)
                        self.failures.append(f"{name} exited {rc} and was not restarted again ({child.restarts} restarts)")
                        child.done = True
                        if name == sup.exit_with:
                            return 1
                        continue
                    delay = child.actor.common.backoff_s * (2**child.restarts)
                    child.restarts += 1
                    child.restart_at = now + delay
                    self.log("restarting", name=name, in_s=delay)
                else:
                    child.done = True
                    if rc != 0 and name != sup.exit_with:
                        self.failures.append(f"{name} exited {rc} (restart = {policy!r})")
                    if name == sup.exit_with:
                        return rc
            if self.children and all(c.done for c in self.children):  # a router-only host runs until stopped
                return 0
            time.sleep(sup.poll_s)  # pacing the poll of the children's exit codes
        return 0

    def _stop_all(self) -> None:
        """SIGTERM producers first and the recorder last; SIGKILL what is still running after the
        timeout. An actor that fails at its stop (exits non-zero, or must be killed) is a failure."""
        timeout = self.config.supervisor.stop_timeout_s
        for child in reversed(self.children):
            if child.proc is None:
                continue
            name = child.actor.name
            if child.proc.poll() is None:
                child.proc.send_signal(signal.SIGTERM)
                try:
                    child.proc.wait(timeout=timeout)
                except subprocess.TimeoutExpired:
                    self.log("killing", name=name)
                    child.proc.kill()
                    child.proc.wait()
                    self.failures.append(f"{name} did not stop within {timeout:g} s of SIGTERM and was killed")
                    self.log("stopped", name=name, code=child.proc.returncode)
                    continue
                self.log("stopped", name=name, code=child.proc.returncode)
            else:
                self.log("exited", name=name, code=child.proc.returncode)
            if child.proc.returncode != 0:
                self.failures.append(f"{name} exited {child.proc.returncode} at its stop")
