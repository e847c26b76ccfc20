"""Shared by the tests that run the UR controller emulator (tools/emulators/ur/): one emulator in
a child process on a free loopback address of its own, or a skip that says why."""

from __future__ import annotations

import pytest

from core.sim.profile import get_profile
from tools.emulators.ur import EmulatorProcess, free_loopback_host

# The emulated robot of most tests: the ideal plant with a noise-free F/T sensor.
NOISELESS = get_profile("ideal", {"ft.noise_force_std_n": 0.0, "ft.noise_torque_std_nm": 0.0})


def free_host() -> str:
    host = free_loopback_host()
    if host is None:
        pytest.skip("no loopback address with ports 30004/29999/30003 free for the UR emulator")
    return host


def start_emulator(**kwargs) -> EmulatorProcess:
    """A started emulator (kwargs: UrEmulator's, e.g. profile=get_profile("ideal")); stop() it when done."""
    host = free_host()
    proc = EmulatorProcess(host=host, **kwargs)
    try:
        return proc.start()
    except OSError as exc:
        pytest.skip(f"the UR emulator could not bind {host}: {exc}")
