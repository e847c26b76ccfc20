"""The suite runs on two workers (pytest-xdist, `--dist loadgroup`, see the Makefile): tests that
run on the wall clock (realtime rigs, emulators of hardware, network namespaces) are marked
`wallclock` and run one after another on one worker, never beside each other; the rest are
shared out, a module with module-scoped fixtures kept on one worker (its fixtures are made once)."""

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

WALLCLOCK_GROUP = "wallclock"


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "wallclock: runs on the wall clock (realtime rig, hardware emulator, netns): never beside another such test"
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
