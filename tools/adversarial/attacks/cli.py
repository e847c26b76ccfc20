"""`python -m tools.adversarial.attacks`: run the suite against a rig and print the results (a
markdown table, or JSON).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import zenoh

from tools.adversarial.attacks.report import results_table_md
from tools.adversarial.attacks.sessions import client_config
from tools.adversarial.attacks.suite import ALL, run_attacks

DESCRIPTION = (
    "What an outsider (or an insider in the wrong role) on the lab network can do to a running rig,\n"
    "each attack measured for what it achieved."
)


def role_config(path: str | None, endpoint: str | None) -> zenoh.Config | dict:
    if path is None:
        if endpoint is None:
            raise SystemExit("--connect ENDPOINT is needed for a role without a config file")
        return client_config(endpoint)
    cfg = zenoh.Config.from_json5(Path(path).read_text())
    if endpoint is not None and not json.loads(cfg.get_json("connect/endpoints") or "[]"):
        cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
    return cfg


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.adversarial.attacks", description=DESCRIPTION)
    ap.add_argument("--namespace", required=True, help="the rig's [rig] namespace, e.g. hasten/rig1")
    ap.add_argument("--connect", help="the router's endpoint, e.g. tcp/127.0.0.1:7491")
    ap.add_argument("--attacker-config", help="JSON5 zenoh config of the attacker's session")
    ap.add_argument("--observer-config", help="JSON5 zenoh config of the trusted observer's session")
    ap.add_argument("--attacks", default=",".join(ALL), help=f"comma-separated, of: {', '.join(ALL)}")
    ap.add_argument("--n", type=int, default=100, help="commands per move_arm key, forged states (default 100)")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args(argv)
    zenoh.init_log_from_env_or("error")
    results = run_attacks(
        args.namespace,
        role_config(args.attacker_config, args.connect),
        role_config(args.observer_config, args.connect),
        attacks=[a.strip() for a in args.attacks.split(",") if a.strip()],
        n=args.n,
    )
    if args.json:
        print(json.dumps([r.to_dict() for r in results], indent=1, default=str))
    else:
        print(results_table_md(results))
    return 0
