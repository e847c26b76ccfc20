"""The whole report: the config loaded, every check of this host run in order, the table or the
JSON object, and `hasten doctor`'s exit status."""

from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING, Any

from tools.lab.doctor.check import FAIL, SKIP, Check
from tools.lab.doctor.dynamixel import leader_checks
from tools.lab.doctor.identity import certificate_checks
from tools.lab.doctor.network import zenoh_checks
from tools.lab.doctor.ur import robot_checks

if TYPE_CHECKING:
    from core.config import LaunchConfig


def load(config_path: str, host: str | None) -> LaunchConfig:
    """The config, validated (files the actors read are checks here, not config errors)."""
    from core.config import ConfigError, load_config

    config = load_config(config_path, paths=False)
    if host is not None:
        if config.hosts and host not in config.hosts:
            raise ConfigError(f"{config_path}: --host {host!r} is not one of the [hosts] ({', '.join(config.hosts)})")
        hosts_run = sorted({a.common.host for a in config.actors.values()})
        if not config.hosts and host not in hosts_run and host != config.zenoh.router_host:
            raise ConfigError(f"{config_path}: no actor runs on host {host!r} (actors' hosts: {', '.join(hosts_run)})")
    return config


def run_checks(config: LaunchConfig, host: str | None) -> list[Check]:
    actors = config.actors_on(host)
    followers = [a for a in actors if a.kind == "follower" and a.params.backend == "ur_rtde"]
    leaders = [a for a in actors if a.kind == "leader" and a.params.backend == "dynamixel"]
    where = f" on host {host}" if host else ""
    checks: list[Check] = []
    for a in followers:
        checks += robot_checks(config, a)
    if not followers:
        checks.append(Check("robot_reachable", SKIP, f"no follower with backend ur_rtde{where}"))
    for a in leaders:
        checks += leader_checks(a)
    if not leaders:
        checks.append(Check("dynamixel_bus", SKIP, f"no leader with backend dynamixel{where}"))
    checks += certificate_checks(config, host)
    checks += zenoh_checks(config, host)
    return checks


def report(config_path: str, host: str | None) -> dict[str, Any]:
    """The doctor's JSON object (raises ConfigError on a bad config)."""
    config = load(config_path, host)
    checks = run_checks(config, host)
    return {
        "ok": not any(c.status == FAIL for c in checks),
        "config": str(config_path),
        "host": host,
        "checks": [c.to_json() for c in checks],
    }


def table(rep: dict[str, Any]) -> str:
    """One line per check: status, name (target), detail; then a summary."""
    lines = [f"hasten doctor: {rep['config']}" + (f", host {rep['host']}" if rep["host"] else "")]
    rows = [(c["status"], c["name"] + (f" [{c['target']}]" if c.get("target") else ""), c["detail"]) for c in rep["checks"]]
    width = max([len(r[1]) for r in rows] + [4])
    for status, name, detail in rows:
        lines.append(f"  {status.upper() if status == FAIL else status:<4}  {name:<{width}}  {detail}")
    failed = [r[1] for r in rows if r[0] == FAIL]
    skipped = sum(r[0] == SKIP for r in rows)
    warned = sum(r[0] == "warn" for r in rows)
    more = (f", {skipped} skipped" if skipped else "") + (f", {warned} warning(s)" if warned else "")
    lines.append(
        f"{len(failed)} failed: {', '.join(failed)}{more}" if failed else f"nothing failed ({len(rows) - skipped} ok{more})"
    )
    return "\n".join(lines)


def main(config_path: str, host: str | None, as_json: bool) -> int:
    """`hasten doctor`: 0 nothing failed, 1 a check failed, 2 a config error (its message printed)."""
    import sys

    from core.config import ConfigError
    from tools.cli.common import print_json, stdout_to_stderr

    try:
        with stdout_to_stderr(as_json):  # what the SDKs print (dynamixel_sdk, ur_rtde's child process)
            rep = report(config_path, host)
    except ConfigError as exc:
        print(f"hasten doctor: {exc}", file=sys.stderr)
        if as_json:
            print_json({"ok": False, "config": str(config_path), "host": host, "error": str(exc), "checks": []})
        return 2
    with contextlib.suppress(BrokenPipeError):
        print_json(rep) if as_json else print(table(rep))
    return 0 if rep["ok"] else 1
