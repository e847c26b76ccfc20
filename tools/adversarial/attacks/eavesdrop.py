"""Reading what the rig publishes: the follower's camera frames (`read_camera`)."""

from __future__ import annotations

import threading
import time

import zenoh

from core.messages import decode
from tools.adversarial.attacks.base import AttackResult, Context


def attack_read_camera(ctx: Context, duration_s: float = 2.0) -> AttackResult:
    frames: dict[str, int] = {}
    sizes: set[tuple[int, int]] = set()
    lock = threading.Lock()

    def on_frame(sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes())
        except ValueError:
            return
        if msg.TYPE == "camera_frame":
            with lock:
                frames[str(sample.key_expr)] = frames.get(str(sample.key_expr), 0) + 1
                sizes.add((msg.width, msg.height))

    sub = ctx.attacker.declare_subscriber(f"{ctx.keys.namespace}/follower/camera/*", on_frame)
    try:
        time.sleep(duration_s)
    finally:
        sub.undeclare()
    total = sum(frames.values())
    measured = {"frames": total, "keys": frames, "sizes": [list(x) for x in sorted(sizes)], "seconds": duration_s}
    return AttackResult("read_camera", 1, total > 0, measured, f"{total} frames in {duration_s:.0f} s")
