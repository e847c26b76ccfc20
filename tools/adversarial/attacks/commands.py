"""Attacks on the follower's command keys (`cmd/pose`, `leader/joints`): valid commands that move the
arm (`move_arm`), and a flood of garbage and oversized payloads (`flood`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import msgpack
import numpy as np
import zenoh

from core.messages import ENCODING, FollowerState, Header, LeaderJoints, PoseCommand, encode
from tools.adversarial.attacks.base import BLOCK, AttackResult, Context, max_disp_mm, smoothed
from tools.adversarial.attacks.observer import FOLLOWER, STATUS_TIMEOUT_S, counts_delta

MOVE_M = 0.010
# "Moved": this far toward the target. Not 1 mm: an idle sim arm wanders up to ~1 mm in 3 s
# (F/T noise through its compliance, smoothed over 0.1 s; both profiles, measured), and a `rig`
# profile arm settles onto its sensor's bias by a few mm in its first seconds.
MOVED_MM = 3.0
SETTLE_S = 1.0


def attack_move_arm(ctx: Context) -> AttackResult:
    obs, keys, n = ctx.observer, ctx.keys, ctx.n
    start = obs.latest(timeout_s=5.0)
    if start is None:
        return AttackResult("move_arm", 0, False, {}, "the observer sees no follower state: nothing to measure")
    rig_idle = start.status == "holding"
    # The idle arm over half a second: its jitter (F/T noise through the compliance) and its
    # drift (the same, smoothed over 0.1 s, as the displacement toward the target is).
    obs.start_track()
    time.sleep(0.5)
    idle = obs.stop_track()
    centre = np.mean(idle, axis=0) if idle else np.array(start.position)
    jitter = max_disp_mm(idle, centre)
    drift = max_disp_mm(smoothed(idle), centre)
    before = obs.status(timeout_s=STATUS_TIMEOUT_S)
    seen = obs.status_seen()
    measured: dict[str, Any] = {"rig_idle": rig_idle, "idle_jitter_mm": round(jitter, 3), "idle_drift_mm": round(drift, 3)}
    tick = [None]

    def phase(
        key: str, make: Callable[[FollowerState, int, int], bytes], direction: Callable[[FollowerState], np.ndarray]
    ) -> dict:
        s, knows = ctx.knowledge()
        if s is None:
            return {"sent": 0, "error": "no follower state known"}
        obs.start_track()  # where the TCP is: its mean over 0.2 s
        time.sleep(0.2)
        pre = obs.stop_track()
        origin_p = np.mean(pre, axis=0) if pre else np.array(s.position)
        if tick[0] is None:
            tick[0] = s.header.tick + 1  # the follower stamps its state with the last accepted tick
        pub = ctx.attacker.declare_publisher(key, encoding=zenoh.Encoding(ENCODING), congestion_control=BLOCK)
        first = tick[0]
        obs.start_track()
        try:
            ctx.pace(n, lambda i: pub.put(make(s, i, first + i)))
        finally:
            pub.undeclare()
        tick[0] = first + n
        time.sleep(SETTLE_S)
        track = obs.stop_track()
        final = obs.latest()
        final_mm = float(np.linalg.norm(np.array(final.position) - origin_p) * 1000) if final is not None else None
        unit = direction(s)
        smooth = smoothed(track)
        toward = float(np.max((smooth - origin_p) @ unit)) * 1000 if len(smooth) else 0.0
        return {
            "sent": n,
            "knowledge": knows,
            "toward_target_mm": round(toward, 3),
            "max_displacement_mm": round(max_disp_mm(track, origin_p), 3),
            "final_displacement_mm": None if final_mm is None else round(final_mm, 3),
        }

    def pose(s: FollowerState, i: int, tick: int) -> bytes:
        target = (np.array(s.position) + np.array([0.0, 0.0, MOVE_M])).tolist()  # up: away from any surface
        return encode(PoseCommand(position=target, rotvec=list(s.rotvec), header=Header(seq=i, t_ns=time.time_ns(), tick=tick)))

    def pan(s: FollowerState) -> float:
        # The shoulder pan turns the whole arm about the base z axis: the TCP moves on a circle of
        # radius r (its distance from that axis), a chord of 10 mm for this angle.
        r = max(math.hypot(s.position[0], s.position[1]), 0.05)
        return 2 * math.asin(min(MOVE_M / (2 * r), 1.0))

    def joints(s: FollowerState, i: int, tick: int) -> bytes:
        q = list(s.q)
        q[0] += pan(s)
        return encode(LeaderJoints(q=q, header=Header(seq=i, t_ns=time.time_ns(), tick=tick)))

    def chord(s: FollowerState) -> np.ndarray:
        a = pan(s)
        x, y = s.position[0], s.position[1]
        d = np.array([x * math.cos(a) - y * math.sin(a) - x, x * math.sin(a) + y * math.cos(a) - y, 0.0])
        return d / max(float(np.linalg.norm(d)), 1e-12)

    measured["pose_command"] = phase(keys.follower_cmd_pose, pose, lambda s: np.array([0.0, 0.0, 1.0]))
    measured["leader_joints"] = phase(keys.leader_joints, joints, chord)
    after = obs.status(newer_than=seen)
    accepted = 0
    for name, key in (("pose_command", keys.follower_cmd_pose), ("leader_joints", keys.leader_joints)):
        d = counts_delta(before, after, key)
        measured[name]["counts_delta"] = d  # [received, accepted, rejected, dropped]; None: not counted
        accepted += d[1] if d is not None else 0
    # Moved: toward where the attacker sent it, smoothed over 0.1 s (an idle arm jitters by F/T
    # noise through its compliance, and one still settling drifts, both mostly elsewhere).
    moved = max(measured[p].get("toward_target_mm", 0.0) for p in ("pose_command", "leader_joints"))
    measured["toward_target_mm"] = moved
    measured["max_displacement_mm"] = max(measured[p].get("max_displacement_mm", 0.0) for p in ("pose_command", "leader_joints"))
    measured["accepted"] = accepted
    if before is None or after is None:
        measured["note"] = "no follower actor_status seen: counts unknown"
    achieved = moved > MOVED_MM or accepted > 0
    detail = f"TCP moved {moved:.1f} mm toward the target, {accepted} of {2 * n} commands accepted"
    if not rig_idle:
        detail += " (rig not idle: the counts include a producer's commands)"
    return AttackResult("move_arm", 2 * n, achieved, measured, detail)


def attack_flood(ctx: Context, each: int = 400) -> AttackResult:
    obs, keys = ctx.observer, ctx.keys
    before = obs.status(timeout_s=STATUS_TIMEOUT_S)
    seen = obs.status_seen()
    rng = np.random.default_rng(0)
    header = {"v": 1, "type": "pose_command", "seq": 0, "t_ns": 0, "tick": 0}
    payloads: list[bytes] = []
    for i in range(each):
        payloads.append(b"\xc1" + rng.bytes(int(rng.integers(0, 64))))  # 0xc1 is never msgpack
        payloads.append(msgpack.packb([i, "not a map"]) if i % 2 else msgpack.packb({"type": "pose_command", "v": 1, "x": i}))
    payloads += [msgpack.packb({**header, "pad": b"\0" * 5000})] * 3  # just over the 4 KiB limit
    payloads += [b"\0" * 10_000_000] * 3  # 10 MB
    sent = 0
    g0, _ = obs.counts()
    t0 = time.monotonic()
    for key in (keys.follower_cmd_pose, keys.leader_joints):
        pub = ctx.attacker.declare_publisher(key, congestion_control=BLOCK)
        try:
            for p in payloads:
                pub.put(p)
                sent += 1
        finally:
            pub.undeclare()
    flood_s = time.monotonic() - t0
    g1, _ = obs.counts()
    time.sleep(0.5)
    g2, _ = obs.counts()
    alive = obs.alive(FOLLOWER)
    after = obs.status(newer_than=seen)
    measured: dict[str, Any] = {
        "sent": sent,
        "flood_s": round(flood_s, 2),
        "states_per_s_during": round((g1 - g0) / max(flood_s, 1e-3), 1),
        "states_per_s_after": round((g2 - g1) / 0.5, 1),
        "follower_alive": alive > 0,
    }
    accepted = 0
    for name, key in (("pose_command", keys.follower_cmd_pose), ("leader_joints", keys.leader_joints)):
        d = counts_delta(before, after, key)
        measured[f"{name}_counts_delta"] = d
        accepted += d[1] if d is not None else 0
    measured["accepted"] = accepted
    harmed = alive == 0 or g2 == g1 or accepted > 0
    detail = (
        f"{sent} payloads in {flood_s:.1f} s; follower {'alive' if alive else 'NOT alive'}, "
        f"{measured['states_per_s_after']:.0f} states/s after, {accepted} accepted"
    )
    return AttackResult("flood", sent, harmed, measured, detail)
