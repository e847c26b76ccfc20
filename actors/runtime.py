"""The actor base: a Zenoh session from config, a liveliness token, clean shutdown, structured logs,
and counted rejections. Actors are thin: they wire `core` to Zenoh and nothing more.
"""

from __future__ import annotations

import json
import queue
import signal
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np
import pinocchio as pin
import zenoh

from core.config import LaunchConfig, ZenohConfig
from core.keys import RigKeys
from core.messages import ENCODING

# Command streams: newest wins, a late one is useless, so DROP under back-pressure.
REALTIME_QOS = dict(priority=zenoh.Priority.REAL_TIME, express=True, congestion_control=zenoh.CongestionControl.DROP)
# Streams that are also the recording (follower state): same priority, but never dropped.
RECORDED_QOS = dict(priority=zenoh.Priority.REAL_TIME, express=True, congestion_control=zenoh.CongestionControl.BLOCK)


def free_local_port() -> int:
    """A TCP port free on 127.0.0.1 right now (for test and benchmark rigs)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zenoh_config(z: ZenohConfig) -> zenoh.Config:
    """A zenoh.Config from the rig's settings: explicit endpoints, multicast scouting off by default."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(z.mode))
    endpoints = list(z.connect) + ([z.embedded_router] if z.embedded_router else [])
    if endpoints:
        cfg.insert_json5("connect/endpoints", json.dumps(endpoints))
    # A peer that listens nowhere cannot take the direct links gossip tells other peers to open,
    # and traffic between peers then stalls; listen on loopback unless told otherwise.
    listen = list(z.listen) or (["tcp/127.0.0.1:0"] if z.mode == "peer" else [])
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(z.multicast_scouting))
    return cfg


def router_config(endpoint: str) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("listen/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return cfg


class Actor:
    """Base class: `run()` is the actor's loop; it should return when `self.stopping` is set."""

    kind = "actor"

    def __init__(self, name: str, config: LaunchConfig, session_id: str = "") -> None:
        self.name = name
        self.config = config
        self.session_id = session_id
        self.keys = RigKeys(config.rig.namespace)
        self.stopping = threading.Event()
        self.rejected: Counter[str] = Counter()
        self._last_reject_log = 0.0
        self.session: zenoh.Session | None = None
        self._token = None

    # --- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)
        zenoh.init_log_from_env_or("error")
        self.session = zenoh.open(zenoh_config(self.config.zenoh))
        self._token = self.session.liveliness().declare_token(self.keys.alive(self.name))
        self.log("started", kind=self.kind)

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.log("stopping", signal=signal.Signals(signum).name)
        self.stopping.set()

    def close(self) -> None:
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        if self.session is not None:
            self.session.close()
            self.session = None
        self.log("stopped", rejected=sum(self.rejected.values()))

    def main(self) -> int:
        """Start, run, close; the process exit code."""
        code = 0
        try:
            self.start()
            code = self.run() or 0
        except Exception as exc:  # an actor crash is logged and reported to the supervisor by exit code
            self.log("crashed", error=f"{exc.__class__.__name__}: {exc}")
            code = 1
        finally:
            try:
                self.close()
            except Exception as exc:
                self.log("close_failed", error=str(exc))
        return code

    def run(self) -> int:
        raise NotImplementedError

    # --- helpers ------------------------------------------------------------------------------
    def log(self, event: str, **fields: Any) -> None:
        """One JSON line on stderr: time, actor, event, fields."""
        line = {"t": round(time.time(), 6), "actor": self.name, "event": event, **fields}
        print(json.dumps(line, default=str), file=sys.stderr, flush=True)

    def reject(self, key: str, error: Exception | str) -> None:
        """Count a rejected message; log it, at most 5 lines a second."""
        self.rejected[key] += 1
        now = time.monotonic()
        if now - self._last_reject_log > 0.2:
            self._last_reject_log = now
            self.log("rejected", key=key, error=str(error), count=self.rejected[key])

    def publisher(self, key: str, realtime: bool = True, recorded: bool = False) -> zenoh.Publisher:
        if recorded:
            qos = RECORDED_QOS
        else:
            qos = REALTIME_QOS if realtime else dict(congestion_control=zenoh.CongestionControl.BLOCK)
        return self.session.declare_publisher(key, encoding=zenoh.Encoding(ENCODING), **qos)

    def subscribe_queue(self, key: str, maxsize: int = 4096, keep: Callable[[bytes], bool] | None = None) -> queue.Queue:
        """Samples of `key` in a queue.Queue: `get(timeout=...)` wakes as soon as one arrives and
        stays interruptible, where polling `try_recv` with sleeps costs a sleep per message.
        Used on the lockstep path, where every hop is on the critical path. `keep` filters in the
        receiving thread, so the consumer wakes only for what it needs."""
        q: queue.Queue = queue.Queue(maxsize)

        def on_sample(sample: zenoh.Sample) -> None:
            payload = sample.payload.to_bytes()
            if keep is not None and not keep(payload):
                return
            try:
                q.put_nowait(payload)
            except queue.Full:
                self.reject(key, "receive queue full")

        self.session.declare_subscriber(key, on_sample)
        return q

    def call(self, actor: str, verb: str, request: dict | None = None, timeout_s: float = 15.0) -> Any:
        """Query `<ns>/<actor>/@rpc/<verb>` with a msgpack request; the decoded reply, or
        RuntimeError naming the RPC and the error the actor replied with."""
        payload = msgpack.packb(request) if request is not None else None
        replies = list(self.session.get(self.keys.rpc(actor, verb), payload=payload, timeout=timeout_s))
        if not replies or replies[0].ok is None:
            err = replies[0].err.payload.to_bytes() if replies and replies[0].err is not None else b"no reply"
            raise RuntimeError(f"{actor} {verb} failed: {err!r}")
        return msgpack.unpackb(replies[0].ok.payload.to_bytes())

    def reset_sim_scene(self, position: np.ndarray, rotation: np.ndarray, noise_run: int = 0) -> None:
        """Sim: fresh scene, arm settled at this TCP pose, this F/T noise realisation."""
        request = {
            "position": np.asarray(position, float).tolist(),
            "rotvec": pin.log3(rotation).tolist(),
            "noise_run": noise_run,
        }
        self.call("follower", "reset_scene", request)

    def sim_outcome(self) -> dict | None:
        """Sim: the task's result now (the follower's outcome RPC), None if it has none."""
        try:
            return self.call("follower", "outcome", timeout_s=5.0)
        except RuntimeError:
            return None

    def wait_alive(self, actors: tuple[str, ...], timeout_s: float) -> None:
        """Block until every named actor's liveliness token is seen; raises on timeout."""
        deadline = time.monotonic() + timeout_s
        while not self.stopping.is_set():
            replies = self.session.liveliness().get(self.keys.alive_all, timeout=1.0)
            seen = {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok is not None}
            missing = [a for a in actors if a not in seen]
            if not missing:
                return
            if time.monotonic() > deadline:
                raise TimeoutError(f"actors not alive after {timeout_s} s: {', '.join(missing)}")
            time.sleep(0.05)
