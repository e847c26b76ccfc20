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
