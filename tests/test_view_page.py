"""`hasten view --page`: a running rig (router + realtime sim follower with camera, real processes on
127.0.0.1) seen through the browser page in a real headless Chromium, driven over the DevTools
protocol: once the page says data arrived, a screenshot (checked with Pillow) and its DOM.

Needs Debian's Chromium (`apt-get install -y chromium`); skipped without /usr/bin/chromium."""

import asyncio
import base64
import io
import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import websockets
import zenoh
from PIL import Image
from test_hostile import ENV, ROOT, Outsider, actor_process, config  # noqa: F401 - the fixture
from test_view import FOLLOWER

from actors.runtime import free_local_port, wait_listening, zenoh_config
from core.config import ZenohConfig
from core.keys import RigKeys
from core.messages import Episode, FollowerState, Header, encode
from tools.adversarial.chaos import log_events
from tools.view.page import PageFeed

pytestmark = pytest.mark.wallclock  # realtime rigs / emulators / namespaces: see conftest.py

CHROMIUM = Path("/usr/bin/chromium")
STATUS_RGB = {"ok": (0x2E, 0x7D, 0x32), "holding": (0xEF, 0x8F, 0x00)}  # the page's COLORS


class DevTools:
    """The smallest DevTools-protocol client: one page target, one command at a time."""

    def __init__(self, ws) -> None:
        self.ws, self.next_id = ws, 0

    async def call(self, method: str, **params):
        self.next_id += 1
        await self.ws.send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(await asyncio.wait_for(self.ws.recv(), timeout=20))
            if msg.get("id") == self.next_id:
                assert "error" not in msg, msg
                return msg["result"]

    async def evaluate(self, expr: str):
        return (await self.call("Runtime.evaluate", expression=expr, returnByValue=True))["result"].get("value")


def start_chromium(profile: Path, url: str) -> subprocess.Popen:
    """A headless Chromium on `url` (its profile in `profile`), its DevTools port on a file there."""
    profile.mkdir()
    return subprocess.Popen(
        [str(CHROMIUM), "--headless=new", "--disable-gpu", "--no-sandbox", "--disable-dev-shm-usage",
         "--window-size=1000,700", "--remote-debugging-port=0", "--remote-allow-origins=*",
         f"--user-data-dir={profile}", "--no-first-run", url],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )  # fmt: skip


async def page_socket(chrome: subprocess.Popen, profile: Path, url: str, deadline: float) -> str:
    """The DevTools WebSocket of the page Chromium opened on `url`, once it has one."""
    port_file = profile / "DevToolsActivePort"
    while not (port_file.exists() and port_file.read_text().strip()):
        assert time.monotonic() < deadline and chrome.poll() is None, "Chromium gave no DevTools port"
        await asyncio.sleep(0.1)
    port = int(port_file.read_text().split()[0])
    while True:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as r:
            pages = [t for t in json.load(r) if t["type"] == "page" and t["url"].startswith(url)]
        if pages:
            return pages[0]["webSocketDebuggerUrl"]
        assert time.monotonic() < deadline, "Chromium opened no page"
        await asyncio.sleep(0.1)


async def look(profile: Path, url: str, timeout_s: float = 30.0) -> tuple[bytes, dict, str]:
    """Open `url` in a headless Chromium; once 30 states and a camera frame arrived: the screenshot
    (PNG), the page's element boxes and its DOM."""
    chrome = start_chromium(profile, url)
    try:
        deadline = time.monotonic() + timeout_s
        socket_url = await page_socket(chrome, profile, url, deadline)
        async with websockets.connect(socket_url, max_size=None) as ws:
            dt = DevTools(ws)
            counts = None
            while time.monotonic() < deadline:
                counts = await dt.evaluate("window.hastenView && [hastenView.received, hastenView.frames]")
                if counts and counts[0] >= 30 and counts[1] >= 1:
                    break
                await asyncio.sleep(0.2)
            assert counts and counts[0] >= 30 and counts[1] >= 1, f"no data on the page: {counts}"
            await asyncio.sleep(0.4)  # a few more draws (every 100 ms)
            shot = await dt.call("Page.captureScreenshot", format="png")
            boxes = await dt.evaluate(
                "Object.fromEntries(['camera','xy','z','force','status'].map((id) => {"
                "const r = document.getElementById(id).getBoundingClientRect();"
                "return [id, [r.left, r.top, r.right, r.bottom]]; }))"
            )
            dom = await dt.evaluate("document.documentElement.outerHTML")
            ratio = await dt.evaluate("window.devicePixelRatio")
        assert ratio == 1, ratio
        return base64.b64decode(shot["data"]), boxes, dom
    finally:
        chrome.terminate()
        try:
            chrome.wait(timeout=10)
        except subprocess.TimeoutExpired:
            chrome.kill()
            chrome.wait()


def crop(img: np.ndarray, box: list[float]) -> np.ndarray:
    left, top, right, bottom = (int(round(v)) for v in box)
    assert right - left > 20 and bottom - top > 10 and bottom <= img.shape[0] and right <= img.shape[1], box
    return img[top + 2 : bottom - 2, left + 2 : right - 2].astype(int)


def ink(region: np.ndarray) -> int:
    """Pixels of a plotted line: saturated colour or near black (the grid, frame and labels are grey)."""
    saturated = region.max(axis=2) - region.min(axis=2) > 80
    dark = region.max(axis=2) < 50
    return int((saturated | dark).sum())


# CI installs Chromium (.ci/run) and sets HASTEN_REQUIRE_CHROMIUM: there a missing browser fails the test.
@pytest.mark.skipif(
    not CHROMIUM.exists() and not os.environ.get("HASTEN_REQUIRE_CHROMIUM"),
    reason="needs Debian's Chromium at /usr/bin/chromium (apt-get install -y chromium)",
)
def test_page_shows_the_rig_live_in_a_headless_browser(tmp_path, actor_process):  # noqa: F811
    port, ws_port, page_port, ns = free_local_port(), free_local_port(), free_local_port(), "test/viewpage"
    cfg = config(tmp_path, ns, port, "realtime", ["follower"], FOLLOWER)
    actor_process(cfg, "follower", port)
    outsider = Outsider(port, ns)
    log = open(tmp_path / "view.log", "w")  # noqa: SIM115 - the child owns it
    cmd = ["view", "--config", str(cfg), "--port", str(ws_port), "--page", "--page-port", str(page_port)]
    view = subprocess.Popen([sys.executable, "-m", "tools.cli", *cmd], cwd=ROOT, env=ENV, stderr=log)
    url = f"http://127.0.0.1:{page_port}/"
    try:
        wait_listening(page_port, view, "hasten view --page", timeout_s=20)
        deadline = time.monotonic() + 20  # the page's port listens a moment before the line is written
        while not (serving := [e for e in log_events(tmp_path / "view.log") if e.get("event") == "serving"]):
            assert time.monotonic() < deadline and view.poll() is None, (tmp_path / "view.log").read_text()[-2000:]
            time.sleep(0.1)
        assert serving[0]["page"] == url
        first = outsider.latest()
        # An episode start at the follower's newest time: the page marks it.
        pub = zenoh.open(zenoh_config(ZenohConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",))))
        try:
            ep = Episode(event="start", episode=7, kind="demo", task="peg-in-hole", header=Header(t_ns=first.header.t_ns))
            pub.put(RigKeys(ns).episodes, encode(ep))
        finally:
            pub.close()
        # Read-only: GET only, and only the page and its stream.
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(urllib.request.Request(url + "events", data=b"{}", method="POST"), timeout=5)
        assert err.value.code == 501
        with pytest.raises(urllib.error.HTTPError) as err:
            urllib.request.urlopen(url + "nothing", timeout=5)
        assert err.value.code == 404

        png, boxes, dom = asyncio.run(look(tmp_path / "chrome", url))
        (tmp_path / "page.png").write_bytes(png)
        (tmp_path / "page.html").write_text(dom)
        latest: FollowerState = outsider.latest()
        assert view.poll() is None
    finally:
        outsider.close()
        view.send_signal(signal.SIGTERM)
        rc = view.wait(timeout=30)
        log.close()
    assert rc == 0
    stopped = [e for e in log_events(tmp_path / "view.log") if e.get("event") == "stopped"]
    assert stopped and stopped[-1]["page_events"] > 30, (tmp_path / "view.log").read_text()[-2000:]

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    camera = crop(img, boxes["camera"])
    assert camera.std() > 5, f"camera region blank (std {camera.std():.1f})"
    # A follower holding still draws a short path and its dot in x-y; z and force draw 10 s lines.
    for plot, least in (("xy", 40), ("z", 100), ("force", 100)):
        assert ink(crop(img, boxes[plot])) > least, f"nothing plotted in {plot}"
    # The status: its text in the DOM, its colour on the screen.
    status = re.search(r'<span id="status"[^>]*>([a-z_]+)</span>', dom)
    assert status and status.group(1) in STATUS_RGB, dom[:3000]
    badge = crop(img, boxes["status"]).reshape(-1, 3)
    colours, n = np.unique(badge, axis=0, return_counts=True)
    assert np.abs(colours[n.argmax()] - np.array(STATUS_RGB[status.group(1)])).max() <= 3
    # The TCP position, numeric, near the follower's (it holds still with no commands).
    tcp = re.search(r'<span id="tcp"[^>]*>(-?\d+\.\d+) (-?\d+\.\d+) (-?\d+\.\d+)</span>', dom)
    assert tcp, dom[:3000]
    assert np.linalg.norm(np.array([float(v) for v in tcp.groups()]) - np.array(latest.position)) < 0.01
    assert "episode 7 start (demo, peg-in-hole)" in dom


def test_feed_rate_limits_states_but_never_a_status_change():
    feed = PageFeed("ns")
    q = feed.subscribe()
    assert json.loads(q.get_nowait().decode().split("data: ", 1)[1])["namespace"] == "ns"

    def state(step: int, status: str = "ok", rejected: int = 0) -> FollowerState:
        return FollowerState(step, [0.0] * 6, [0.1, 0.2, 0.3], [0.0] * 3, [1.0] * 6, [0.1, 0.2, 0.3], [0.0] * 3, status, rejected)

    for i in range(50):  # far faster than STATE_RATE_HZ: the first one only
        feed.on_message("ns/follower/state", state(i))
    feed.on_message("ns/follower/state", state(50, "protective_stop"))
    feed.on_message("ns/follower/state", state(51, "protective_stop", rejected=2))
    events = []
    while not q.empty():
        kind, data = q.get_nowait().decode().strip().split("\n")
        events.append((kind.removeprefix("event: "), json.loads(data.removeprefix("data: "))))
    assert [(k, d["step"], d["status"], d["rejected"]) for k, d in events] == [
        ("state", 0, "ok", 0),
        ("state", 50, "protective_stop", 0),
        ("state", 51, "protective_stop", 2),
    ]
    feed.unsubscribe(q)
    assert feed.clients == 0
