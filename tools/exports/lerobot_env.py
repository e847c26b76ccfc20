"""The separate virtualenv in which LeRobot's own code checks hasten's exports (`tools/exports/check_lerobot.py`).

LeRobot 0.4.4 pins torch < 2.11 and torchvision < 0.26; hasten pins torch 2.13.0 (the CPU build). The two
cannot share a venv, so the checks run in `.venv-lerobot/` beside hasten's: torch 2.13.0 (the CPU build),
lerobot installed without its pins, and the packages its dataset and ACT code import, each pinned to what
was checked here. torchvision 0.28.0 is installed for its pure-Python models and transforms (ACT's
ResNet-18, FrozenBatchNorm2d); its compiled ops are built for another torch and are not loaded
(`check_lerobot.import_torchvision`).

    python -m tools.exports.lerobot_env [--venv DIR]      # makes it once (about 40 s from the package index), prints its python

The tests call `ensure()`: CI makes the venv on its first run and checks the export with LeRobot's loader.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_VENV = ROOT / ".venv-lerobot"

# Installed with their dependencies (torch first: the local CPU wheel, never a CUDA build from the index).
REQUIREMENTS = [
    "torch==2.13.0",
    "accelerate==1.16.0",
    "av==18.1.1",
    "datasets==5.2.0",
    "deepdiff==9.3.0",
    "diffusers==0.43.0",  # lerobot.policies imports every policy's config; groot's needs it
    "draccus==0.11.6",
    "einops==0.8.2",
    "gymnasium==1.4.0",  # lerobot.envs, imported by lerobot.policies.factory
    "huggingface_hub==2.7.0",
    "imageio==2.38.2",
    "jsonlines==4.0.0",
    "numpy==2.4.6",
    "pandas==3.1.2",
    "pillow==13.0.0",
    "psutil==7.2.2",
    "pyarrow==26.0.1",
    "pyserial==3.5",  # lerobot.motors, imported by lerobot.robots
    "safetensors==0.8.0",
    "termcolor==3.4.0",
]
# Installed without dependencies: their declared pins (torch < 2.11) would replace hasten's torch.
NO_DEPS = ["lerobot==0.4.4", "torchvision==0.28.0"]


def _stamp_text() -> str:
    return hashlib.sha256("\n".join(REQUIREMENTS + ["--no-deps"] + NO_DEPS).encode()).hexdigest()


def python_of(venv: Path) -> Path:
    return venv / "bin" / "python"


def ensure(venv: Path | None = None, quiet: bool = True) -> Path:
    """Make (or bring up to date) the LeRobot venv; return its python. Raises RuntimeError naming the
    pip step that failed."""
    venv = Path(os.environ.get("HASTEN_LEROBOT_VENV", venv or DEFAULT_VENV))
    stamp = venv / ".installed-lerobot"
    if stamp.exists() and stamp.read_text() == _stamp_text() and python_of(venv).exists():
        return python_of(venv)
    q = ["--quiet"] if quiet else []
    steps = [
        [sys.executable, "-m", "venv", str(venv)],
        [str(python_of(venv)), "-m", "pip", "install", *q, *REQUIREMENTS],
        [str(python_of(venv)), "-m", "pip", "install", *q, "--no-deps", *NO_DEPS],
    ]
    for cmd in steps:
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            tail = "\n".join((r.stdout + r.stderr).strip().splitlines()[-15:])
            raise RuntimeError(f"making the LeRobot venv {venv}: `{' '.join(cmd[-4:])}` failed:\n{tail}")
    stamp.write_text(_stamp_text())
    return python_of(venv)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--venv", type=Path, default=DEFAULT_VENV)
    args = p.parse_args(argv)
    try:
        print(ensure(args.venv, quiet=False))
    except RuntimeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
