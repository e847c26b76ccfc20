"""The arms behind the actors. The follower's backends, by the name `FollowerParams.backend` gives
(each implements actors/backends/base.py `FollowerBackend`), are imported only when chosen: the sim
one needs MuJoCo, the real one ur_rtde."""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from actors.backends.base import FollowerBackend, FollowerHost
    from core.config import RigConfig

FOLLOWER_BACKENDS = {
    "sim": "actors.backends.sim:SimFollowerBackend",
    "ur_rtde": "actors.backends.ur_follower:UrFollowerBackend",
}


def open_follower_backend(name: str, host: FollowerHost, rig: RigConfig) -> FollowerBackend:
    """The follower backend called `name`, its arm open (a real one connected) for `host`."""
    if name not in FOLLOWER_BACKENDS:
        raise ValueError(f"unknown follower backend {name!r}: one of {', '.join(FOLLOWER_BACKENDS)}")
    module, cls = FOLLOWER_BACKENDS[name].split(":")
    return getattr(importlib.import_module(module), cls)(host, rig)
