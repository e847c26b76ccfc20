"""The supervisor config's files: reading a TOML file, and whether a file the config names exists
(core/config.py parses and validates; it opens nothing itself)."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any


def read_toml(path: Path) -> dict[str, Any]:
    """The TOML file at `path` (FileNotFoundError, tomllib.TOMLDecodeError as they come)."""
    return tomllib.loads(path.read_text())


def file_exists(path: str | Path) -> bool:
    """Whether `path` exists (relative paths: from the working directory)."""
    return Path(path).exists()
