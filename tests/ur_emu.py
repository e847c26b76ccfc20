"""Shared by the tests that run the UR controller emulator (tools/emulators/ur/): one emulator in
a child process on a free loopback address of its own, or a skip that says why."""

from __future__ import annotations

import pytest

from tools.emulators.ur import EmulatorProcess, free_loopback_host


def free_host() -> str:
    host = free_loopback_host()
    if host is None:
        pytest.skip("no loopback address with ports 30004/29999/30003 free for the UR emulator")
    return host


def start_emulator(**kwargs) -> EmulatorProcess:
    """A started emulator (kwargs: UrEmulator's, e.g. noise=FtNoise(0, 0)); stop() it when done."""
    host = free_host()
    proc = EmulatorProcess(host=host, **kwargs)
    try:
        return proc.start()
    except OSError as exc:
        pytest.skip(f"the UR emulator could not bind {host}: {exc}")
