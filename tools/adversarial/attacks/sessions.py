"""The attacker's and the observer's Zenoh sessions: role configs, and `zenoh.open` bounded in time."""

from __future__ import annotations

import json
import threading
from typing import Any

import zenoh

OPEN_TIMEOUT_S = 10.0


def client_config(endpoint: str) -> dict:
    """A client of the router at `endpoint`, multicast scouting off (the CLI's default for a role)."""
    return {"mode": "client", "connect": {"endpoints": [endpoint]}, "scouting": {"multicast": {"enabled": False}}}


def as_zenoh_config(config: zenoh.Config | dict | str) -> zenoh.Config:
    if isinstance(config, zenoh.Config):
        return config
    if isinstance(config, dict):
        return zenoh.Config.from_json5(json.dumps(config))
    if isinstance(config, str):
        return zenoh.Config.from_json5(config)
    raise TypeError(f"a zenoh config is a zenoh.Config, a dict or JSON5 text, not {type(config).__name__}")


def open_session(config: zenoh.Config | dict | str, timeout_s: float = OPEN_TIMEOUT_S) -> zenoh.Session:
    """zenoh.open, bounded in time (a TLS handshake to nowhere may take long); raises on failure."""
    box: list[Any] = []

    def target() -> None:
        try:
            box.append(zenoh.open(as_zenoh_config(config)))
        except Exception as exc:  # reported to the caller: "could not connect"
            box.append(exc)

    thread = threading.Thread(target=target, name="zenoh-open", daemon=True)
    thread.start()
    thread.join(timeout_s)
    if not box:
        raise TimeoutError(f"zenoh.open did not return within {timeout_s} s")
    if isinstance(box[0], Exception):
        raise box[0]
    return box[0]
