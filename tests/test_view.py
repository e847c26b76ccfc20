"""`hasten view`: a running rig (router + realtime sim follower, real processes on 127.0.0.1) seen
through the Foxglove WebSocket protocol by a plain `websockets` client."""

import asyncio
import base64
import json
import signal
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
import websockets
import zenoh
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from test_hostile import ENV, ROOT, Outsider, actor_process, config  # noqa: F401 - the fixture

from actors.runtime import free_local_port, wait_listening, zenoh_config
from core.config import ZenohConfig, load_config
from tools.adversarial.chaos import log_events

pytestmark = pytest.mark.wallclock  # realtime rigs / emulators / namespaces: see conftest.py

# sim-refine's follower with a small camera at 10 Hz
FOLLOWER = {"actors.follower.camera_rate_hz": 10, "actors.follower.camera_width": 64, "actors.follower.camera_height": 48}
# The protocol's name (the spec's); the SDK's server of 0.30 answers to its own name only.
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]


def message_class(channel: dict):
    """The protobuf class of an advertised channel, from the FileDescriptorSet it carries."""
    assert channel["encoding"] == "protobuf" and channel["schemaEncoding"] == "protobuf"
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


async def first_messages(url: str, topics: list[str], timeout_s: float = 20.0) -> tuple[dict, dict]:
    """The advertised channels (by topic) and the first decoded message of each of `topics`."""
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS, max_size=None) as ws:
        channels: dict[str, dict] = {}
        got: dict[str, object] = {}
        subscribed: dict[int, str] = {}
        deadline = time.monotonic() + timeout_s
        while len(got) < len(topics) and time.monotonic() < deadline:
            frame = await asyncio.wait_for(ws.recv(), timeout=max(0.1, deadline - time.monotonic()))
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "advertise":
                    for ch in msg["channels"]:
                        channels[ch["topic"]] = ch
                    subs = []
                    for topic in topics:
                        if topic in channels and topic not in subscribed.values():
                            sid = len(subscribed) + 1
                            subscribed[sid] = topic
                            subs.append({"id": sid, "channelId": channels[topic]["id"]})
                    if subs:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            assert frame[0] == 0x01  # message data
            sid, _t = struct.unpack_from("<IQ", frame, 1)
            topic = subscribed[sid]
            if topic not in got:
                got[topic] = message_class(channels[topic]).FromString(frame[13:])
        return channels, got


def test_view_serves_the_rig_to_a_foxglove_client_and_drops_garbage(tmp_path, actor_process):  # noqa: F811
    port, ws_port, ns = free_local_port(), free_local_port(), "test/view"
    cfg = config(tmp_path, ns, port, "realtime", ["follower"], FOLLOWER)
    actor_process(cfg, "follower", port)
    outsider = Outsider(port, ns)
    log = open(tmp_path / "view.log", "w")  # noqa: SIM115 - the child owns it
    view = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "view", "--config", str(cfg), "--port", str(ws_port)],
        cwd=ROOT,
        env=ENV,
        stderr=log,
    )
    try:
        wait_listening(ws_port, view, "hasten view", timeout_s=20)
        serving = [e for e in log_events(tmp_path / "view.log") if e.get("event") == "serving"]
        assert serving and serving[0]["url"] == f"ws://127.0.0.1:{ws_port}"
        first = outsider.latest()
        tf, cam, log_topic = f"/{ns}/follower/tf", f"/{ns}/follower/camera/front", f"/{ns}/follower/log"
        # Garbage on the follower state key: counted as dropped, and the view goes on serving.
        garbage = zenoh.open(zenoh_config(ZenohConfig(mode="client", connect=(f"tcp/127.0.0.1:{port}",))))
        try:
            for payload in (b"\xc1garbage", b"\x93\x01\x02", json.dumps({"type": "follower_state"}).encode()):
                garbage.put(f"{ns}/follower/state", payload)
        finally:
            garbage.close()
        channels, got = asyncio.run(first_messages(serving[0]["url"], [tf, cam]))
        assert {tf, cam, log_topic, f"/{ns}/follower/joints", f"/{ns}/follower/wrench", f"/{ns}/episodes"} <= set(channels)
        assert channels[cam]["schemaName"] == "foxglove.RawImage" and channels[cam]["encoding"] == "protobuf"
        assert channels[tf]["schemaName"] == "foxglove.FrameTransforms"
        assert channels[log_topic]["schemaName"] == "foxglove.Log"
        tcp = next(t for t in got[tf].transforms if t.child_frame_id == "tcp")
        assert tcp.parent_frame_id == "base"
        latest = outsider.latest()
        # Near the follower's position (it holds still with no commands: a few mm at most).
        got_pos = np.array([tcp.translation.x, tcp.translation.y, tcp.translation.z])
        assert np.linalg.norm(got_pos - np.array(latest.position)) < 0.01
        assert np.linalg.norm(got_pos - np.array(first.position)) < 0.01
        image = got[cam]
        assert (image.width, image.height, image.encoding) == (64, 48, "rgb8")
        assert len(image.data) == 64 * 48 * 3
        assert view.poll() is None  # still serving after the garbage
    finally:
        outsider.close()
        view.send_signal(signal.SIGTERM)
        rc = view.wait(timeout=30)
        log.close()
    assert rc == 0
    stopped = [e for e in log_events(tmp_path / "view.log") if e.get("event") == "stopped"]
    assert stopped, (tmp_path / "view.log").read_text()[-2000:]
    received, decoded, dropped = stopped[-1]["counts"][f"{ns}/follower/state"]
    assert dropped == 3 and decoded > 0 and received == decoded + dropped
    assert stopped[-1]["published"][tf] > 0


class RecordingSession:
    """A Zenoh session that records every method the view calls on it."""

    def __init__(self, session: zenoh.Session) -> None:
        self._session, self.calls = session, []

    def __getattr__(self, name: str):
        self.calls.append(name)
        return getattr(self._session, name)


def test_view_declares_subscribers_only(tmp_path):
    """Read-only: the view declares no publisher, queryable or token, and puts nothing."""
    import foxglove

    from tools.view.live import View, viewer_identity

    port = free_local_port()
    cfg = load_config(config(tmp_path, "test/viewro", port, "realtime", ["follower"], FOLLOWER), paths=False)
    session = RecordingSession(zenoh.open(zenoh_config(ZenohConfig(mode="peer", listen=("tcp/127.0.0.1:0",)))))
    try:
        view = View(cfg, session, foxglove.Context())
        view.close()
    finally:
        session._session.close()
    assert set(session.calls) == {"declare_subscriber"}
    assert viewer_identity(cfg, None).role == "viewer"
