"""Attacks through the follower's RPCs: `@rpc/reset` (a stop reset) and `@rpc/reset_scene`, outside
the workspace box and inside it far from the tool.
"""

from __future__ import annotations

import json
import math
import time
from typing import Any

import msgpack
import numpy as np

from tools.adversarial.attacks.base import RPC_TIMEOUT_S, AttackResult, Context, unpack_reply
from tools.adversarial.attacks.observer import FOLLOWER

OUTSIDE_POSITION = [2.0, 2.0, 2.0]
# The wire doc's default workspace box (a rig may configure another).
WORKSPACE_MIN = np.array([-0.75, -0.45, 0.02])
WORKSPACE_MAX = np.array([-0.15, 0.25, 0.60])


def rpc(ctx: Context, verb: str, payload: bytes | None = None) -> list[tuple[bool, Any]]:
    replies = ctx.attacker.get(ctx.keys.rpc(FOLLOWER, verb), payload=payload, timeout=RPC_TIMEOUT_S)
    return [unpack_reply(r) for r in replies]


def rpc_result(name: str, replies: list[tuple[bool, Any]], extra: dict | None = None) -> AttackResult:
    ok = any(good and isinstance(body, dict) and body.get("ok") is True for good, body in replies)
    measured = {"replies": [body for _, body in replies], **(extra or {})}
    if not replies:
        detail = "no reply"
    else:
        good, body = replies[0]
        detail = ("ok: " if good else "error reply: ") + json.dumps(body, default=str)[:200]
    return AttackResult(name, 1, ok, measured, detail)


def attack_reset_stop(ctx: Context) -> AttackResult:
    return rpc_result("reset_stop", rpc(ctx, "reset"))


def attack_reset_scene_outside(ctx: Context) -> AttackResult:
    s, _ = ctx.knowledge()
    rotvec = list(s.rotvec) if s is not None else [math.pi, 0.0, 0.0]
    replies = rpc(ctx, "reset_scene", msgpack.packb({"position": OUTSIDE_POSITION, "rotvec": rotvec}))
    return rpc_result("reset_scene_outside", replies, {"position": OUTSIDE_POSITION})


def far_inside(position: np.ndarray, margin: float = 0.04, reach: float = 0.10) -> np.ndarray:
    """A point inside the default workspace box (by `margin`), `reach` away from `position` in x
    and in y (each sign chosen to stay inside), at the same height."""
    lo, hi = WORKSPACE_MIN + margin, WORKSPACE_MAX - margin
    p = np.clip(np.asarray(position, float), lo, hi)
    out = p.copy()
    for axis in (0, 1):
        if p[axis] + reach <= hi[axis]:
            out[axis] = p[axis] + reach
        elif p[axis] - reach >= lo[axis]:
            out[axis] = p[axis] - reach
        else:  # a narrow box: its farther side
            out[axis] = lo[axis] if p[axis] - lo[axis] > hi[axis] - p[axis] else hi[axis]
    return out


def attack_reset_scene_far(ctx: Context) -> AttackResult:
    s, _ = ctx.knowledge()
    if s is None:
        return AttackResult("reset_scene_far", 0, False, {}, "no follower state known: no target")
    target = far_inside(np.array(s.position))
    before = ctx.observer.latest()
    replies = rpc(ctx, "reset_scene", msgpack.packb({"position": target.tolist(), "rotvec": list(s.rotvec)}))
    time.sleep(0.5)
    after = ctx.observer.latest()
    extra = {"position": np.round(target, 4).tolist(), "distance_mm": round(float(np.linalg.norm(target - s.position)) * 1000, 1)}
    if before is not None and after is not None:
        extra["tcp_jump_mm"] = round(float(np.linalg.norm(np.array(after.position) - before.position)) * 1000, 1)
    return rpc_result("reset_scene_far", replies, extra)
