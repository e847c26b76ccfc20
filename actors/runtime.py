"""The actor base: a Zenoh session from config, a liveliness token, clean shutdown, structured logs,
and every input accounted for. Actors are thin: they wire `core` to Zenoh and nothing more.

Inputs: each subscribed key is a `core.inbox.Inbox` fed from the Zenoh callback (size limit, decode,
validation there, never on the actor's loop); each RPC verb is served on one worker thread, its
request decoded by core/messages and counted. The counts go out as an `actor_status` message on
`<ns>/<actor>/status` about once a second and in the `stopped` log line at exit.

Waiting: an actor never sleeps hoping another process got somewhere; it waits on the condition
itself with `wait_until` (one helper, with a timeout and an error naming what did not come):
- another actor is up and its inputs exist: `wait_alive` (its liveliness token, which the follower,
  the recorder and the dataset writer declare only after their subscriptions and RPCs);
- the actors an actor was started after (the supervisor names them in HASTEN_START_AFTER: data sinks
  before producers) are up, before `run()`;
- this session can reach the subscribers of what it publishes: `wait_routes` (Zenoh's matching
  status of each publisher);
- the recorder has an episode on disk, its markers and its ticks: `wait_recorded` (the recorder's
  own `@rpc/sync` answer), before a producer that ends the rig exits.
At exit, `close()` undeclares the actor's subscribers and queryables before closing the session:
a session closed under a live stream logs Zenoh's `Received Data for unknown expr_id` (it forgets
its key expressions first, while the stream still arrives); undeclared first, nothing is routed to
it any more.
"""

from __future__ import annotations

import collections
import contextlib
import gc
import json
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable
from typing import Any

import msgpack
import numpy as np
import pinocchio as pin
import zenoh

from core.config import LaunchConfig, ZenohConfig
from core.inbox import Counts, Inbox
from core.keys import RigKeys
from core.messages import ENCODING, ActorStatus, Header, Message, MessageError, encode, error_reply, ok_reply
from core.network import SUBSCRIBE, Identity, ca_path, permissions, session_zenoh_config
from core.timing import LoopHealth

STATUS_PERIOD_S = 1.0
RPC_WAIT_S = 15.0
ROUTE_WAIT_S = 10.0  # the subscribers' routes reach a new publisher in milliseconds; this is a fault
RECORDED_WAIT_S = 30.0  # the recorder's account of an episode trails its last messages by a moment
START_AFTER_ENV = "HASTEN_START_AFTER"  # the actors the supervisor started this one after (names, comma-separated)
START_AFTER_WAIT_S = 60.0  # for an actor without a start_timeout_s of its own

# Command streams: newest wins, a late one is useless, so DROP under back-pressure.
REALTIME_QOS = dict(priority=zenoh.Priority.REAL_TIME, express=True, congestion_control=zenoh.CongestionControl.DROP)
# Streams that are also the recording (follower state): same priority, but never dropped.
RECORDED_QOS = dict(priority=zenoh.Priority.REAL_TIME, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
# Lockstep's follower states: lossless too, but batched (not express): with a window of commands in
# flight several blocks may share one write (measured `hasten bench lockstep`: ~7 % faster), and no
# wall clock waits on any one of them.
LOCKSTEP_QOS = dict(priority=zenoh.Priority.REAL_TIME, express=False, congestion_control=zenoh.CongestionControl.BLOCK)


def write_log_line(stream: Any, line: dict) -> None:
    """One JSON log line in one write: threads of a process (and processes sharing a log file,
    opened for appending) never interleave inside a line, as print()'s text-then-newline can."""
    stream.write(json.dumps(line, default=str) + "\n")
    stream.flush()


def wait_until(
    ready: Callable[[], bool],
    what: str | Callable[[], str],
    timeout_s: float,
    *,
    changed: threading.Event | None = None,
    stopping: threading.Event | None = None,
    poll_s: float = 0.05,
) -> bool:
    """Block until `ready()` holds: the one way an actor waits for another process to get somewhere.

    `ready` is checked at once, again as soon as `changed` is set (by a callback that saw the
    condition move: a matching listener) and at the latest every `poll_s` (for what only a query
    can see: a liveliness get, the recorder's sync). True once ready; False once `stopping` is
    set (`ready` is then not asked again); after `timeout_s`, TimeoutError with `what` (a
    callable: computed then, e.g. who is still missing) and the time waited."""
    deadline = time.monotonic() + timeout_s
    while True:
        if changed is not None:
            changed.clear()  # before the check: a change during it wakes the next wait
        if stopping is not None and stopping.is_set():
            return False
        if ready():
            return True
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"{what() if callable(what) else what} (waited {timeout_s:g} s)")
        pause = min(poll_s, left)
        if changed is not None:
            changed.wait(pause)
        elif stopping is not None:
            stopping.wait(pause)
        else:
            time.sleep(pause)


def wait_listening(port: int, proc: subprocess.Popen | None, what: str, timeout_s: float = 15.0) -> None:
    """Until something accepts TCP connections on 127.0.0.1:`port` (a router the actors will be
    clients of); raises if `proc` (what should open it) exits first or nothing listens in time."""

    def listening() -> bool:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"{what} exited (code {proc.returncode}) before anything listened on port {port}")
        with socket.socket() as s:
            s.settimeout(0.2)
            return s.connect_ex(("127.0.0.1", port)) == 0

    try:
        wait_until(listening, f"{what}: nothing listens on port {port}", timeout_s)
    except TimeoutError as exc:
        raise RuntimeError(str(exc)) from None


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


def open_session(config: LaunchConfig, ident: Identity, host: str | None = None) -> zenoh.Session:
    """A Zenoh session for `ident` under the config's network profile: on a rig with [hosts], a
    client of `host`'s router (mtls: with `ident`'s certificate); else the [zenoh] endpoints. A
    failure says what could not be reached and what to check, naming files, never their content."""
    if not config.hosts:
        return zenoh.open(zenoh_config(config.zenoh))
    if host is None:
        raise ValueError(f"{config.path}: a rig with [hosts]: say which host this runs on (--host)")
    if host not in config.hosts:
        raise ValueError(f"{config.path}: no host named {host!r} (have: {', '.join(config.hosts)})")
    if config.zenoh.security == "mtls":
        for path in (ca_path(config.zenoh.keys), ident.cert_path(config.zenoh.keys), ident.key_path(config.zenoh.keys)):
            if not path.exists():
                raise ValueError(
                    f"{config.path}: zenoh.keys: {path}: no such file ({ident.role} {ident.name!r} has no credentials;"
                    f" `hasten keys add {ident.name} --role {ident.role} --config {config.path}`)"
                )
    cfg = session_zenoh_config(config, ident, host)
    try:
        return zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    except zenoh.ZError as exc:
        endpoint = cfg["connect"]["endpoints"][0]
        hint = (
            "is the host's router running (hasten launch ... --host)? is the certificate signed by the lab's CA"
            f" in {ca_path(config.zenoh.keys)}?"
            if config.zenoh.security == "mtls"
            else "is the host's router running (hasten launch ... --host)?"
        )
        raise ConnectionError(f"{ident.role} {ident.name}: could not connect to {endpoint}: {hint} ({exc})") from None


def router_config(endpoint: str) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("listen/endpoints", json.dumps([endpoint]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    return cfg


REFUSED_EXIT = 3  # an actor that cannot start as configured: restarting it would not help


class StartupRefused(RuntimeError):
    """The actor cannot run as configured (e.g. its recording path holds another launch's
    recording): it exits with REFUSED_EXIT, and the supervisor stops the rig instead of restarting it."""


def _error_text(payload: bytes) -> str:
    """The `error` of an error reply, or its bytes shown as they are."""
    try:
        reply = msgpack.unpackb(payload)
    except Exception:  # not msgpack: show what came
        return repr(payload[:200])
    return str(reply.get("error", reply)) if isinstance(reply, dict) else repr(reply)


def follower_tcp(config: LaunchConfig) -> pin.SE3:
    """Flange -> TCP of the rig's follower, which every actor computing TCP poses from joints must
    share (leader joints, recorded demonstrations): a sim follower's is its scene's tool, a real
    arm's its configured `tcp_z_m`."""
    from core.sim.scenes import build_scene

    follower = next((a for a in config.actors.values() if a.kind == "follower"), None)
    if follower is not None and follower.params.backend == "ur_rtde":
        return pin.SE3(np.eye(3), np.array([0.0, 0.0, follower.params.tcp_z_m]))
    return build_scene(config.rig.task, config.rig.offset).tcp_offset


class RpcError(RuntimeError):
    """An RPC that failed: no reply, or the actor replied with an error (the message names it)."""


def _complete(reply: dict, want: dict[str, int]) -> bool:
    """Whether a recorder's sync answer holds an episode whole: both markers, `want` per key."""
    counts = reply.get("counts", {})
    return bool(reply.get("started") and reply.get("ended")) and all(counts.get(k, 0) >= n for k, n in want.items())


class BoundedWriter:
    """Publishes messages on its own thread from a bounded queue, so a slow subscriber (the
    recorder, a viewer: the stream never drops, so Zenoh blocks the publisher) stalls this thread
    and never the caller's control loop. A message that finds the queue full is dropped and
    counted; the subscriber sees a gap in `seq`."""

    def __init__(
        self, publisher: zenoh.Publisher, capacity: int, name: str, spawn: Callable[..., threading.Thread] | None = None
    ) -> None:
        self.publisher = publisher
        self.capacity = capacity
        self.name = name
        self.sent = 0
        self.dropped = 0
        self._queue: collections.deque = collections.deque()
        self._ready = threading.Condition()
        self._closed = False
        # Started by the actor's `spawn` (its death logged and fatal) or as a plain thread (tests).
        start = spawn or (lambda target, name: _started(threading.Thread(target=target, name=name, daemon=True)))
        self._thread = start(self._run, f"writer:{name}")

    def put(self, msg: Message) -> bool:
        """Queue `msg` (encoded on the writer thread); False if the queue was full (dropped)."""
        with self._ready:
            if len(self._queue) >= self.capacity:
                self.dropped += 1
                return False
            self._queue.append(msg)
            self._ready.notify()
        return True

    def _run(self) -> None:
        while True:
            with self._ready:
                while not self._queue and not self._closed:
                    self._ready.wait()
                if not self._queue:
                    return
                msg = self._queue.popleft()
            payload = encode(msg)  # a failure here is a bug: it ends the thread, which the actor reports
            try:
                self.publisher.put(payload)
            except zenoh.ZError:
                if self._closed:  # the session is closing
                    return
                raise
            self.sent += 1

    def close(self, timeout_s: float = 2.0) -> None:
        """Send what is queued (for up to `timeout_s`), then stop; the rest counts as dropped."""
        with self._ready:
            self._closed = True
            self._ready.notify()
        self._thread.join(timeout_s)
        with self._ready:
            self.dropped += len(self._queue)
            self._queue.clear()

    def counts(self) -> list[int]:
        """[sent, dropped]"""
        return [self.sent, self.dropped]


def _started(thread: threading.Thread) -> threading.Thread:
    thread.start()
    return thread


class Actor:
    """Base class: `run()` is the actor's loop; it should return when `self.stopping` is set.

    No thread of an actor dies silently: the ones it starts through `spawn` (the RPC worker, the
    status publisher, each bounded writer, the camera) log an exception that ends them with its
    traceback (`thread_died`), count it (`thread_deaths` in the final `stopped` line) and stop the
    actor, whose process then exits 1 (`crashed`) for its supervisor and restart policy to decide.

    An actor whose inputs or RPCs must exist before others may use it (the follower, the recorder)
    sets `announce_when_ready` and calls `announce()` once they are declared; others are announced
    (their liveliness token declared) as soon as their session is open."""

    kind = "actor"
    announce_when_ready = False

    def __init__(self, name: str, config: LaunchConfig, session_id: str = "", launch_id: str = "") -> None:
        self.name = name
        self.config = config
        self.session_id = session_id
        self.launch_id = launch_id  # the supervisor run this process belongs to ("" = started by hand)
        self.keys = RigKeys(config.rig.namespace)
        self.stopping = threading.Event()
        self.inboxes: dict[str, Inbox] = {}
        self.rpc_counts: dict[str, Counts] = {}
        self._counts_lock = threading.Lock()
        self._last_reject_log = 0.0
        self.session: zenoh.Session | None = None
        self._token = None
        self._rpc_queue: queue.Queue = queue.Queue()
        self._status_seq = 0
        self.writers: dict[str, BoundedWriter] = {}
        self._declared: list[zenoh.Subscriber | zenoh.Queryable] = []  # undeclared before the session closes
        self.thread_deaths: collections.Counter[str] = collections.Counter()
        self.thread_failure: str | None = None  # the first thread death, which ends the actor
        self._closing = False

    def spawn(self, target: Callable[[], None], name: str) -> threading.Thread:
        """Start `target` on a daemon thread whose death is logged, counted and ends the actor."""

        def guarded() -> None:
            try:
                target()
            except Exception as exc:
                if self._closing:  # the session went away under it while the actor closes
                    return
                self.thread_deaths[name] += 1
                error = f"{exc.__class__.__name__}: {exc}"
                self.log("thread_died", thread=name, error=error, traceback=traceback.format_exc()[-4000:])
                if self.thread_failure is None:
                    self.thread_failure = f"thread {name} died: {error}"
                self.stopping.set()

        return _started(threading.Thread(target=guarded, name=name, daemon=True))

    # --- lifecycle ----------------------------------------------------------------------------
    def start(self) -> None:
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)
        zenoh.init_log_from_env_or("error")
        host = self.config.actors[self.name].common.host if self.name in self.config.actors else None
        self.session = open_session(self.config, Identity("actor", self.name), host)
        self._status_pub = self.publisher(self.keys.status(self.name), realtime=False)
        self.spawn(self._serve_rpcs, "rpc")
        self.spawn(self._publish_status_periodically, "status")
        if not self.announce_when_ready:
            self.announce()
        self.log("started", kind=self.kind)

    def announce(self) -> None:
        """Declare this actor's liveliness token: from now on others may rely on its inputs."""
        if self._token is None:
            self._token = self.session.liveliness().declare_token(self.keys.alive(self.name))

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.log("stopping", signal=signal.Signals(signum).name)
        self.stopping.set()

    def close(self) -> None:
        self._closing = True
        self.stopping.set()  # the status thread stops before the session goes
        for inbox in self.inboxes.values():
            inbox.close()
        self.undeclare_inputs()
        for writer in self.writers.values():
            writer.close()
        final = self.input_counts()
        if self.session is not None:
            try:
                self._publish_status(final=True)
            except Exception as exc:  # the status is a courtesy; the log line below carries the same
                self.log("status_failed", error=str(exc))
        if self._token is not None:
            self._token.undeclare()
            self._token = None
        if self.session is not None:
            self.session.close()
            self.session = None
        outputs = {"outputs": self.output_counts()} if self.writers else {}
        deaths = {"thread_deaths": dict(self.thread_deaths)} if self.thread_deaths else {}
        self.log("stopped", inputs=final, cpu_s=round(time.process_time(), 3), **outputs, **deaths)  # cpu: the rig's profile

    def undeclare_inputs(self) -> None:
        """Undeclare this actor's subscribers and queryables (Zenoh stops routing to them; what is
        already on its way is dropped by the session quietly). Closing a session that still
        subscribes to a live stream logs `Received Data for unknown expr_id` for each message
        arriving while it closes: it forgets its key expressions before its links."""
        declared, self._declared = self._declared, []
        for entity in declared:
            with contextlib.suppress(zenoh.ZError):  # the session is closed already
                entity.undeclare()

    def main(self) -> int:
        """Start, wait for the actors started before this one, run, close; the process exit code."""
        code = 0
        try:
            self.start()
            self._wait_started_before()
            # What the actor built to start (its models, the simulator, Zenoh, numba kernels: some
            # 170,000 objects in a follower) goes out of the garbage collector's reach: a full
            # collection then walks only what was made since. Without it a payload that makes many
            # objects at once (2,000 nested msgpack arrays, 2 KB) set off full collections that
            # held the GIL, and the 500 Hz loop, for 74 ms here and 314-848 ms on a loaded machine.
            gc.collect()
            self.freeze_heap()
            code = self.run() or 0
            if self.thread_failure is not None:  # a thread died and stopped the actor: not a clean end
                self.log("crashed", error=self.thread_failure)
                code = 1
        except StartupRefused as exc:
            self.log("refused", error=str(exc))
            print(f"hasten: {self.name}: {exc}", file=sys.stderr, flush=True)
            code = REFUSED_EXIT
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

    def freeze_heap(self) -> None:
        """Move every object alive now out of the garbage collector's generations (gc.freeze: no
        collection, no pause): later full collections walk only what is made after this."""
        gc.freeze()
        self.log("heap_frozen", objects=gc.get_freeze_count())

    def _wait_started_before(self) -> None:
        """The supervisor starts all of a host's actors at once and names, in HASTEN_START_AFTER,
        the ones this actor comes after (data sinks before producers: core/config.py's start
        order); their liveliness tokens, each declared once its inputs exist, are awaited here,
        so that nothing this actor publishes misses a sink. Started by hand: nothing to wait for."""
        names = tuple(n for n in os.environ.get(START_AFTER_ENV, "").split(",") if n)
        if not names:
            return
        actor = self.config.actors.get(self.name)
        timeout_s = getattr(actor.params, "start_timeout_s", START_AFTER_WAIT_S) if actor else START_AFTER_WAIT_S
        self.wait_alive(names, timeout_s)

    # --- helpers ------------------------------------------------------------------------------
    def log(self, event: str, **fields: Any) -> None:
        """One JSON line on stderr: time, actor, event, fields."""
        line = {"t": round(time.time(), 6), "actor": self.name, "event": event, **fields}
        write_log_line(sys.stderr, line)

    def log_rejected(self, key: str, error: Exception | str) -> None:
        """Log a rejection, at most 5 lines a second (the counting is the inbox's)."""
        now = time.monotonic()
        if now - self._last_reject_log > 0.2:
            self._last_reject_log = now
            self.log("rejected", key=key, error=str(error)[:300])

    def publisher(self, key: str, realtime: bool = True, recorded: bool = False, lockstep: bool = False) -> zenoh.Publisher:
        if lockstep:
            qos = LOCKSTEP_QOS
        elif recorded:
            qos = RECORDED_QOS
        else:
            qos = REALTIME_QOS if realtime else dict(congestion_control=zenoh.CongestionControl.BLOCK)
        return self.session.declare_publisher(key, encoding=zenoh.Encoding(ENCODING), **qos)

    def writer(self, key: str, capacity: int = 1024, recorded: bool = True) -> BoundedWriter:
        """A publisher on `key` fed through a BoundedWriter (see there); its counts go in actor_status."""
        w = self.writers[key] = BoundedWriter(self.publisher(key, recorded=recorded), capacity, key, spawn=self.spawn)
        return w

    def output_counts(self) -> dict[str, list[int]]:
        """[sent, dropped] per key published through a BoundedWriter."""
        return {key: w.counts() for key, w in self.writers.items()}

    # --- inputs -------------------------------------------------------------------------------
    def inbox(
        self,
        key: str,
        types: type | tuple[type, ...],
        capacity: int = 4096,
        keep: Callable[[Message], bool] | None = None,
        admit: Callable[[Message], str | None] | None = None,
    ) -> Inbox:
        """Subscribe `key` into a counted, validating Inbox (see core/inbox.py). The Zenoh callback
        refuses an oversized payload by its length before copying it, then decodes and validates;
        the actor's loop only ever sees valid messages of `types`."""
        box = Inbox(key, types, capacity=capacity, keep=keep, on_reject=self.log_rejected, admit=admit)

        def on_sample(sample: zenoh.Sample) -> None:
            if box.oversized(len(sample.payload)):
                return
            box.offer(sample.payload.to_bytes())

        self._declared.append(self.session.declare_subscriber(key, on_sample))
        self.inboxes[key] = box
        return box

    def serve(self, verb: str, handler: Callable[[bytes | None], dict]) -> None:
        """Answer `<ns>/<name>/@rpc/<verb>`. `handler(payload)` runs on the RPC worker thread (it may
        wait for the actor's loop) and returns the reply fields; a MessageError or ValueError it
        raises becomes an error reply naming the problem. Every request is counted."""
        key = self.keys.rpc(self.name, verb)
        counts = self.rpc_counts.setdefault(key, Counts())

        def on_query(query: zenoh.Query) -> None:
            with self._counts_lock:
                counts.received += 1
            self._rpc_queue.put((query, key, handler, counts))

        self._declared.append(self.session.declare_queryable(key, on_query))

    def _serve_rpcs(self) -> None:
        while True:
            query, key, handler, counts = self._rpc_queue.get()
            with query:
                try:
                    payload = query.payload.to_bytes() if query.payload is not None else None
                    reply = handler(payload)
                    query.reply(query.key_expr, ok_reply(**reply))
                    with self._counts_lock:
                        counts.accepted += 1
                except (MessageError, ValueError, TimeoutError) as exc:
                    with self._counts_lock:
                        counts.rejected += 1
                    self.log_rejected(key, exc)
                    query.reply_err(error_reply(str(exc)[:500]))
                except Exception as exc:  # a bug in a handler must not end the RPC thread
                    with self._counts_lock:
                        counts.rejected += 1
                    self.log("rpc_failed", key=key, error=f"{exc.__class__.__name__}: {exc}")
                    query.reply_err(error_reply(f"internal error: {exc.__class__.__name__}"))

    def input_counts(self) -> dict[str, list[int]]:
        """[received, accepted, rejected, dropped] per input key and RPC."""
        out = {key: box.snapshot() for key, box in self.inboxes.items()}
        with self._counts_lock:
            out.update({key: c.as_list() for key, c in self.rpc_counts.items()})
        return out

    def loop_health(self) -> LoopHealth | None:
        """The health of the actor's periodic loop, where it has one its status reports (None: none)."""
        return None

    def _publish_status(self, final: bool = False) -> None:
        h = self.loop_health()
        status = ActorStatus(
            actor=self.name,
            inputs=self.input_counts(),
            outputs=self.output_counts(),
            final=final,
            health=h.state if h is not None else "ok",
            rate_hz=round(h.achieved_hz, 1) if h is not None else 0.0,
            missed_share=round(h.missed_share, 4) if h is not None else 0.0,
            header=Header(seq=self._status_seq, t_ns=time.time_ns()),
        )
        self._status_seq += 1
        self._status_pub.put(encode(status))

    def _publish_status_periodically(self) -> None:
        while not self.stopping.wait(STATUS_PERIOD_S):
            self._publish_status()  # a failure ends the thread, and the actor (spawn)

    # --- outputs to other actors ---------------------------------------------------------------
    def call(self, actor: str, verb: str, request: dict | None = None, timeout_s: float = RPC_WAIT_S) -> dict:
        """Query `<ns>/<actor>/@rpc/<verb>` with a msgpack request; the decoded reply, or RpcError
        naming the RPC and the error the actor replied with (or that none replied)."""
        payload = msgpack.packb(request) if request is not None else None
        replies = list(self.session.get(self.keys.rpc(actor, verb), payload=payload, timeout=timeout_s))
        if not replies or replies[0].ok is None:
            err = _error_text(replies[0].err.payload.to_bytes()) if replies and replies[0].err is not None else "no reply"
            raise RpcError(f"{actor} {verb} failed: {err}")
        reply = msgpack.unpackb(replies[0].ok.payload.to_bytes())
        if not isinstance(reply, dict):
            raise RpcError(f"{actor} {verb}: reply is not a map")
        return reply

    def reset_sim_scene(
        self,
        position: np.ndarray,
        rotation: np.ndarray,
        noise_run: int = 0,
        tick: int | None = None,
        session: int | None = None,
        session_time_s: float | None = None,
        window: int = 1,
    ) -> dict:
        """Sim: fresh scene, arm settled at this TCP pose, this F/T noise realisation; `tick` = the
        next tick this producer will send; `session` = the F/T sensor session; `window` = the ticks
        this producer would have in flight (lockstep). A protective stop left by the last run is
        cleared first (the scene reset itself refuses to clear one). The follower's reply: its
        `window` is the credit granted (absent: 1)."""
        request = {
            "position": np.asarray(position, float).tolist(),
            "rotvec": pin.log3(rotation).tolist(),
            "noise_run": noise_run,
        }
        if tick is not None:
            request["tick"] = tick
        if session is not None:
            request["session"] = session
        if session_time_s is not None:
            request["session_time_s"] = session_time_s
        if window != 1:
            request["window"] = window
        try:
            return self.call("follower", "reset_scene", request)
        except RpcError as exc:
            if "protective stop" not in str(exc):
                raise
            self.call("follower", "reset")
            return self.call("follower", "reset_scene", request)

    def sim_outcome(self) -> dict | None:
        """Sim: the task's result now (the follower's outcome RPC), None if it has none."""
        try:
            reply = self.call("follower", "outcome", timeout_s=5.0)
        except RpcError:
            return None
        reply.pop("ok", None)
        return reply

    def wait_alive(self, actors: tuple[str, ...], timeout_s: float) -> None:
        """Block until every named actor's liveliness token is seen (asked again every 50 ms);
        returns early if this actor is stopping; raises TimeoutError naming the missing ones."""
        missing = list(actors)

        def alive() -> bool:
            replies = self.session.liveliness().get(self.keys.alive_all, timeout=1.0)
            seen = {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok is not None}
            missing[:] = [a for a in actors if a not in seen]
            return not missing

        wait_until(alive, lambda: f"actors not alive: {', '.join(missing)}", timeout_s, stopping=self.stopping)

    def wait_routes(
        self, publishers: Iterable[zenoh.Publisher], readers: tuple[str, ...], timeout_s: float = ROUTE_WAIT_S
    ) -> bool:
        """Block until this session knows a subscriber of each publisher whose key one of `readers`
        subscribes to (the rig's access rules say who reads what: core/network.py), so that what
        is published next reaches them. Zenoh's matching status is one bit per publisher (some
        subscriber is known); awaited after `wait_alive(readers)`, whose tokens each reader
        declares after its subscriptions, it means their routes reached this session. False if
        stopping first; TimeoutError naming the keys without a route."""
        wanted = [p for p in publishers if self._read_by(str(p.key_expr), readers)]
        changed = threading.Event()
        listeners = [p.declare_matching_listener(lambda _status: changed.set()) for p in wanted]
        try:
            return wait_until(
                lambda: all(p.matching_status.matching for p in wanted),
                lambda: (
                    "no subscriber reachable for "
                    + ", ".join(str(p.key_expr) for p in wanted if not p.matching_status.matching)
                    + f" (read by {', '.join(readers)})"
                ),
                timeout_s,
                changed=changed,
                stopping=self.stopping,
            )
        finally:
            for listener in listeners:
                listener.undeclare()

    def _read_by(self, key: str, readers: tuple[str, ...]) -> bool:
        """Whether one of `readers` subscribes to `key`."""
        subscribed = (
            expr for name in readers for grants, expr in permissions(self.config, Identity("actor", name)) if grants == SUBSCRIBE
        )
        return any(zenoh.KeyExpr(key).intersects(zenoh.KeyExpr(expr)) for expr in subscribed)

    def recorders(self) -> list[str]:
        """The rig's recorders, by name."""
        return [a.name for a in self.config.actors.values() if a.kind == "recorder"]

    def wait_recorded(
        self,
        episode: int,
        first_tick: int,
        end_tick: int,
        want: dict[str, int],
        timeout_s: float = RECORDED_WAIT_S,
        interruptible: bool = True,
    ) -> bool:
        """Block until every recorder of the rig says, in its `@rpc/sync` answer (given once what it
        received is flushed to disk), that it recorded episode `episode`'s start and end markers
        and at least `want[key]` messages of each key over ticks first_tick .. end_tick - 1. A
        producer whose end stops the rig waits so before it exits: the rig is then stopped only
        once the recording holds the episode. False if stopping first (unless not `interruptible`:
        an episode that ends because the actor is stopped); RpcError if a recorder does not answer
        or refuses (a full disk); TimeoutError with what it recorded."""
        request = {"episode": episode, "first_tick": first_tick, "end_tick": end_tick}
        replies: dict[str, dict] = {}

        def recorded() -> bool:
            for name in self.recorders():
                reply = replies.get(name)
                if reply is None or not _complete(reply, want):
                    replies[name] = reply = self.call(name, "sync", request)
                    if not _complete(reply, want):
                        return False
            return True

        def account() -> str:
            got = {name: {k: r.get(k) for k in ("started", "ended", "counts")} for name, r in replies.items()}
            return f"episode {episode} not recorded whole: {got}, want {want}"

        return wait_until(recorded, account, timeout_s, stopping=self.stopping if interruptible else None)
