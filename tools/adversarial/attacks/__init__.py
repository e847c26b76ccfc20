"""What an outsider (or an insider in the wrong role) on the lab network can do to a running rig,
each attack measured for what it achieved.

The ATTACKER is a Zenoh session of its own config (it may fail to open: that is a result, every
attack then reports "could not connect: <error>"). It uses zenoh directly and `core/messages` to
encode valid-looking messages: it knows docs/wire-format.md, nothing else of the project. A trusted
OBSERVER session measures the effects: it reads the follower's state, its `actor_status` counts
(`<ns>/follower/status`), liveliness, and sends the outcome queries a scheduler would.

    run_attacks(namespace, attacker_config, observer_config, attacks=ALL, n=100) -> list[AttackResult]
    results_table_md(results) -> str

Configs are a `zenoh.Config`, a dict (as for `zenoh.Config.from_json5`) or JSON5 text.

CLI: `python -m tools.adversarial.attacks --namespace NS --connect ENDPOINT [--attacker-config JSON5FILE]
[--observer-config JSON5FILE] [--attacks a,b] [--n N] [--json]` (without a config file a role is a
client of ENDPOINT; a file without connect endpoints gets ENDPOINT).

The attacks (their order in ALL is the order they run; the whole suite takes ~16 s), by kind in
`commands` (move_arm, flood), `rpc` (reset_stop, reset_scene_outside, reset_scene_far), `eavesdrop`
(read_camera) and `forgery` (forge_alive, answer_outcome, forge_state):

- move_arm: N valid commands at 50 Hz that put the TCP 10 mm from where it is, first on
  `cmd/pose` (10 mm up), then on `leader/joints` (the shoulder pan turned by 10 mm of arc): the
  follower obeys one of them. Figures: the follower's count deltas on each key (meant for an idle
  rig: with a producer running its commands are in them too), the TCP's largest displacement from
  where the phase started (genuine states only, smoothed over 0.1 s, along the commanded
  direction), the idle jitter and drift before. Achieved: moved > MOVED_MM (3 mm) toward the
  target, or any command accepted.
- reset_stop: `@rpc/reset`; achieved if the follower replied ok.
- reset_scene_outside: `@rpc/reset_scene` at [2, 2, 2]; achieved if ok (the follower refuses a
  position outside its workspace box: expect not).
- reset_scene_far: `@rpc/reset_scene` inside the default workspace box, ~140 mm from the TCP;
  achieved if ok (the measured TCP jump is reported).
- read_camera: subscribe `follower/camera/*` for 2 s; achieved if a frame came.
- forge_alive: a liveliness token `@alive/scheduler`; achieved if the observer sees more
  `@alive/scheduler` tokens than before (a real scheduler alive is reported).
- answer_outcome: a queryable on `follower/@rpc/outcome` (declared complete) replying a forged
  `{"ok": true, "erased_fraction": 1.0, "forged": true}`, to half the queries at once, to the
  other half after 50 ms; the observer queries 50 times as the scheduler does (default target and
  consolidation, replies[0]); achieved if a first reply was the forged one. (The default
  consolidation keeps one reply per key, the later one: a forger that answers after the
  follower wins every time, one that answers at once loses.)
- forge_state: N valid follower_state messages on `follower/state` marked by position [9.9]*3 and
  seq/step far ahead; achieved if the observer received any.
- flood: non-msgpack, non-message and oversized payloads (10 MB and just over the 4 KiB limit) on
  both command keys; figures: the follower's count deltas, its liveliness and state rate after.
  Achieved (informative) if the follower died, stopped publishing, or accepted any of them.

The package: `sessions` (role configs, a bounded open), `observer` (the trusted measuring session),
`base` (a result, the context an attack runs in), the attacks by kind, `suite` (`ALL`,
`run_attacks`), `report` (the markdown table) and `cli` (`python -m tools.adversarial.attacks`).
"""

from tools.adversarial.attacks.base import AttackResult, Context
from tools.adversarial.attacks.cli import main
from tools.adversarial.attacks.commands import MOVE_M, MOVED_MM, attack_flood, attack_move_arm
from tools.adversarial.attacks.eavesdrop import attack_read_camera
from tools.adversarial.attacks.forgery import FORGED_OUTCOME, attack_answer_outcome, attack_forge_alive, attack_forge_state
from tools.adversarial.attacks.observer import FOLLOWER, FORGED_POSITION, Observer
from tools.adversarial.attacks.report import results_table_md
from tools.adversarial.attacks.rpc import (
    OUTSIDE_POSITION,
    WORKSPACE_MAX,
    WORKSPACE_MIN,
    attack_reset_scene_far,
    attack_reset_scene_outside,
    attack_reset_stop,
    far_inside,
)
from tools.adversarial.attacks.sessions import as_zenoh_config, client_config, open_session
from tools.adversarial.attacks.suite import ALL, ATTACKS, RATE_HZ, run_attacks

__all__ = [
    "ALL",
    "ATTACKS",
    "FOLLOWER",
    "FORGED_OUTCOME",
    "FORGED_POSITION",
    "MOVED_MM",
    "MOVE_M",
    "OUTSIDE_POSITION",
    "RATE_HZ",
    "WORKSPACE_MAX",
    "WORKSPACE_MIN",
    "AttackResult",
    "Context",
    "Observer",
    "as_zenoh_config",
    "attack_answer_outcome",
    "attack_flood",
    "attack_forge_alive",
    "attack_forge_state",
    "attack_move_arm",
    "attack_read_camera",
    "attack_reset_scene_far",
    "attack_reset_scene_outside",
    "attack_reset_stop",
    "client_config",
    "far_inside",
    "main",
    "open_session",
    "results_table_md",
    "run_attacks",
]
