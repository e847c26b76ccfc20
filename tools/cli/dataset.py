"""`hasten dataset SESSION.mcap [...] --out DIR`: recorded rollout episodes -> ACT training data.

For every episode of kind `rollout` (optionally of one method / speed): the pose references the
scheduler commanded (`follower/cmd/pose`), the follower's end-of-tick state (`follower/state`) and
the camera frame of that tick (`follower/camera/<name>`), joined on the 50 Hz tick. An episode with
a tick missing its state or frame is an error naming the file, the episode and the tick.

The recording is replayed in the recorder's order through the live dataset writer's code
(core/dataset_writer.py `EpisodeAssembler`; `--format lerobot`: core/io/lerobot.py `LeRobotAppender`), so
`hasten dataset --format lerobot` of a session gives the dataset its `dataset_writer` actor wrote.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from core.act.data import Dataset, Stats
from core.dataset_writer import EpisodeAssembler, EpisodeError, episode_features, replay
from core.io import datasets
from core.io.mcap import check_mcap, part_paths, read_recording
from core.timing import REFERENCE_RATE_HZ


def recorded_messages(path: Path, camera: str):
    """The recording's command, state, camera and episode messages, decoded, in the recorder's order
    (file order, part after part)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    from core.io.mcap import part_paths
    from core.messages import MessageError, decode

    suffixes = ("/follower/cmd/pose", "/follower/state", f"/follower/camera/{camera}", "/episodes")
    for part in part_paths(path):
        wanted: set[int] = set()
        with open(part, "rb") as f:
            try:
                for record in StreamReader(f, skip_magic=False).records:
                    if isinstance(record, Channel) and record.topic.endswith(suffixes):
                        wanted.add(record.id)
                    elif isinstance(record, Message) and record.channel_id in wanted:
                        try:
                            yield decode(record.data)
                        except MessageError:
                            continue
            except (McapError, EOFError, ValueError, struct.error):
                continue  # a cut-off part: everything complete before the cut has been read


def episodes_from_mcap(path: Path, camera: str, method: str | None, speed: int | None) -> tuple[list[dict], list[dict]]:
    """Raw per-tick arrays of each matching rollout episode, and the episodes' metadata: the recording
    replayed in the recorder's order through the dataset writer's EpisodeAssembler (core/dataset_writer.py)."""
    parts = part_paths(path)
    if not parts:
        raise FileNotFoundError(f"{path}: no such file")
    check_mcap(parts[0])
    asm = EpisodeAssembler(camera=camera, kinds=("rollout",), method=method, speed=speed, source=str(path))
    try:
        done = replay(recorded_messages(path, camera), asm)
    except EpisodeError as exc:
        raise ValueError(f"{path}: {exc}") from None
    if asm.counts.finished == 0:
        kinds = sorted({e["kind"] for e in read_recording(path).episodes})
        which = f" of {method}" if method else ""
        raise ValueError(f"{path}: no finished rollout episodes{which} (episode kinds there: {kinds})")
    if not done:
        raise ValueError(f"{path}: every rollout episode ended in a protective stop ({len(asm.counts.skipped_stop)})")
    raw = [d.raw for d in done]
    metas = [d.meta for d in done]
    metas[0]["skipped_protective_stop"] = list(asm.counts.skipped_stop)
    return raw, metas


def build_dataset(
    paths: list[Path],
    camera: str = "front",
    method: str | None = None,
    speed: int | None = None,
    ticks: list[np.ndarray] | None = None,
) -> Dataset:
    """The episodes of `paths` as a Dataset; `ticks`, if given, receives each episode's 50 Hz tick numbers."""
    raw, metas = [], []
    for p in paths:
        r, m = episodes_from_mcap(p, camera, method, speed)
        raw += r
        metas += m
    origin = raw[0]["rotation"][0]
    episodes = [episode_features(r, origin, meta) for r, meta in zip(raw, metas, strict=True)]
    if ticks is not None:
        ticks += [r["tick"] for r in raw]
    tasks = sorted({m["task"] for m in metas})
    skipped = sum(len(m.pop("skipped_protective_stop", [])) for m in metas)
    info = {
        "source": [str(p) for p in paths],
        "tasks": tasks,
        "camera": camera,
        "rate_hz": float(REFERENCE_RATE_HZ),
        "skipped_protective_stop": skipped,
    }
    return Dataset(episodes, Stats.compute(episodes, origin), info)


FORMATS = ("npz", "lerobot")


def save_dataset(ds: Dataset, out: Path, fmt: str = "npz", ticks: list[np.ndarray] | None = None) -> Path:
    """npz: hasten's data.npz + stats.json + info.json; lerobot: a LeRobot v3.0 dataset (core/io/lerobot.py),
    its frame timestamps taken from the ticks (a gap in an episode's ticks is refused there)."""
    if fmt == "npz":
        return datasets.save_dataset(ds, out)
    if fmt != "lerobot":
        raise ValueError(f"unknown dataset format {fmt!r} (one of {', '.join(FORMATS)})")
    from core.io.lerobot import LeRobotAppender, is_lerobot

    if is_lerobot(out):
        raise ValueError(f"{out}: already a LeRobot dataset (remove it, or let a dataset writer actor append to it)")
    rate = float(ds.info.get("rate_hz", REFERENCE_RATE_HZ))
    app = LeRobotAppender(out, fps=round(rate), camera=ds.info.get("camera", "front"))
    if round(rate) != rate:
        raise ValueError(f"the dataset's episodes are at {rate} Hz: LeRobot needs an integer fps")
    app.origin = ds.stats.rotation_origin
    for e, ep in enumerate(ds.episodes):
        app.append(ep, None if ticks is None else (ticks[e] - ticks[e][0]) / rate)
    return out
