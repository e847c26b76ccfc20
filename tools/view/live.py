"""`hasten view --config CFG`: a read-only live view of a running rig for Foxglove.

It subscribes to the rig's data keys over Zenoh (the config's network profile; with mtls as a
viewer identity of `[zenoh] viewers`, which the ACL lets subscribe to data keys and nothing else)
and serves them as Foxglove's well-known schemas over the Foxglove WebSocket protocol, through the
foxglove-sdk's own server (`foxglove.start_server`). Open Foxglove, "Open connection", the URL it
logs. The conversion is the export's (tools/exports/foxglove.py), so a live view and an exported
recording have the same channels:

- `/<ns>/follower/tf`, `.../tcp`, `.../reference`, `.../joints`, `.../force`, `.../torque`,
  `.../wrench`: from the follower state, at most `--rate` Hz (default 50; the state comes at 500 Hz,
  and the newest state wins: the others are counted as skipped, not dropped);
- `/<ns>/follower/log`: every status change and rise of the rejected count (every state is looked at);
- `/<ns>/follower/camera/<name>`: foxglove.RawImage, every frame;
- `/<ns>/follower/cmd/pose`, `/<ns>/leader/joints`, `/<ns>/episodes`: every message;
- `/<ns>/status`: foxglove.Log, each actor's input accounting (about once a second per actor).

Incoming bytes are hostile: each payload is size-checked, decoded and validated by core/messages and
must be the type its key carries; anything else is dropped and counted. It never publishes on
Zenoh: it declares subscribers only (no publisher, queryable or liveliness token). The WebSocket
server advertises no client capabilities (no client publishing, no services, no parameters).

With `--page` (off by default: it is a second listening port and a JPEG encoding of camera frames
that a Foxglove user does not need), it also serves a self-contained browser page on
`http://<bind>:<page-port>/` (default 8080) for people without Foxglove: the camera, the TCP path
against the reference, the force, the follower status and episode markers, live (tools/view/page.py;
it is handed the same validated messages, and is read-only too: GET only, nothing reaches Zenoh).

Logs on stderr, one JSON line each: `serving` (its URL, and the page's as `page`) once the servers
listen, `stopped` with per key [received, decoded, dropped] at exit (SIGINT/SIGTERM).
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from actors.runtime import open_session, write_log_line
from core.config import LaunchConfig
from core.keys import RigKeys
from core.messages import (
    KEY_CARRIES,
    ActorStatus,
    CameraFrame,
    Episode,
    FollowerState,
    FollowerSteps,
    LeaderJoints,
    MessageError,
    PoseCommand,
    decode,
    max_payload_bytes,
)
from core.network import Identity
from tools.exports.foxglove import (
    FollowerConverter,
    _Channels,
    _ts,
    camera_image,
    episode_log,
    joint_states,
    pose_in_frame,
)

DEFAULT_PORT = 8765
DEFAULT_RATE_HZ = 50.0
FOLLOWER_STREAMS = {
    "tf": "FrameTransforms",
    "tcp": "PoseInFrame",
    "reference": "PoseInFrame",
    "joints": "JointStates",
    "force": "Vector3",
    "torque": "Vector3",
    "wrench": "SceneUpdate",
    "log": "Log",
}


def viewer_identity(config: LaunchConfig, name: str | None) -> Identity:
    """The viewer this runs as: `name`, else the config's only viewer, else `foxglove` (which only
    an open profile accepts: with mtls it must be one of `[zenoh] viewers`, with credentials)."""
    viewers = tuple(config.zenoh.viewers)
    if name is None:
        name = viewers[0] if len(viewers) == 1 else "foxglove"
    if config.zenoh.security == "mtls" and name not in viewers:
        have = ", ".join(viewers) or "none"
        raise ValueError(f"{config.path}: viewer {name!r} is not one of [zenoh] viewers (have: {have}); --as NAME")
    return Identity("viewer", name)


class View:
    """Zenoh subscribers feeding Foxglove channels of `context`. `session` is any Zenoh session
    (the view only calls its `declare_subscriber`); `close()` undeclares them and returns the counts."""

    def __init__(
        self, config: LaunchConfig, session: Any, context: Any, rate_hz: float = DEFAULT_RATE_HZ, sink: Any = None
    ) -> None:
        self.sink_errors = 0
        self.sink = sink  # also handed every valid message as (key, msg): the page's feed (tools/view/page.py)
        self.ns = config.rig.namespace
        self.keys = RigKeys(self.ns)
        self.channels = _Channels(context)
        self.period_s = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self.follower = FollowerConverter(self.ns)
        self._lock = threading.Lock()
        self._last_streams = -float("inf")
        self.counts: dict[str, list[int]] = {}  # subscribed key expression -> [received, decoded, dropped]
        self.skipped = 0  # follower states past the rate limit (their logs are still looked at)
        k = self.keys
        cameras = sorted({a.params.camera for a in config.actors.values() if a.kind == "follower"}) or ["front"]
        # Every channel exists from the start, so a client sees them all advertised on connecting.
        for stream, schema in FOLLOWER_STREAMS.items():
            self.channels.declare(f"/{self.ns}/follower/{stream}", schema)
        for name in cameras:
            self.channels.declare(f"/{k.follower_camera(name)}", "RawImage")
        self.channels.declare(f"/{k.follower_cmd_pose}", "PoseInFrame")
        self.channels.declare(f"/{k.leader_joints}", "JointStates")
        self.channels.declare(f"/{k.episodes}", "Log")
        self.channels.declare(f"/{self.ns}/status", "Log")
        subs = [k.follower_state, k.follower_cmd_pose, k.leader_joints, k.episodes, k.status("*")]
        subs += [k.follower_camera(name) for name in cameras]
        self.subscribers = []
        for keyexpr in subs:
            self.counts[keyexpr] = [0, 0, 0]
            self.subscribers.append(session.declare_subscriber(keyexpr, self._callback(keyexpr)))

    def _callback(self, keyexpr: str):
        def on_sample(sample) -> None:
            try:
                self._on_sample(keyexpr, str(sample.key_expr), sample.payload.to_bytes())
            except Exception as exc:  # never let one sample kill the subscriber; count it
                with self._lock:
                    self.counts[keyexpr][2] += 1
                self._warn(keyexpr, f"conversion failed ({exc.__class__.__name__})")

        return on_sample

    def _warn(self, keyexpr: str, error: str) -> None:
        # The first few only: a flood of garbage must not become a flood of log lines.
        c = self.counts[keyexpr]
        if c[2] <= 3:
            write_log_line(sys.stderr, {"event": "dropped", "key": keyexpr, "error": error})

    def _on_sample(self, keyexpr: str, key: str, payload: bytes) -> None:
        mtype = self.keys.message_type(key)
        with self._lock:
            self.counts[keyexpr][0] += 1
        try:
            if mtype is None:
                raise MessageError("message", "key", f"{key!r} is not a data key of {self.ns}")
            if len(payload) > max(max_payload_bytes(t.TYPE) for t in KEY_CARRIES[mtype]):
                raise MessageError(mtype, "payload", f"{len(payload)} bytes exceed the limit")
            msg = decode(payload)
            if not isinstance(msg, KEY_CARRIES[mtype]):
                raise MessageError(mtype, "type", f"{msg.TYPE} on a {mtype} key")
        except MessageError as exc:
            with self._lock:
                self.counts[keyexpr][2] += 1
            self._warn(keyexpr, str(exc))
            return
        with self._lock:
            self.counts[keyexpr][1] += 1
            for t_ns, topic, fmsg in self._convert(key, msg):
                self.channels.log(topic, fmsg, t_ns)
        if self.sink is not None:
            try:
                self.sink(key, msg)
            except Exception as exc:  # the page's trouble is not the sample's: count it apart
                self.sink_errors += 1
                if self.sink_errors <= 3:
                    write_log_line(sys.stderr, {"event": "page_error", "key": key, "error": exc.__class__.__name__})

    def _convert(self, key: str, msg) -> list[tuple[int, str, object]]:
        if isinstance(msg, FollowerState | FollowerSteps):
            states = msg.states() if isinstance(msg, FollowerSteps) else [msg]
            out = []
            for s in states:
                out += self.follower.logs(s)
            now = time.monotonic()
            if now - self._last_streams >= self.period_s:
                self._last_streams = now
                out += self.follower.streams(states[-1])
                self.skipped += len(states) - 1
            else:
                self.skipped += len(states)
            return out
        if isinstance(msg, CameraFrame):
            return [camera_image(key, msg)]
        if isinstance(msg, PoseCommand):
            return [pose_in_frame(key, msg)]
        if isinstance(msg, LeaderJoints):
            return [joint_states(key, msg)]
        if isinstance(msg, Episode):
            return [episode_log(key, msg)]
        if isinstance(msg, ActorStatus):
            return [self._status_log(msg)]
        return []

    def _status_log(self, st: ActorStatus) -> tuple[int, str, object]:
        import foxglove.messages as fm

        bad = {k: v for k, v in st.inputs.items() if v[2] or v[3]}
        level = fm.LogLevel.Warning if bad or st.health != "ok" else fm.LogLevel.Info
        parts = [f"{k} {v[0]} received, {v[2]} rejected, {v[3]} dropped" for k, v in sorted(st.inputs.items())]
        text = f"{st.actor}{' (final)' if st.final else ''}: " + ("; ".join(parts) or "no inputs")
        if st.rate_hz:
            text += f"; loop {st.rate_hz:g} Hz, {100 * st.missed_share:.1f} % of periods missed ({st.health})"
        t_ns = st.header.t_ns
        return t_ns, f"/{self.ns}/status", fm.Log(timestamp=_ts(t_ns), level=level, message=text, name=st.actor)

    def close(self) -> dict[str, list[int]]:
        for sub in self.subscribers:
            sub.undeclare()
        self.subscribers = []
        with self._lock:
            return {k: list(v) for k, v in self.counts.items()}


def run_view(
    config: LaunchConfig,
    host: str | None = None,
    ws_host: str = "127.0.0.1",
    port: int = DEFAULT_PORT,
    viewer: str | None = None,
    rate_hz: float = DEFAULT_RATE_HZ,
    page_port: int | None = None,
    confirm: Callable[[dict], tuple[str, Any]] | None = None,
    operator: str | None = None,
) -> int:
    """Serve until SIGINT or SIGTERM; with `page_port`, the browser page too (tools/view/page.py),
    on the same address as the WebSocket server; with `confirm` (the call of the scheduler's confirm
    RPC as `operator`), the page's operator keys."""
    import foxglove

    from tools.view.page import PageFeed, PageServer

    ident = viewer_identity(config, viewer)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    session = open_session(config, ident, host)
    context = foxglove.Context()
    server = None
    view = None
    page = None
    feed = PageFeed(config.rig.namespace) if page_port is not None else None
    try:
        if feed is not None:  # before the subscribers, so a port in use fails before anything is declared
            page = PageServer(feed, host=ws_host, port=page_port, confirm=confirm, operator=operator)
        view = View(config, session, context, rate_hz=rate_hz, sink=feed.on_message if feed is not None else None)
        server = foxglove.start_server(name=f"hasten {config.rig.namespace}", host=ws_host, port=port, context=context)
        url = f"ws://{ws_host}:{server.port}"
        line = {"event": "serving", "url": url, "namespace": config.rig.namespace, "as": f"{ident.role}:{ident.name}"}
        if page is not None:
            line["page"] = page.start().url
            if confirm is not None:
                line["operator"] = operator
        write_log_line(sys.stderr, line)
        stop.wait()
    finally:
        counts = view.close() if view is not None else {}
        if page is not None:
            page.stop()
        if server is not None:
            server.stop()
        session.close()
        skipped = view.skipped if view is not None else 0
        write_log_line(
            sys.stderr,
            {
                "event": "stopped",
                "counts": counts,  # key expression -> [received, decoded, dropped]
                "rate_limited_states": skipped,
                "published": dict(view.channels.counts) if view is not None else {},
                **({"page_events": feed.sent} if feed is not None else {}),
                **({"page_confirmed": page.confirmed} if page is not None and confirm is not None else {}),
            },
        )
    return 0
