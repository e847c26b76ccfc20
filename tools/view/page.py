"""The browser page of `hasten view --page`: a live view of a running rig for people without Foxglove.

`hasten view --config CFG --page [--page-port 8080]` serves, next to the Foxglove WebSocket server,
a small self-contained page (tools/view/page.html: inline JS drawing on <canvas>es, nothing loaded
from elsewhere) at `http://<bind>:<page-port>/`. It shows, live: the camera image, the TCP path
against the reference (top view x-y and z over the last 10 s), the force (|F| and its components
over the last 10 s), the follower status in colour, its rejected count, and episode markers.

How the data gets there: `PageFeed` is handed every message the view has already decoded and
validated (tools/view/live.py, the same bytes-are-hostile checks as the Foxglove channels) and turns it
into small JSON events, pushed to each open page as server-sent events on `GET /events`:

- `state`: the newest follower state at most `STATE_RATE_HZ` (20) times a second, plus every status
  change and every rise of the rejected count (so a protective stop is never rate-limited away):
  `{t, step, p: [x, y, z], r: [x, y, z] (the reference), f: [fx, fy, fz], status, rejected}`;
- `camera`: at most `CAMERA_RATE_HZ` (4) frames a second per camera, as a JPEG data URL;
- `episode`: every episode start/end/abort: `{t, event, episode, kind, task}`;
- `actors`: each actor's input accounting as it comes (about once a second per actor).

A page that connects first gets the last of each (a `hello` with the newest state, camera frame and
episodes), then the stream. Each page has its own bounded queue: a slow page loses its oldest events,
it never slows the view.

Read-only unless an operator is named: the HTTP server answers `GET /` (the page) and `GET /events`
(the stream) and nothing else (other paths 404, other methods 501); nothing a page sends is read past
the request line, and the feed has no way to reach Zenoh (it only receives decoded messages from the
view). With `hasten view --page --operator alice` the page also shows the operator's keys (`r` the
scene is ready, `i` / `n` inserted or not, `e` the erased fraction typed beside it) and the server
answers `POST /confirm`, which calls the waiting scheduler's `@rpc/confirm` as that operator, with
the operator's own credentials (the lab profile's ACL lets only operators call it). A POST is taken
only as JSON (a cross-site form cannot send it without the browser asking first, which this server
never allows), at most `MAX_CONFIRM_BYTES`, carrying the page's token (random per view, served in the
page), with nothing but the token and one outcome; anything else is refused with the reason.
"""

from __future__ import annotations

import base64
import contextlib
import hmac
import io
import json
import queue
import secrets
import threading
import time
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

from core.messages import ActorStatus, CameraFrame, Episode, FollowerState, FollowerSteps

DEFAULT_PAGE_PORT = 8080
STATE_RATE_HZ = 20.0
CAMERA_RATE_HZ = 4.0
QUEUE_EVENTS = 256  # per page: past this its oldest events go
KEEPALIVE_S = 5.0
PAGE_FILE = Path(__file__).with_name("page.html")
MAX_CONFIRM_BYTES = 1024
OPERATOR_PLACEHOLDER = b"/*OPERATOR*/null"  # in page.html: what the page knows of its operator


def confirm_request(body: bytes, token: str) -> dict:
    """A page's `POST /confirm` body as the scheduler's confirm request (without its operator), or
    ValueError naming what is wrong with it."""
    try:
        raw = json.loads(body)
    except ValueError:
        raise ValueError("the body is not JSON") from None
    if not isinstance(raw, dict):
        raise ValueError("the body is not a JSON object")
    if not isinstance(raw.get("token"), str) or not hmac.compare_digest(raw["token"], token):
        raise PermissionError("token: not this page's (reload the page)")
    extra = set(raw) - {"token", "erased_fraction", "inserted"}
    if extra:
        raise ValueError(f"unknown field(s): {', '.join(sorted(extra))}")
    request = {}
    if "erased_fraction" in raw:
        erased = raw["erased_fraction"]
        if isinstance(erased, bool) or not isinstance(erased, int | float) or not 0.0 <= erased <= 1.0:
            raise ValueError(f"erased_fraction: a number from 0 to 1, got {erased!r}")
        request["erased_fraction"] = float(erased)
    if "inserted" in raw:
        if not isinstance(raw["inserted"], bool):
            raise ValueError(f"inserted: true or false, got {raw['inserted']!r}")
        request["inserted"] = raw["inserted"]
    if len(request) > 1:
        raise ValueError("give one outcome: erased_fraction or inserted")
    return request


def _t(header) -> float:
    return header.t_ns / 1e9


def jpeg_data_url(frame: CameraFrame, quality: int = 80) -> str:
    from PIL import Image

    img = Image.frombytes("RGB", (frame.width, frame.height), frame.rgb)
    buf = io.BytesIO()
    img.save(buf, format="JPEG", quality=quality)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


class PageFeed:
    """Decoded rig messages in, JSON events out to every connected page. Thread-safe: `on_message`
    is called from Zenoh's callback threads, `subscribe` from the HTTP server's."""

    def __init__(self, namespace: str) -> None:
        self.namespace = namespace
        self._lock = threading.Lock()
        self._clients: list[queue.Queue] = []
        self._last_state_t = -float("inf")
        self._last_camera_t: dict[str, float] = {}
        self._status: str | None = None
        self._rejected = -1
        self._latest: dict[str, dict] = {}  # kind (state, camera:<name>) -> the newest event
        self._episodes: list[dict] = []
        self.sent = 0

    # -- in

    def on_message(self, key: str, msg: Any) -> None:
        if isinstance(msg, FollowerState | FollowerSteps):
            self._on_states(msg.states() if isinstance(msg, FollowerSteps) else [msg])
        elif isinstance(msg, CameraFrame):
            name = key.rsplit("/", 1)[-1]
            now = time.monotonic()
            with self._lock:
                if now - self._last_camera_t.get(name, -float("inf")) < 1.0 / CAMERA_RATE_HZ:
                    return
                self._last_camera_t[name] = now
            ev = {"name": name, "w": msg.width, "h": msg.height, "t": _t(msg.header), "url": jpeg_data_url(msg)}
            self._publish("camera", ev, latest=f"camera:{name}")
        elif isinstance(msg, Episode):
            ev = {"t": _t(msg.header), "event": msg.event, "episode": msg.episode, "kind": msg.kind, "task": msg.task}
            with self._lock:
                self._episodes = (self._episodes + [ev])[-20:]
            self._publish("episode", ev)
        elif isinstance(msg, ActorStatus):
            rejected = sum(v[2] for v in msg.inputs.values())
            dropped = sum(v[3] for v in msg.inputs.values())
            ev = {"actor": msg.actor, "final": msg.final, "rejected": rejected, "dropped": dropped}
            ev |= {"health": msg.health, "rate_hz": msg.rate_hz, "missed_share": msg.missed_share}
            self._publish("actors", ev, latest=f"actors:{msg.actor}")

    def _on_states(self, states: list[FollowerState]) -> None:
        now = time.monotonic()
        with self._lock:
            # A status change or a rise of the rejected count is always sent: those are what a person watches for.
            changed = [s for s in states if s.status != self._status or s.rejected > self._rejected]
            if changed:
                self._status, self._rejected = changed[-1].status, max(self._rejected, changed[-1].rejected)
            due = now - self._last_state_t >= 1.0 / STATE_RATE_HZ
            if due:
                self._last_state_t = now
        send = changed[:8] if changed else []
        if due and (not send or send[-1] is not states[-1]):
            send.append(states[-1])
        for s in send:
            ev = {
                "t": _t(s.header),
                "step": s.step,
                "p": [round(v, 5) for v in s.position],
                "r": [round(v, 5) for v in s.ref_position],
                "f": [round(v, 3) for v in s.wrench[:3]],
                "status": s.status,
                "rejected": s.rejected,
            }
            self._publish("state", ev, latest="state")

    def _publish(self, kind: str, data: dict, latest: str | None = None) -> None:
        line = f"event: {kind}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n".encode()
        with self._lock:
            if latest is not None:
                self._latest[latest] = {"kind": kind, "data": data}
            clients = list(self._clients)
            self.sent += 1
        for q in clients:
            _put_dropping_oldest(q, line)

    # -- out

    def subscribe(self) -> queue.Queue:
        q: queue.Queue = queue.Queue(maxsize=QUEUE_EVENTS)
        with self._lock:
            hello = {"namespace": self.namespace, "latest": list(self._latest.values()), "episodes": list(self._episodes)}
            self._clients.append(q)
        q.put(f"event: hello\ndata: {json.dumps(hello, separators=(',', ':'))}\n\n".encode())
        return q

    def unsubscribe(self, q: queue.Queue) -> None:
        with self._lock:
            if q in self._clients:
                self._clients.remove(q)

    @property
    def clients(self) -> int:
        with self._lock:
            return len(self._clients)


def _put_dropping_oldest(q: queue.Queue, item: bytes) -> None:
    while True:
        try:
            q.put_nowait(item)
            return
        except queue.Full:
            with contextlib.suppress(queue.Empty):
                q.get_nowait()


class PageServer:
    """`GET /` the page, `GET /events` the feed's server-sent events; with `confirm` (the operator's
    call of the scheduler's confirm RPC: a request -> ("ok", reply) | ("refused", why) | ("no_reply",
    None)) and `operator`, `POST /confirm` too; nothing else."""

    def __init__(
        self,
        feed: PageFeed,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PAGE_PORT,
        confirm: Callable[[dict], tuple[str, Any]] | None = None,
        operator: str | None = None,
    ) -> None:
        self.feed = feed
        self.confirm = confirm
        self.token = secrets.token_urlsafe(24)
        known = json.dumps({"name": operator, "token": self.token}) if confirm is not None else "null"
        self.page = PAGE_FILE.read_bytes().replace(OPERATOR_PLACEHOLDER, known.encode())
        self.confirmed = 0  # POST /confirm calls the scheduler answered
        self._stopping = threading.Event()
        server = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def log_message(self, *args) -> None:  # quiet: the view logs JSON lines on stderr
                pass

            def do_GET(self) -> None:
                path = self.path.split("?", 1)[0]
                if path in ("/", "/index.html"):
                    self._send(200, "text/html; charset=utf-8", server.page)
                elif path == "/events":
                    self._events()
                else:
                    self._send(404, "text/plain; charset=utf-8", b"not found\n")

            def do_POST(self) -> None:
                if server.confirm is None:  # read-only: no method but GET
                    self.send_error(501, "Unsupported method ('POST')")
                    return
                if self.path.split("?", 1)[0] != "/confirm":
                    self._send(404, "text/plain; charset=utf-8", b"not found\n")
                    return
                self.close_connection = True  # the body may not have been read: no reuse of this connection
                ctype = self.headers.get("Content-Type", "").split(";", 1)[0].strip().lower()
                try:
                    length = int(self.headers.get("Content-Length", ""))
                except ValueError:
                    length = -1
                if ctype != "application/json":
                    self._json(415, {"ok": False, "error": f"Content-Type must be application/json, got {ctype!r}"})
                elif not 0 < length <= MAX_CONFIRM_BYTES:
                    self._json(413, {"ok": False, "error": f"Content-Length must be 1..{MAX_CONFIRM_BYTES}"})
                else:
                    try:
                        request = confirm_request(self.rfile.read(length), server.token)
                    except PermissionError as exc:
                        self._json(403, {"ok": False, "error": str(exc)})
                        return
                    except ValueError as exc:
                        self._json(400, {"ok": False, "error": str(exc)})
                        return
                    outcome, detail = server.confirm(request)
                    if outcome == "ok":
                        server.confirmed += 1
                        self._json(200, {"ok": True, "reply": detail})
                    else:
                        why = detail if outcome == "refused" else "no reply: no scheduler waits for an operator"
                        self._json(200, {"ok": False, "error": str(why)})

            def _json(self, code: int, body: dict) -> None:
                self._send(code, "application/json", json.dumps(body).encode())

            def _send(self, code: int, ctype: str, body: bytes) -> None:
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def _events(self) -> None:
                self.send_response(200)
                self.send_header("Content-Type", "text/event-stream")
                self.send_header("Cache-Control", "no-store")
                self.send_header("Connection", "close")
                self.end_headers()
                self.close_connection = True
                q = server.feed.subscribe()
                try:
                    self.wfile.write(b"retry: 1000\n\n")
                    while not server._stopping.is_set():
                        try:
                            chunk = q.get(timeout=KEEPALIVE_S)
                        except queue.Empty:
                            chunk = b": keepalive\n\n"
                        self.wfile.write(chunk)
                        self.wfile.flush()
                except (BrokenPipeError, ConnectionResetError, OSError):
                    pass
                finally:
                    server.feed.unsubscribe(q)

        self.httpd = ThreadingHTTPServer((host, port), Handler)
        self.httpd.daemon_threads = True
        self.host = host
        self.port = self.httpd.server_address[1]
        self._thread = threading.Thread(target=self.httpd.serve_forever, name="view-page", daemon=True)

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def start(self) -> PageServer:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stopping.set()
        if self._thread.is_alive():  # shutdown() waits for serve_forever: only once it runs
            self.httpd.shutdown()
        self.httpd.server_close()
