"""What every docs/results file says of where it came from (tools/cli/docs_tables.py checks it): the
command, the commit, the machine and the date."""

from __future__ import annotations

import datetime
import os
import platform
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def provenance(command: str | list[str]) -> dict:
    """{command, commit, machine, date} of a measurement made now, on this machine."""
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    return {
        "command": command,
        "commit": commit,
        "machine": f"{os.cpu_count()}-core {platform.machine()} VM (this project's development machine)",
        "date": datetime.date.today().isoformat(),
    }
