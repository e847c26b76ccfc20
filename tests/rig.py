"""Running a supervisor config to completion from a test, as a user would."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def launch_to_end(config: Path, session: str, *extra: str, timeout: float = 180) -> subprocess.CompletedProcess:
    """`hasten launch CONFIG --session S --quiet EXTRA...`; asserts it exited 0 (stderr tail in the message)."""
    run = subprocess.run(
        [sys.executable, "-m", "tools.cli", "launch", str(config), "--session", session, "--quiet", *extra],
        cwd=ROOT,
        env=dict(os.environ, MUJOCO_GL="egl"),
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if run.returncode != 0:
        (config.parent / f"{config.stem}-stderr.log").write_text(run.stderr)  # the whole log, beside the config
    assert run.returncode == 0, run.stderr[-3000:]
    return run
