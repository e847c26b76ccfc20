"""A refinement's files: references.npz (the final reference of each method and speed), results.json
and table.md (`write_refinement`), and the checkpoint every execution is saved to as it completes
(`CheckpointedExecute`). The file side of core.refine, which does no file I/O itself; the scheduler,
the rollouts actor and the CLI read and write refinements through here."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from core.refine import Execute, ExecutionLike, Iteration, Playback, RefinementResult, as_speed
from core.refine.sittings import SittingOffset
from core.se3 import PoseTrajectory


def write_refinement(result: RefinementResult, out: str | Path) -> list[Path]:
    """results.json, references.npz (final reference per method and speed), table.md and finals.npz
    (what each final measured: what plots are drawn from): the one way a refinement is saved (the
    CLI and the scheduler both call it)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    refs = save_references(out / "references.npz", {key: it.reference for key, it in result.finals.items()})
    (out / "results.json").write_text(json.dumps(result.results, indent=1))
    (out / "table.md").write_text(result.table_md)
    finals = save_finals(out / FINALS, result.finals)
    return [out / "results.json", refs, out / "table.md", finals]


FINALS = "finals.npz"


def save_finals(path: Path, finals: dict[tuple[str, int], Iteration]) -> Path:
    """Each final's measured positions, forces, desired positions and (DTW mm, RMS force N):
    `{method}.{speed}.{p,f,d,s}`."""
    arrays = {}
    for (method, speed), it in finals.items():
        arrays[f"{method}.{speed}.s"] = np.array([it.dtw_mm, it.rms_force_n])
        arrays[f"{method}.{speed}.p"] = it.measured.positions
        arrays[f"{method}.{speed}.f"] = np.zeros((0, 3)) if it.forces is None else np.asarray(it.forces)
        if it.desired is not None:
            arrays[f"{method}.{speed}.d"] = it.desired.positions
    _save_npz(path, arrays)
    return path


def load_finals(path: str | Path) -> dict[tuple[str, int | float], dict[str, np.ndarray]]:
    """`save_finals`' file: {(method, speed): {"p": measured, "f": forces, "d": desired, "s": (DTW, RMS force)}}."""
    finals: dict[tuple[str, int | float], dict[str, np.ndarray]] = {}
    with np.load(path) as data:
        for name in data.files:
            method, rest = name.split(".", 1)
            speed, part = rest.rsplit(".", 1)
            finals.setdefault((method, as_speed(float(speed))), {})[part] = data[name]
    return finals


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Atomically: a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


class CheckpointedExecute:
    """Wraps an `execute` so that every execution is saved (atomically) as it completes, one .npz
    file per execution in the folder `path` (rewriting one file of all of them made a refinement's
    checkpointing quadratic: 1.3 GB written for flat-erase's 288 playbacks, 8.6 MB of them); a restarted run replays
    the saved executions instead of running them again, so it resumes where it stopped with the same
    results. An execution is keyed by its reference, its sensor session and its noise realisation
    (`key`: the same reference in another session is another run, another sensor bias)."""

    def __init__(self, execute: Execute, path: str | Path) -> None:
        self.execute = execute
        self.path = Path(path)
        self.cache: dict[str, dict[str, np.ndarray]] = {}
        self.replayed = 0
        for file in sorted(self.path.glob("*.npz")) if self.path.is_dir() else ():
            if file.name.endswith(".tmp.npz"):
                continue  # a write that a kill interrupted: that execution runs again
            with np.load(file) as data:
                self.cache[file.stem] = {part: data[part] for part in data.files}

    @staticmethod
    def key(reference: PoseTrajectory, playback: Playback) -> str:
        replay = f"-r{playback.replay}" if playback.replay else ""
        return f"{reference.digest()[:20]}-s{playback.session}{replay}"

    def __call__(self, reference: PoseTrajectory, playback: Playback) -> ExecutionLike:
        k = self.key(reference, playback)
        if k in self.cache:
            self.replayed += 1
            c = self.cache[k]
            outcome = json.loads(bytes(c["o"]).decode()) if "o" in c else None
            return _Replayed(PoseTrajectory(c["p"], c["r"], reference.rate_hz), c["f"], bool(c["stop"]), outcome)
        ex = self.execute(reference, playback)
        self.cache[k] = {
            "p": ex.measured.positions,
            "r": ex.measured.rotations,
            "f": np.asarray(ex.forces),
            "stop": np.array(ex.protective_stop),
            "o": np.frombuffer(json.dumps(getattr(ex, "outcome", None)).encode(), dtype=np.uint8),
        }
        _save_npz(self.path / f"{k}.npz", self.cache[k])
        return ex


@dataclass
class _Replayed:
    measured: PoseTrajectory
    forces: np.ndarray
    protective_stop: bool
    outcome: dict | None = None


def save_references(path: str | Path, references: dict[tuple[str, int], PoseTrajectory]) -> Path:
    """The final reference of each (method, speed), so that rollouts and policies can use them."""
    path = Path(path)
    arrays = {}
    for (method, speed), ref in references.items():
        arrays[f"{method}.{speed}.p"] = ref.positions
        arrays[f"{method}.{speed}.r"] = ref.rotations
    _save_npz(path, arrays)
    return path


def load_reference(path: str | Path, method: str, speed: float = 0) -> tuple[PoseTrajectory, int | float]:
    """(reference, speed) of `method` from `save_references`' file; speed 0 = the highest there."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no refined references; run the refinement first (hasten demo / hasten refine)")
    with np.load(path) as data:
        keys = [(n.split(".", 1)[0], n.split(".", 1)[1].rsplit(".", 1)[0]) for n in data.files]  # method.speed.part
        speeds = sorted({as_speed(float(sp)) for m, sp in keys if m == method})
        if not speeds:
            methods = sorted({m for m, _ in keys})
            raise ValueError(f"{path}: no {method!r} reference (methods there: {', '.join(methods)})")
        speed = as_speed(speed) if speed else speeds[-1]
        if speed not in speeds:
            raise ValueError(f"{path}: no {method} reference at {speed}x (speeds there: {speeds})")
        return PoseTrajectory(data[f"{method}.{speed}.p"], data[f"{method}.{speed}.r"]), speed


def load_sitting(results: str | Path, method: str) -> tuple[PoseTrajectory, SittingOffset] | None:
    """What a refinement's results.json says of `method`'s sitting: the calibration hold's pose (as a
    one-sample trajectory) and the offset the sitting showed there (None: the refinement calibrated
    no sitting, or not this method's). A malformed entry is a ValueError naming the file and field."""
    path = Path(results)
    if not path.exists():
        return None
    sittings = json.loads(path.read_text()).get("sittings")
    if not sittings or method not in sittings.get("refined_in", {}):
        return None
    try:
        pose = np.asarray(sittings.get("pose"), float)
    except (TypeError, ValueError):
        pose = np.zeros(0)
    if pose.shape != (6,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"{path}: sittings.pose: 6 finite numbers (x, y, z, rotation vector), got {sittings.get('pose')!r}")
    try:
        offset = SittingOffset.from_json(sittings["refined_in"][method])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{path}: sittings.refined_in.{method}.{exc}") from None
    import pinocchio as pin

    return PoseTrajectory(pose[None, :3], pin.exp3(pose[3:])[None]), offset
