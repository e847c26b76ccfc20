"""What every doctor check is: a `Check` (ok, fail or skip, a detail naming the thing, the values
measured), and the plain-socket helpers the UR and Zenoh checks share."""

from __future__ import annotations

import socket
from dataclasses import dataclass, field
from typing import Any

OK, FAIL, SKIP, WARN = "ok", "fail", "skip", "warn"  # warn: works now, needs doing soon

CONNECT_TIMEOUT_S = 2.0  # a socket's connect and the dashboard's greeting


@dataclass
class Check:
    name: str
    status: str  # ok | fail | skip | warn
    detail: str
    target: str = ""  # the actor or host it is about
    values: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "status": self.status, "detail": self.detail, "target": self.target or None, **self.values}


def _r(x: float, digits: int = 4) -> float:
    return round(float(x), digits)


def _fmt_vec(v, digits: int = 3) -> str:
    return "[" + ", ".join(f"{float(x):.{digits}f}" for x in v) + "]"


# --- sockets ------------------------------------------------------------------------------------------
def tcp_connect(host: str, port: int, timeout_s: float = CONNECT_TIMEOUT_S) -> socket.socket:
    """A connected socket, or OSError (ConnectionRefusedError, TimeoutError, ...)."""
    return socket.create_connection((host, port), timeout=timeout_s)


def _why(exc: BaseException) -> str:
    if isinstance(exc, ConnectionRefusedError):
        return "connection refused (nothing listens there)"
    if isinstance(exc, (TimeoutError, socket.timeout)):
        return "no answer (timed out)"
    return f"{type(exc).__name__}: {exc}"
