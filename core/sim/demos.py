"""Scripted human-speed demonstrations of the three tasks (TCP pose references at 50 Hz).

A person teleoperating through the leader moves slowly and smoothly: each segment is a
minimum-jerk profile, the whole demonstration 15-40 s, with the eraser pressed into the surface
(reference below it, so FDCC's stiffness and the holder spring set the contact force) and the
peg pushed into the hole. Given an `Operator` (core/sim/operator.py), the same demonstrations get a
seeded person's variability: press depth, segment timing, hand jitter, path deviation, the peg's
approach and alignment, and the leader's encoder quantisation. Without one (or with
`Operator.ideal()`) they are the scripted paths, bit for bit.
"""

from __future__ import annotations

import numpy as np

from core.robot import HOME_Q, Kinematics
from core.se3 import PoseTrajectory
from core.sim.operator import Operator, quantise_through_encoders
from core.sim.scenes import HOLE_DEPTH, Scene

REF_RATE_HZ = 50.0
HOVER_M = 0.04  # eraser start height above the surface
PRESS_DEPTH_M = 0.020  # reference below the surface while wiping
PEG_HOVER_M = 0.06
# The operator pushes the peg home: the reference ends 15 mm below the 40 mm hole's bottom, so the
# seated peg presses on it with about Kc * 15 mm = 4.5 N, as a person keeps it seated.
PEG_PUSH_DEPTH_M = HOLE_DEPTH + 0.015


def min_jerk(s: np.ndarray) -> np.ndarray:
    """The minimum-jerk time law on [0, 1]: 10 s^3 - 15 s^4 + 6 s^5."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def _segment(duration_s: float) -> np.ndarray:
    n = max(int(round(duration_s * REF_RATE_HZ)), 1)
    return min_jerk(np.arange(1, n + 1) / n)


def tool_down_rotation() -> np.ndarray:
    """The TCP orientation of the home configuration: tool z pointing down."""
    rot = Kinematics().fk(HOME_Q).rotation
    return np.round(rot, 6)


def _rot_y(phi: np.ndarray) -> np.ndarray:
    c, s = np.cos(phi), np.sin(phi)
    r = np.zeros((len(phi), 3, 3))
    r[:, 0, 0], r[:, 0, 2], r[:, 1, 1], r[:, 2, 0], r[:, 2, 2] = c, s, 1.0, -s, c
    return r


def _contact_height(depth: np.ndarray, n: tuple[int, int, int, int, int], t_down: float, t_lift: float) -> np.ndarray:
    """Height above the surface (m) of hover, descent, wipe, lift, hover, pressing `depth` (m, per
    sample) below it while in contact."""
    n0, n_down, n_wipe, n_lift, n1 = n
    d_down, d_wipe, d_lift = np.split(depth[n0 : n0 + n_down + n_wipe + n_lift], [n_down, n_down + n_wipe])
    return np.concatenate(
        [
            np.full(n0, HOVER_M),
            HOVER_M + (-d_down - HOVER_M) * _segment(t_down),
            -d_wipe,
            -d_lift + (HOVER_M + d_lift) * _segment(t_lift),
            np.full(n1, HOVER_M),
        ]
    )


def erase_reference(scene: Scene, duration_s: float = 26.0, operator: Operator | None = None) -> PoseTrajectory:
    """Hover over the arc's start, press down, wipe along the arc, lift (`duration_s` s as scripted;
    an operator's segment timing varies it by up to +-segment_time_spread)."""
    op = operator if operator is not None else Operator.ideal()
    surf, arc = scene.surface, scene.arc
    # Time split of a person's demonstration: settle, descend, wipe, lift, settle.
    t_hold0, t_down, t_lift, t_hold1 = 1.5, 3.0, 2.5, 1.0
    t_wipe = duration_s - (t_hold0 + t_down + t_lift + t_hold1)
    if t_wipe < 5.0:
        raise ValueError(f"erase demo of {duration_s} s leaves {t_wipe:.1f} s to wipe; need >= 5 s")
    scale = op.time_scales(5)
    t_hold0, t_down, t_wipe, t_lift, t_hold1 = (
        t * f for t, f in zip((t_hold0, t_down, t_wipe, t_lift, t_hold1), scale, strict=True)
    )
    s_wipe = _segment(t_wipe)
    n = (int(t_hold0 * REF_RATE_HZ), len(_segment(t_down)), len(s_wipe), len(_segment(t_lift)), int(t_hold1 * REF_RATE_HZ))
    total = sum(n)
    phase = np.concatenate([np.zeros(n[0] + n[1]), s_wipe, np.ones(n[3] + n[4])])
    depth = op.press_depth_m(total, REF_RATE_HZ)
    jitter = op.hand_jitter_m(total, REF_RATE_HZ)  # (u, v, normal) on the surface: (u, v) are lengths
    height = _contact_height(depth, n, t_down, t_lift) + jitter[:, 2]
    # The hand's jitter must not press beyond the depth limits, nor lift the pad off while wiping.
    lo, hi = (d / 1000.0 for d in op.press_depth_limits_mm)
    wipe = slice(n[0] + n[1], n[0] + n[1] + n[2])
    height[wipe] = np.clip(height[wipe], -hi, -lo)
    height = np.maximum(height, -hi)
    # The person does not follow the arc exactly: a slow offset across it (along the arc's radius).
    ang = arc.start_angle + (arc.end_angle - arc.start_angle) * phase
    across = op.path_offset_m(total, REF_RATE_HZ)[:, 0]
    uv = arc.points(phase) + across[:, None] * np.stack([np.cos(ang), np.sin(ang)], -1) + jitter[:, :2]
    pts = surf.point(uv[:, 0], uv[:, 1]) + height[:, None] * surf.normal(uv[:, 0], uv[:, 1])
    down = tool_down_rotation()
    if surf.curved:
        rots = _rot_y(uv[:, 0] / surf.radius) @ down  # tool axis along the inward normal
    else:
        rots = np.repeat(down[None], len(pts), axis=0)
    return _through_leader(PoseTrajectory(pts, rots, REF_RATE_HZ), scene, op)


def peg_reference(scene: Scene, operator: Operator | None = None) -> PoseTrajectory:
    """Start beside and above the hole, align over it, insert and seat the peg, hold (16.5 s as
    scripted; an operator's start, alignment and timing vary)."""
    op = operator if operator is not None else Operator.ideal()
    c = scene.center
    start_offset, align = op.peg_offsets_m()
    start = c + np.array([0.012, -0.008, PEG_HOVER_M]) + start_offset
    above = c + np.array([align[0], align[1], 0.008])
    inserted = c + np.array([align[0], align[1], -PEG_PUSH_DEPTH_M])
    t_hold0, t_move, t_align, t_insert, t_seated = (
        t * f for t, f in zip((1.5, 5.0, 2.0, 6.0, 2.0), op.time_scales(5), strict=True)
    )
    segs = [np.repeat(start[None], int(t_hold0 * REF_RATE_HZ), 0)]
    segs.append(start + (above - start) * _segment(t_move)[:, None])
    segs.append(np.repeat(above[None], int(t_align * REF_RATE_HZ), 0))
    segs.append(above + (inserted - above) * _segment(t_insert)[:, None])
    segs.append(np.repeat(inserted[None], int(t_seated * REF_RATE_HZ), 0))
    pts = np.concatenate(segs)
    # The hand's jitter and drift, full while moving to the hole, steadied (min-jerk fade to none)
    # while the person holds the peg over it and aligns by feel: pushed in, the hole guides it.
    n_moving, n_align, n_in = len(segs[0]) + len(segs[1]), len(segs[2]), len(segs[3]) + len(segs[4])
    fade = 1.0 - min_jerk(np.arange(1, n_align + 1) / max(n_align, 1))
    envelope = np.concatenate([np.ones(n_moving), fade, np.zeros(n_in)])
    hand = op.hand_jitter_m(len(pts), REF_RATE_HZ)
    hand[:, :2] += op.path_offset_m(len(pts), REF_RATE_HZ, dims=2)
    pts = pts + envelope[:, None] * hand
    rots = np.repeat(tool_down_rotation()[None], len(pts), axis=0)
    # Over the hole and in it the person places the peg by feel, the encoders' counts included.
    by_feel = np.arange(len(pts)) >= n_moving + n_align
    return _through_leader(PoseTrajectory(pts, rots, REF_RATE_HZ), scene, op, by_feel)


def _through_leader(reference: PoseTrajectory, scene: Scene, op: Operator, by_feel: np.ndarray | None = None) -> PoseTrajectory:
    """The reference as the leader's encoders read the operator's hand (unchanged without encoders)."""
    if op.encoder_counts_per_turn <= 0:
        return reference
    return quantise_through_encoders(reference, scene.tcp_offset, op.encoder_counts_per_turn, by_feel=by_feel)[0]


def demo_reference(scene: Scene, operator: Operator | None = None) -> PoseTrajectory:
    """The demonstration reference of the scene's task: scripted, or by `operator`."""
    if scene.task == "peg-in-hole":
        return peg_reference(scene, operator)
    return erase_reference(scene, operator=operator)
