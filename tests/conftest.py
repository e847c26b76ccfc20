"""The suite runs on two workers (pytest-xdist, `--dist loadgroup`, see the Makefile): tests that
run on the wall clock (realtime rigs, emulators of hardware, realtime link cuts) are marked
`wallclock` and run one after another on one worker, never beside each other; the rest are
shared out, a module with module-scoped fixtures kept on one worker (its fixtures are made once).

Beside a wall-clock test the other worker's lockstep rigs would take CPU the realtime loops need
(on 2 cores the emulated UR's 500 Hz ticks ran late and the refinement it measures diverged), so
where the suite may set priorities (root), every other test and the processes it starts run at
nice NICE_OTHERS: they get what the wall-clock test leaves, and lose nothing when it sleeps. That
is not enough for a test that compares two realtime runs to a fraction of a millimetre (the
emulated UR beside the simulated arm) or times a hold through a cut link (the lab's link cuts):
marked `alone`, `make test` runs them afterwards, by themselves."""

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

WALLCLOCK_GROUP = "wallclock"
NICE_OTHERS = 15
CAN_RENICE = hasattr(os, "setpriority") and os.geteuid() == 0  # lowering a niceness again needs root


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "wallclock: runs on the wall clock (realtime rig, hardware emulator, netns): never beside another such test"
    )
    config.addinivalue_line(
        "markers", "alone: compares wall-clock runs to a tight bound: `make test` runs it after the rest, with nothing beside it"
    )


def _has_module_fixtures(module) -> bool:
    for value in vars(module).values():
        marker = getattr(value, "_fixture_function_marker", None) or getattr(value, "_pytestfixturefunction", None)
        if marker is not None and getattr(marker, "scope", "function") in ("module", "session"):
            return True
    return False


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    shared: dict[str, bool] = {}
    for item in items:
        if item.get_closest_marker("wallclock") is not None:
            item.add_marker(pytest.mark.xdist_group(WALLCLOCK_GROUP))
            continue
        module = item.module
        if module is None:
            continue
        if module.__name__ not in shared:
            shared[module.__name__] = _has_module_fixtures(module)
        if shared[module.__name__]:
            item.add_marker(pytest.mark.xdist_group(module.__name__))


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """Before the test's fixtures start anything: its priority (the processes it starts inherit it)."""
    if CAN_RENICE and os.environ.get("PYTEST_XDIST_WORKER"):
        nice = 0 if item.get_closest_marker("wallclock") is not None else NICE_OTHERS
        os.setpriority(os.PRIO_PROCESS, 0, nice)
