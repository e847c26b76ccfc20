"""Hostile input for the rig's keys: random and mutated messages, as an outsider on the lab network
would send them. Used by the fuzz tests (a few thousand) and `python -m tools.bench.fuzz` (100,000+).

`Fuzzer(seed).payload(message_type)` draws one payload meant for a key that carries
`message_type`: a valid message of that type mutated one way or several (truncated msgpack, flipped
bytes, wrong types, huge or empty arrays, NaN/inf, out-of-range values and times, bad schema
versions, unknown or missing fields, replayed or absurd sequence numbers and ticks), a valid message
of another type, random bytes, or (rarely) an oversized payload. `kind` says which.

By construction none of them is a valid command for a tick a producer will send: mutated messages
that stay valid get ticks of 2**40 and up, so the fuzz test can demand that the legitimate stream is
followed exactly as without the fuzz. (A valid message with the right tick, a replay of the
producer's own, is impersonation: the access control of a lab deployment is what stops that.)
"""

from __future__ import annotations

import math
import random

import msgpack

from core.messages import (
    KEY_CARRIES,
    MAX_INT,
    ActorStatus,
    CameraFrame,
    Episode,
    FollowerState,
    FollowerSteps,
    Header,
    LeaderFeedback,
    LeaderJoints,
    PoseCommand,
    encode,
    max_payload_bytes,
)

FAR_TICK = 2**40  # ticks no producer of a test reaches


def templates() -> dict[str, dict]:
    """A valid body per message type, as the msgpack map it travels as."""
    h = Header(seq=7, t_ns=140_000_000, tick=FAR_TICK)
    msgs = [
        LeaderJoints(q=[0.0, -1.9, 1.9, -1.57, -1.57, 0.0], header=h),
        LeaderFeedback(torque=[0.1] * 6, wrench=[0.0, 0.0, 4.0, 0.0, 0.0, 0.0], header=h),
        PoseCommand(position=[-0.45, -0.13, 0.15], rotvec=[3.14, 0.0, 0.0], header=h),
        FollowerState(
            step=FAR_TICK * 10 + 9,
            q=[0.0, -1.9, 1.9, -1.57, -1.57, 0.0],
            position=[-0.45, -0.13, 0.15],
            rotvec=[3.14, 0.0, 0.0],
            wrench=[0.0, 0.0, 4.0, 0.0, 0.0, 0.0],
            ref_position=[-0.45, -0.13, 0.15],
            ref_rotvec=[3.14, 0.0, 0.0],
            status="ok",
            rejected=0,
            header=h,
        ),
        FollowerSteps(
            first_step=FAR_TICK * 10,
            q=[[0.0, -1.9, 1.9, -1.57, -1.57, 0.0]] * 10,
            position=[[-0.45, -0.13, 0.15]] * 10,
            rotvec=[[3.14, 0.0, 0.0]] * 10,
            wrench=[[0.0, 0.0, 4.0, 0.0, 0.0, 0.0]] * 10,
            ref_position=[[-0.45, -0.13, 0.15]] * 10,
            ref_rotvec=[[3.14, 0.0, 0.0]] * 10,
            status=["ok"] * 10,
            rejected=0,
            header=h,
        ),
        CameraFrame(width=4, height=3, rgb=bytes(36), header=h),
        Episode(event="start", episode=FAR_TICK, kind="playback", task="flat-erase", speed=3, method="irlc", header=h),
        ActorStatus(actor="intruder", inputs={"k": [1, 1, 0, 0]}, header=h),
    ]
    return {m.TYPE: msgpack.unpackb(encode(m)) for m in msgs}


WEIRD_VALUES = [
    None,
    True,
    False,
    -1,
    0,
    2**63,
    2**64 - 1,
    -(2**63),
    1e30,
    -1e30,
    1e308,
    math.nan,
    math.inf,
    -math.inf,
    "",
    "x" * 10_000,
    "\x00\x1b[31m",
    b"\xff" * 16,
    [],
    [[[[[]]]]],
    {},
    {"a": {"b": {"c": 1}}},
    [math.nan] * 6,
    [1e30] * 3,
    ["a", "b", "c"],
]


class Fuzzer:
    def __init__(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.templates = templates()
        self.sent: list[bytes] = []  # a few of our own, to replay later
        self._big: dict[tuple, bytes] = {}  # huge payloads are the same every time: built once

    def payload(self, message_type: str) -> tuple[str, bytes]:
        """(kind, payload) for a key that carries `message_type`."""
        r = self.rng.random()
        if r < 0.05:
            kind, data = "random-bytes", self.rng.randbytes(self.rng.choice([0, 1, 7, 64, 500]))
        elif r < 0.10:
            kind, data = "not-a-map", msgpack.packb(self.rng.choice([[1, 2, 3], 42, "pose", None, 3.5, b"raw"]))
        elif r < 0.13:
            kind, data = "oversized", self._oversized(message_type)
        elif r < 0.20:
            carried = {c.TYPE for c in KEY_CARRIES[message_type]}  # a follower-state key also carries blocks
            other = self.rng.choice([t for t in self.templates if t not in carried])
            kind, data = "wrong-type", msgpack.packb(self.templates[other])
        elif r < 0.25 and self.sent:
            kind, data = "replayed", self.rng.choice(self.sent)
        else:
            kind, data = self._mutated(message_type)
        if len(self.sent) < 64 and self.rng.random() < 0.1:
            self.sent.append(data)
        return kind, data

    def _oversized(self, message_type: str) -> bytes:
        huge = self.rng.random() >= 0.7
        key = ("oversized", message_type, huge)
        if key not in self._big:
            body = dict(self.templates[message_type])
            limit = max_payload_bytes(message_type)
            body["pad"] = b"\0" * (max(limit * 2, 10_000_000) if huge else limit + 1)
            self._big[key] = msgpack.packb(body, use_bin_type=True)
        return self._big[key]

    def _mutated(self, message_type: str) -> tuple[str, bytes]:
        body = dict(self.templates[message_type])
        rng = self.rng
        how = rng.choice(
            ["value", "value", "length", "missing", "extra", "version", "header", "truncate", "flip", "huge-array", "tick"]
        )
        if how == "value":
            body[rng.choice(list(body))] = rng.choice(WEIRD_VALUES)
        elif how == "length":
            vectors = [k for k, v in body.items() if isinstance(v, list)]
            if vectors:
                body[rng.choice(vectors)] = [0.1] * rng.choice([0, 1, 2, 5, 7, 1000])
        elif how == "missing":
            body.pop(rng.choice(list(body)))
        elif how == "extra":
            body[rng.choice(["colour", "header", "V", "", "pad"])] = rng.choice(WEIRD_VALUES)
        elif how == "version":
            body["v"] = rng.choice([1.0, True, 2, 0, "1", None, -1, 2**64 - 1])
        elif how == "header":
            body[rng.choice(["seq", "t_ns", "tick"])] = rng.choice([-1, MAX_INT + 1, 2**64 - 1, 1e30, 1.5, "0", None])
        elif how == "tick":  # valid, far from any producer's ticks
            body["tick"] = FAR_TICK + rng.randrange(2**20)
            body["seq"] = rng.randrange(2**62)
            if "step" in body:
                body["step"] = body["tick"] * 10 + rng.randrange(10)
        elif how == "huge-array":
            vectors = [k for k, v in body.items() if isinstance(v, list)] or ["q"]
            name = rng.choice(vectors)
            key = ("huge-array", message_type, name)
            if key not in self._big:
                self._big[key] = msgpack.packb({**body, name: [0.0] * 200_000}, use_bin_type=True)
            return how, self._big[key]
        for name in ("tick", "episode"):  # whatever stays valid keeps far from any producer's numbers
            value = body.get(name)
            if type(value) is int and 0 <= value < FAR_TICK:
                body[name] = FAR_TICK + value
        data = msgpack.packb(body, use_bin_type=True)
        if how == "truncate":
            data = data[: rng.randrange(len(data))]
        elif how == "flip":
            b = bytearray(data)
            for _ in range(rng.randint(1, 4)):
                b[rng.randrange(len(b))] = rng.randrange(256)
            data = bytes(b)
        return how, data

    def rpc_payload(self) -> bytes:
        """A request body for any RPC verb: garbage, wrong maps, or out-of-range scene resets."""
        r = self.rng.random()
        if r < 0.3:
            return self.rng.randbytes(self.rng.choice([1, 5, 50]))
        if r < 0.5:
            return msgpack.packb(self.rng.choice(WEIRD_VALUES))
        body = {"position": [0.5, 0.5, 0.9], "rotvec": [0.0, 0.0, 0.0], "noise_run": 1, "tick": FAR_TICK}
        key = self.rng.choice([*body, "episode", "extra"])
        body[key] = self.rng.choice(WEIRD_VALUES)
        return msgpack.packb(body)
