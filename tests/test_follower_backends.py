"""The follower's backends: one registry, the names the config accepts, one interface."""

import inspect
from pathlib import Path

import pytest

from actors.backends import FOLLOWER_BACKENDS, open_follower_backend
from actors.backends.base import FollowerBackend
from actors.backends.sim import SimFollowerBackend
from actors.backends.ur_follower import UrFollowerBackend
from core.config import ConfigError, parse_config


def test_the_registry_names_the_backends_the_config_accepts():
    with pytest.raises(ConfigError, match="is not one of") as err:
        parse_config({"actors": {"follower": {"kind": "follower", "backend": "nope"}}}, Path("rig.toml"))
    accepted = str(err.value).split("is not one of ")[1].split(", ")
    assert accepted == list(FOLLOWER_BACKENDS)


def test_an_unknown_backend_lists_the_valid_ones():
    with pytest.raises(ValueError, match="unknown follower backend 'nope': one of sim, ur_rtde"):
        open_follower_backend("nope", host=None, rig=None)


@pytest.mark.parametrize("backend", [SimFollowerBackend, UrFollowerBackend])
def test_each_backend_has_every_hook(backend):
    hooks = [name for name, _ in inspect.getmembers(FollowerBackend, inspect.isfunction) if not name.startswith("_")]
    assert hooks
    for name in hooks:
        ours, theirs = inspect.signature(getattr(backend, name)), inspect.signature(getattr(FollowerBackend, name))
        assert list(ours.parameters) == list(theirs.parameters), name
