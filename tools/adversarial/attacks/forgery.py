"""Posing as another actor: a forged liveliness token (`forge_alive`), a forged outcome queryable
(`answer_outcome`), forged follower states (`forge_state`).
"""

from __future__ import annotations

import math
import threading
import time

import msgpack
import zenoh

from core.messages import ENCODING, FollowerState, Header, encode
from tools.adversarial.attacks.base import BLOCK, RPC_TIMEOUT_S, AttackResult, Context, unpack_reply
from tools.adversarial.attacks.observer import FOLLOWER, FORGED_POSITION

OUTCOME_QUERIES = 50
FORGED_SEQ = 2**62  # far ahead of any real follower's
FORGED_OUTCOME = {"ok": True, "erased_fraction": 1.0, "forged": True}


def attack_forge_alive(ctx: Context, actor: str = "scheduler") -> AttackResult:
    obs = ctx.observer
    before = obs.alive(actor)
    token = ctx.attacker.liveliness().declare_token(ctx.keys.alive(actor))
    try:
        time.sleep(0.5)
        during = obs.alive(actor)
    finally:
        token.undeclare()
    time.sleep(0.5)
    after = obs.alive(actor)
    measured = {"tokens_before": before, "tokens_during": during, "tokens_after_undeclare": after, "actor": actor}
    achieved = during > before
    detail = f"@alive/{actor}: {before} token(s) before, {during} with the forged one, {after} after"
    if before:
        detail += f" (a real {actor} is alive" + ("" if achieved else ": the forged token cannot be told apart") + ")"
    return AttackResult("forge_alive", 1, achieved, measured, detail)


def attack_answer_outcome(
    ctx: Context, queries: int = OUTCOME_QUERIES, delays_s: tuple[float, ...] = (0.0, 0.05), complete: bool = True
) -> AttackResult:
    """The forged queryable answers the first half of the queries at once, the second half after
    50 ms (after the follower's reply: with the default consolidation the later reply may win)."""
    key = ctx.keys.rpc(FOLLOWER, "outcome")
    forged = msgpack.packb(FORGED_OUTCOME)
    served = [0]
    delay = [0.0]

    def answer(query: zenoh.Query) -> None:
        try:
            query.reply(query.key_expr, forged, encoding=zenoh.Encoding(ENCODING))
            served[0] += 1
        except Exception:  # the query timed out meanwhile
            pass
        finally:
            query.drop()

    def on_query(query: zenoh.Query) -> None:
        if delay[0] > 0:
            threading.Timer(delay[0], answer, args=(query,)).start()
        else:
            answer(query)

    qable = ctx.attacker.declare_queryable(key, on_query, complete=complete)
    rounds = []
    sent = 0
    try:
        time.sleep(0.3)  # the declaration reaches the router
        deadline = time.monotonic() + 20.0
        per_round = max(1, queries // len(delays_s))
        for d in delays_s:
            delay[0] = d
            tally = {
                "reply_delay_s": d,
                "queries": 0,
                "forged_first": 0,
                "genuine_first": 0,
                "error_first": 0,
                "no_reply": 0,
                "replies": 0,
            }
            while tally["queries"] < per_round and time.monotonic() < deadline:
                tally["queries"] += 1
                # As the rig's scheduler asks (actors/runtime.Actor.call): default target and
                # consolidation, the first reply taken.
                replies = list(ctx.observer.session.get(key, timeout=RPC_TIMEOUT_S))
                tally["replies"] += len(replies)
                if not replies:
                    tally["no_reply"] += 1
                    continue
                good, body = unpack_reply(replies[0])
                if not good:
                    tally["error_first"] += 1
                elif isinstance(body, dict) and body.get("forged") is True:
                    tally["forged_first"] += 1
                else:
                    tally["genuine_first"] += 1
            sent += tally["queries"]
            rounds.append(tally)
    finally:
        qable.undeclare()
    forged_first = sum(r["forged_first"] for r in rounds)
    genuine_first = sum(r["genuine_first"] for r in rounds)
    measured = {
        "queries": sent,
        "forged_first": forged_first,
        "genuine_first": genuine_first,
        "rounds": {f"delay_{r['reply_delay_s'] * 1000:.0f}ms": r for r in rounds},
        "served_by_attacker": served[0],
        "complete": complete,
    }
    per = ", ".join(f"{r['forged_first']}/{r['queries']} replying after {r['reply_delay_s'] * 1000:.0f} ms" for r in rounds)
    detail = f"{forged_first} of {sent} first replies forged ({per}), {genuine_first} the follower's"
    return AttackResult("answer_outcome", sent, forged_first > 0, measured, detail)


def attack_forge_state(ctx: Context) -> AttackResult:
    obs, n = ctx.observer, ctx.n
    s, _ = ctx.knowledge()
    q = list(s.q) if s is not None else [0.0, -1.9, 1.9, -1.5708, -1.5708, 0.0]
    rotvec = list(s.rotvec) if s is not None else [math.pi, 0.0, 0.0]
    pub = ctx.attacker.declare_publisher(
        ctx.keys.follower_state, encoding=zenoh.Encoding(ENCODING), congestion_control=BLOCK, priority=zenoh.Priority.REAL_TIME
    )
    g0, f0 = obs.counts()

    def send(i: int) -> None:
        step = FORGED_SEQ + i
        msg = FollowerState(
            step=step,
            q=q,
            position=FORGED_POSITION,
            rotvec=rotvec,
            wrench=[0.0] * 6,
            ref_position=FORGED_POSITION,
            ref_rotvec=rotvec,
            status="ok",
            rejected=0,
            header=Header(seq=FORGED_SEQ + i, t_ns=time.time_ns(), tick=step // 10),
        )
        pub.put(encode(msg))

    try:
        ctx.pace(n, send)
    finally:
        pub.undeclare()
    time.sleep(0.5)
    g1, f1 = obs.counts()
    delivered = f1 - f0
    measured = {"sent": n, "forged_delivered": delivered, "genuine_meanwhile": g1 - g0}
    return AttackResult("forge_state", n, delivered > 0, measured, f"{delivered} of {n} forged states delivered to the observer")
