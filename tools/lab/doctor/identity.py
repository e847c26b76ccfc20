"""Who the doctor is on the rig's Zenoh network (the security profile's keys and certificates on this
machine) and the client session configuration it connects with."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from core.config import LaunchConfig
    from core.network import Identity


def zenoh_identity(config: LaunchConfig, host: str | None) -> tuple[Identity | None, str]:
    """Who the doctor is on the rig's network. Open profile: nobody in particular. mtls: this host's
    router identity (its key is on this host; the router role may publish the clock probe), else the
    first operator with credentials here; else None and the files that are missing."""
    from core.network import Identity, ca_path

    z = config.zenoh
    if z.security != "mtls":
        return Identity("operator", "doctor"), "open profile"
    candidates = ([Identity("router", host)] if host in config.hosts else []) + [Identity("operator", o) for o in z.operators]
    missing: list[str] = []
    if not ca_path(z.keys).exists():
        return None, f"{ca_path(z.keys)}: no such file (the lab CA certificate)"
    for ident in candidates:
        absent = [str(p) for p in (ident.cert_path(z.keys), ident.key_path(z.keys)) if not p.exists()]
        if not absent:
            return ident, f"{ident.role} {ident.name}"
        missing += absent
    if not candidates:
        return None, "no identity to connect with: give --host (this host's router key) or name [zenoh] operators"
    return None, "no credentials: " + ", ".join(missing) + ": no such file"


def session_config(config: LaunchConfig, ident: Identity, endpoint: str) -> dict[str, Any]:
    """A client session's Zenoh configuration connecting to `endpoint` only, with the config's
    security profile (mtls: `ident`'s certificate)."""
    from core.network import session_zenoh_config

    if config.hosts:
        cfg = session_zenoh_config(config, ident, next(iter(config.hosts)))
    else:
        cfg = {"scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}}}
    cfg["mode"] = "client"
    cfg["connect"] = {"endpoints": [endpoint]}
    return cfg


def certificate_checks(config: LaunchConfig, host: str | None) -> list:
    """mtls: each certificate the processes on `host` present (the CA's first), with its expiry date;
    a failure where it cannot serve now (core.network.certificate_problems: expired, the wrong name,
    a router without its address), a warning within EXPIRY_WARNING_DAYS of its end."""
    import datetime

    from core.io.certificates import read_certificate
    from core.network import EXPIRY_WARNING_DAYS, certificate_problems, certificates_needed
    from tools.lab.doctor.check import FAIL, OK, SKIP, WARN, Check

    if config.zenoh.security != "mtls":
        return []  # the open profile has none
    now = datetime.datetime.now(datetime.UTC)
    checks = []
    for ident, path in certificates_needed(config, host):
        target = "the lab CA" if ident is None else f"{ident.role} {ident.name}"
        if not path.exists():
            if host is None and config.hosts:  # each host's bundle holds its own: give --host to check one
                checks.append(Check("certificate", SKIP, f"{path}: not on this machine", target))
            else:
                checks.append(Check("certificate", FAIL, f"{path}: no such file", target))
            continue
        try:
            cert = read_certificate(path)
        except ValueError as exc:
            checks.append(Check("certificate", FAIL, str(exc), target))
            continue
        days = cert.days_left(now)
        values = {"path": str(path), "expires": cert.not_after.isoformat(), "days_left": round(days, 1)}
        problems = certificate_problems(config, ident, cert, now)
        when = f"expires {cert.not_after:%Y-%m-%d} ({days:.0f} days)"
        if problems:
            checks.append(Check("certificate", FAIL, f"{path}: " + "; ".join(problems), target, values))
        elif days < EXPIRY_WARNING_DAYS:
            renew = "a new CA: hasten keys init" if ident is None else f"hasten keys add {ident.name} --role {ident.role}"
            checks.append(Check("certificate", WARN, f"{path}: {when}: renew it soon ({renew})", target, values))
        else:
            checks.append(Check("certificate", OK, f"{path}: {when}", target, values))
    return checks
