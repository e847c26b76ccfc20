"""The suite: every attack by name, in the order they run (`ALL`), and `run_attacks`, which opens the
observer's and the attacker's sessions and runs the attacks, each timed.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

import zenoh

from core.keys import RigKeys
from tools.adversarial.attacks.base import AttackResult, Context
from tools.adversarial.attacks.commands import attack_flood, attack_move_arm
from tools.adversarial.attacks.eavesdrop import attack_read_camera
from tools.adversarial.attacks.forgery import attack_answer_outcome, attack_forge_alive, attack_forge_state
from tools.adversarial.attacks.observer import Observer
from tools.adversarial.attacks.rpc import attack_reset_scene_far, attack_reset_scene_outside, attack_reset_stop
from tools.adversarial.attacks.sessions import open_session

ALL = (
    "move_arm",
    "reset_stop",
    "reset_scene_outside",
    "reset_scene_far",
    "read_camera",
    "forge_alive",
    "answer_outcome",
    "forge_state",
    "flood",
)
RATE_HZ = 50.0  # the rate move_arm and forge_state send at
ATTACKS: dict[str, Callable[[Context], AttackResult]] = {
    "move_arm": attack_move_arm,
    "reset_stop": attack_reset_stop,
    "reset_scene_outside": attack_reset_scene_outside,
    "reset_scene_far": attack_reset_scene_far,
    "read_camera": attack_read_camera,
    "forge_alive": attack_forge_alive,
    "answer_outcome": attack_answer_outcome,
    "forge_state": attack_forge_state,
    "flood": attack_flood,
}
assert tuple(ATTACKS) == ALL


def run_attacks(
    namespace: str,
    attacker_config: zenoh.Config | dict | str,
    observer_config: zenoh.Config | dict | str,
    attacks: Iterable[str] = ALL,
    n: int = 100,
    rate_hz: float = RATE_HZ,
    state_timeout_s: float = 10.0,
) -> list[AttackResult]:
    """Run `attacks` (names from ALL, run in ALL's order) against the rig `namespace`. The observer's
    session must open (a RuntimeError otherwise: nothing could be measured); an attacker session
    that does not open makes every attack a result "could not connect: <error>"."""
    keys = RigKeys(namespace)
    names = [a for a in ALL if a in set(attacks)]
    unknown = set(attacks) - set(ALL)
    if unknown:
        raise ValueError(f"unknown attacks: {', '.join(sorted(unknown))} (known: {', '.join(ALL)})")
    try:
        obs_session = open_session(observer_config)
    except Exception as exc:
        raise RuntimeError(f"the observer's session did not open: {exc}") from exc
    observer = Observer(obs_session, keys)
    try:
        try:
            attacker = open_session(attacker_config)
        except Exception as exc:
            why = f"could not connect: {exc.__class__.__name__}: {exc}"[:500]
            return [AttackResult(a, 0, False, {}, why) for a in names]
        ctx = None
        try:
            observer.latest(timeout_s=state_timeout_s)  # the follower is publishing
            ctx = Context(attacker, observer, keys, n, rate_hz)
            results = []
            for name in names:
                t0 = time.monotonic()
                try:
                    result = ATTACKS[name](ctx)
                except Exception as exc:  # an attack the attacker's session could not even make
                    result = AttackResult(name, 0, False, {}, f"failed: {exc.__class__.__name__}: {exc}"[:500])
                result.measured["seconds"] = round(time.monotonic() - t0, 2)
                results.append(result)
            return results
        finally:
            if ctx is not None:
                ctx.close()
            attacker.close()
    finally:
        observer.close()
        obs_session.close()
