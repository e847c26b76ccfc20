"""hasten's ACT training data as a LeRobot v3.0 dataset, and back.

Layout (shared/notes/act-lerobot.md §2, one chunk / one file, as its Appendix A exporter):
    meta/info.json                                   codebase_version v3.0, totals, fps, features
    meta/stats.json                                  {feature: {min, max, mean, std, count, q01..q99}}
    meta/tasks.parquet                               task string as the (pandas) index, column task_index
    meta/episodes/chunk-000/file-000.parquet         one row per episode: rows, video from/to timestamps
    data/chunk-000/file-000.parquet                  one row per frame (50 Hz tick)
    videos/observation.images.<cam>/chunk-000/file-000.mp4   all episodes back to back, h264, constant fps
    meta/hasten.json                                 hasten's own Stats (rotation origin) and episode metadata;
                                                     LeRobot ignores it, `read_lerobot` uses it when present

Features: `observation.state` = the follower pose (6: translation m + rotation vector rad relative to the
dataset's rotation origin), `observation.wrench` (6, N / Nm), `action` = the commanded pose (6, same form),
`observation.images.<cam>` (video), plus LeRobot's five index columns. Frame k of an episode has
timestamp k / fps; `write_lerobot` refuses timestamps that are not (naming the episode and frame).

`write_lerobot` writes a whole Dataset in one go (one data file, one video). `LeRobotAppender` (the
dataset writer, live and `hasten dataset --format lerobot`) grows a dataset one episode at a time, one
data file and one video per episode (`file-{e:03d}`), episode-atomic (see there); `read_lerobot` reads both.

Needs numpy, pyarrow and PyAV (`av`).
"""

from __future__ import annotations

import json
import os
from fractions import Fraction
from pathlib import Path

import numpy as np

from core.act.data import Dataset, Episode, Stats

CODEBASE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
TIMESTAMP_TOLERANCE_S = 1e-4  # LeRobot's own tolerance_s
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
POSE_NAMES = ["x", "y", "z", "rx", "ry", "rz"]
WRENCH_NAMES = ["fx", "fy", "fz", "tx", "ty", "tz"]
VECTORS = {
    "observation.state": ("pose", POSE_NAMES),
    "observation.wrench": ("wrench", WRENCH_NAMES),
    "action": ("action", POSE_NAMES),
}
INDEX_FEATURES = {
    "timestamp": "float32",
    "frame_index": "int64",
    "episode_index": "int64",
    "index": "int64",
    "task_index": "int64",
}


def _pa():
    import pyarrow as pa
    import pyarrow.parquet as pq

    return pa, pq


def check_timestamps(timestamps: list[np.ndarray], fps: int, tolerance_s: float = TIMESTAMP_TOLERANCE_S) -> None:
    """Each episode's frame k must be at k / fps seconds (within tolerance_s)."""
    for e, ts in enumerate(timestamps):
        ts = np.asarray(ts, float)
        err = np.abs(ts - np.arange(len(ts)) / fps)
        bad = np.flatnonzero(err > tolerance_s)
        if len(bad):
            k = int(bad[0])
            raise ValueError(
                f"episode {e}, frame {k}: timestamp {ts[k]:.6f} s is not {k}/{fps} = {k / fps:.6f} s "
                f"(off by {err[k]:.6f} s > {tolerance_s} s; {len(bad)} such frames): "
                "a LeRobot dataset needs frames at a constant fps with no gaps"
            )


def _vector_stats(x: np.ndarray) -> dict:
    x = np.asarray(x, np.float64).reshape(len(x), -1)
    s = {
        "min": x.min(0),
        "max": x.max(0),
        "mean": x.mean(0),
        "std": x.std(0),
        "count": np.array([len(x)]),
    }
    for q in QUANTILES:
        s[f"q{round(q * 100):02d}"] = np.quantile(x, q, axis=0)
    return {k: v.tolist() for k, v in s.items()}


def _image_stats(episodes: list[Episode]) -> dict:
    pixels = np.concatenate([e.image[:: max(1, len(e.image) // 20)].reshape(-1, 3) for e in episodes]) / 255.0
    s = _vector_stats(pixels)
    out = {k: [[[v]] for v in vals] for k, vals in s.items() if k != "count"}  # per channel, shape (3, 1, 1)
    out["count"] = [sum(len(e.image) for e in episodes)]
    return out


def _encode_video(path: Path, episodes: list[Episode], fps: int, codec: str, crf: int) -> None:
    import av

    h, w = episodes[0].image.shape[1:3]
    if h % 2 or w % 2:
        raise ValueError(f"camera frames are {w}x{h}: yuv420p video needs an even width and height")
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w", format="mp4") as container:
        stream = container.add_stream(codec, rate=fps)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        stream.time_base = Fraction(1, fps)
        stream.options = {"g": "2", "crf": str(crf), "bf": "0"}  # LeRobot's GOP 2; no B-frames: pts == frame
        n = 0
        for e in episodes:
            for img in e.image:
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
                frame.pts = n
                n += 1
                container.mux(stream.encode(frame))
        container.mux(stream.encode())


def decode_video(path: Path) -> np.ndarray:
    """(N, H, W, 3) uint8, every frame of an mp4 in order."""
    import av

    with av.open(str(path)) as container:
        return np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])


def _fixed_list(pa, x: np.ndarray):
    x = np.ascontiguousarray(x, np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(x.reshape(-1)), x.shape[1])


def _write_tasks(pa, pq, path: Path, tasks: list[str]) -> None:
    """tasks.parquet as pandas' `DataFrame({"task_index": ...}, index=Index(tasks, name="task")).to_parquet` writes it
    (LeRobot reads it with pandas and needs the task string as the index), without needing pandas here."""
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    table = table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
    pq.write_table(table, path)


def _features(video_key: str, h: int, w: int, fps: int, codec: str) -> dict:
    features = {key: {"dtype": "float32", "shape": [6], "names": list(axis_names)} for key, (_, axis_names) in VECTORS.items()}
    features[video_key] = {
        "dtype": "video",
        "shape": [h, w, 3],
        "names": ["height", "width", "channels"],
        "info": {
            "video.height": h,
            "video.width": w,
            "video.codec": "h264" if codec == "libx264" else codec,
            "video.pix_fmt": "yuv420p",
            "video.is_depth_map": False,
            "video.fps": fps,
            "video.channels": 3,
            "has_audio": False,
        },
    }
    features |= {key: {"dtype": dtype, "shape": [1], "names": None} for key, dtype in INDEX_FEATURES.items()}
    return features


def _info(video_key: str, h: int, w: int, fps: int, codec: str, robot_type: str, episodes: int, frames: int, tasks: int) -> dict:
    return {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": episodes,
        "total_frames": frames,
        "total_tasks": tasks,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{episodes}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": _features(video_key, h, w, fps, codec),
    }


def write_lerobot(
    dataset: Dataset,
    root: str | Path,
    fps: int,
    task_names: dict[str, str] | None = None,
    robot_type: str = "ur5e",
    camera: str | None = None,
    timestamps: list[np.ndarray] | None = None,
    codec: str = "libx264",
    crf: int = 18,
) -> Path:
    """Write `dataset` under `root` as a LeRobot v3.0 dataset; returns root.

    task_names maps an episode's `meta["task"]` (hasten's task name) to the task string LeRobot stores
    (an instruction such as "insert the peg"); unmapped tasks keep their name. `timestamps` (one array of
    seconds from the episode's start per episode; default frame_index / fps) are checked to be k / fps.
    """
    pa, pq = _pa()
    root = Path(root)
    if int(fps) != fps or fps <= 0:
        raise ValueError(f"fps must be a positive integer, not {fps}")
    fps = int(fps)
    rate = dataset.info.get("rate_hz")
    if rate is not None and abs(float(rate) - fps) > 1e-9:
        raise ValueError(f"the dataset's episodes are at {rate} Hz, not at fps={fps}")
    episodes = dataset.episodes
    if timestamps is not None:
        if len(timestamps) != len(episodes):
            raise ValueError(f"{len(timestamps)} timestamp arrays for {len(episodes)} episodes")
        for e, (ep, ts) in enumerate(zip(episodes, timestamps, strict=True)):
            if len(ts) != len(ep.pose):
                raise ValueError(f"episode {e}: {len(ts)} timestamps for {len(ep.pose)} frames")
        check_timestamps(timestamps, fps)
    camera = camera or dataset.info.get("camera", "front")
    video_key = f"observation.images.{camera}"
    if "/" in camera:
        raise ValueError(f"camera name {camera!r}: LeRobot feature names must not contain '/'")
    names = task_names or {}
    task_of = [names.get(str(ep.meta.get("task", "")), str(ep.meta.get("task", ""))) for ep in episodes]
    tasks = list(dict.fromkeys(task_of))
    task_index = {t: i for i, t in enumerate(tasks)}
    lengths = [len(ep.pose) for ep in episodes]
    total = sum(lengths)
    h, w = dataset.image_shape

    for sub in ("meta/episodes/chunk-000", "data/chunk-000"):
        (root / sub).mkdir(parents=True, exist_ok=True)

    # data parquet: one row per frame, episodes back to back
    frame_index = np.concatenate([np.arange(n) for n in lengths])
    columns = {key: _fixed_list(pa, np.concatenate([getattr(ep, attr) for ep in episodes])) for key, (attr, _) in VECTORS.items()}
    columns |= {
        "timestamp": pa.array((frame_index / fps).astype(np.float32)),
        "frame_index": pa.array(frame_index.astype(np.int64)),
        "episode_index": pa.array(np.repeat(np.arange(len(episodes)), lengths).astype(np.int64)),
        "index": pa.array(np.arange(total, dtype=np.int64)),
        "task_index": pa.array(np.repeat([task_index[t] for t in task_of], lengths).astype(np.int64)),
    }
    pq.write_table(pa.table(columns), root / DATA_PATH.format(chunk_index=0, file_index=0))

    # video: every episode back to back at a constant fps
    _encode_video(root / VIDEO_PATH.format(video_key=video_key, chunk_index=0, file_index=0), episodes, fps, codec, crf)

    # episodes parquet: row i is episode i
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    zeros = pa.array(np.zeros(len(episodes), np.int64))
    ep_table = pa.table(
        {
            "episode_index": pa.array(np.arange(len(episodes), dtype=np.int64)),
            "tasks": pa.array([[t] for t in task_of], pa.list_(pa.string())),
            "length": pa.array(np.asarray(lengths, np.int64)),
            "data/chunk_index": zeros,
            "data/file_index": zeros,
            "dataset_from_index": pa.array(starts),
            "dataset_to_index": pa.array(starts + lengths),
            f"videos/{video_key}/chunk_index": zeros,
            f"videos/{video_key}/file_index": zeros,
            f"videos/{video_key}/from_timestamp": pa.array(starts / fps, pa.float64()),
            f"videos/{video_key}/to_timestamp": pa.array((starts + lengths) / fps, pa.float64()),
            "meta/episodes/chunk_index": zeros,
            "meta/episodes/file_index": zeros,
        }
    )
    pq.write_table(ep_table, root / EPISODES_PATH)
    _write_tasks(pa, pq, root / "meta/tasks.parquet", tasks)

    # stats.json: every feature, the index columns included
    stats = {key: _vector_stats(np.concatenate([getattr(ep, attr) for ep in episodes])) for key, (attr, _) in VECTORS.items()}
    stats[video_key] = _image_stats(episodes)
    for key in INDEX_FEATURES:
        stats[key] = _vector_stats(columns[key].to_numpy())
    (root / "meta/stats.json").write_text(json.dumps(stats, indent=1))

    info = _info(video_key, h, w, fps, codec, robot_type, len(episodes), total, len(tasks))
    (root / "meta/info.json").write_text(json.dumps(info, indent=1))
    hasten = {
        "stats": json.loads(dataset.stats.to_json()),
        "info": dataset.info,
        "episodes": [ep.meta for ep in episodes],
    }
    (root / "meta/hasten.json").write_text(json.dumps(hasten, indent=1))
    return root


def is_lerobot(root: str | Path) -> bool:
    return (Path(root) / "meta/info.json").exists()


def read_lerobot(root: str | Path, camera: str | None = None) -> Dataset:
    """A LeRobot v3.0 dataset (one written by `write_lerobot`, or any with 6-D `observation.state` and
    `action` and one camera video) as hasten's `Dataset`. Without meta/hasten.json the stats are computed
    and the rotation origin is the identity; a missing `observation.wrench` reads as zeros."""
    _, pq = _pa()
    root = Path(root)
    if not is_lerobot(root):
        raise FileNotFoundError(f"{root}: not a LeRobot dataset (no meta/info.json)")
    info = json.loads((root / "meta/info.json").read_text())
    if info.get("codebase_version") != CODEBASE_VERSION:
        raise ValueError(f"{root}: codebase_version {info.get('codebase_version')!r}, only {CODEBASE_VERSION} is read")
    fps = info["fps"]
    features = info["features"]
    videos = [k for k, f in features.items() if f["dtype"] == "video"]
    if camera is not None:
        videos = [k for k in videos if k == f"observation.images.{camera}"]
    if not videos:
        raise ValueError(f"{root}: no video feature{f' for camera {camera}' if camera else ''} (features: {sorted(features)})")
    video_key = videos[0]
    for key in ("observation.state", "action"):
        if key not in features or features[key]["shape"] != [6]:
            raise ValueError(f"{root}: needs a 6-D {key} (features: {sorted(features)})")
    episodes_meta = pq.read_table(root / EPISODES_PATH).to_pylist()
    extra = json.loads((root / "meta/hasten.json").read_text()) if (root / "meta/hasten.json").exists() else {}
    data = {}
    for chunk_file in sorted({(r["data/chunk_index"], r["data/file_index"]) for r in episodes_meta}):
        table = pq.read_table(root / info["data_path"].format(chunk_index=chunk_file[0], file_index=chunk_file[1]))
        data[chunk_file] = {name: table.column(name).to_numpy() for name in ("index",)} | {"table": table}
    frames: dict[tuple[int, int], np.ndarray] = {}
    episodes = []
    for i, r in enumerate(episodes_meta):
        if r["episode_index"] != i:
            raise ValueError(f"{root}: row {i} of the episodes parquet is episode {r['episode_index']}")
        d = data[(r["data/chunk_index"], r["data/file_index"])]
        rows = np.flatnonzero((d["index"] >= r["dataset_from_index"]) & (d["index"] < r["dataset_to_index"]))
        part = d["table"].take(rows)

        def vec(key, part=part):
            if key not in part.column_names:
                return np.zeros((part.num_rows, 6))
            return np.asarray(part.column(key).to_pylist(), np.float64).reshape(part.num_rows, -1)

        vf = (r[f"videos/{video_key}/chunk_index"], r[f"videos/{video_key}/file_index"])
        if vf not in frames:
            frames[vf] = decode_video(root / info["video_path"].format(video_key=video_key, chunk_index=vf[0], file_index=vf[1]))
        first = round(r[f"videos/{video_key}/from_timestamp"] * fps)
        image = frames[vf][first : first + r["length"]]
        if len(image) != r["length"]:
            raise ValueError(f"{root}: episode {i}: the video has {len(image)} frames for {r['length']} data rows")
        meta = extra["episodes"][i] if i < len(extra.get("episodes", [])) else {"task": r["tasks"][0]}
        episodes.append(
            Episode(image=image, pose=vec("observation.state"), wrench=vec("observation.wrench"), action=vec("action"), meta=meta)
        )
    if "stats" in extra:
        stats = Stats.from_json(json.dumps(extra["stats"]))
    else:
        stats = Stats.compute(episodes, np.eye(3))
    ds_info = dict(extra.get("info", {}))
    ds_info.setdefault("rate_hz", float(fps))
    ds_info.setdefault("camera", video_key.removeprefix("observation.images."))
    ds_info.setdefault("tasks", sorted({str(e.meta.get("task")) for e in episodes}))
    ds_info["lerobot_root"] = str(root)
    return Dataset(episodes, stats, ds_info)


# --- the episode-atomic appender (the dataset writer, live and offline) ---------------------------------
def _replace_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _aggregate_image_stats(per_episode: list[dict]) -> dict:
    """LeRobot's aggregate_stats for the camera: min / max over episodes, mean weighted by frames,
    std pooled, quantiles weighted means."""
    w = np.array([s["count"][0] for s in per_episode], float)
    arr = {k: np.array([np.asarray(s[k], float) for s in per_episode]) for k in per_episode[0] if k != "count"}
    mean = (arr["mean"] * w[:, None, None, None]).sum(0) / w.sum()
    var = ((arr["std"] ** 2 + (arr["mean"] - mean) ** 2) * w[:, None, None, None]).sum(0) / w.sum()
    out = {"min": arr["min"].min(0), "max": arr["max"].max(0), "mean": mean, "std": np.sqrt(var)}
    for k in arr:
        if k.startswith("q"):
            out[k] = (arr[k] * w[:, None, None, None]).sum(0) / w.sum()
    out = {k: v.tolist() for k, v in out.items()}
    out["count"] = [int(w.sum())]
    return out


class LeRobotAppender:
    """A LeRobot v3.0 dataset grown one episode at a time, each episode atomic.

    Episode e is `data/chunk-000/file-{e:03d}.parquet` and its own video file, each written under a temp
    name and renamed; then the commit: `meta/episodes/chunk-000/file-000.parquet` (one row per episode,
    with the episode's image stats and hasten metadata) replaced atomically; then the derived meta
    (tasks.parquet, stats.json, info.json, hasten.json), each atomically, all computed from the episodes
    parquet and the data files. A crash before the commit leaves at most an orphan file (overwritten by
    the next episode of that number); one after it, derived meta one episode behind, which the next
    appender opened on the folder rewrites. A restarted appender continues the episode numbering.
    The rotation origin of the pose features is fixed by the first episode and kept in meta/hasten.json.
    """

    def __init__(
        self,
        root: str | Path,
        fps: int = 50,
        camera: str = "front",
        robot_type: str = "ur5e",
        task_names: dict[str, str] | None = None,
        codec: str = "libx264",
        crf: int = 18,
    ) -> None:
        if int(fps) != fps or fps <= 0:
            raise ValueError(f"fps must be a positive integer, not {fps}")
        if "/" in camera:
            raise ValueError(f"camera name {camera!r}: LeRobot feature names must not contain '/'")
        self.root, self.fps, self.camera = Path(root), int(fps), camera
        self.video_key = f"observation.images.{camera}"
        self.robot_type, self.task_names, self.codec, self.crf = robot_type, task_names or {}, codec, crf
        self.rows: list[dict] = []
        self.origin: np.ndarray | None = None
        self.shape: tuple[int, int] | None = None
        pa, pq = _pa()
        episodes_path = self.root / EPISODES_PATH
        if episodes_path.exists():
            info = json.loads((self.root / "meta/info.json").read_text())
            if info.get("fps") != self.fps or self.video_key not in info.get("features", {}):
                raise ValueError(
                    f"{self.root}: a dataset at fps {info.get('fps')} with {sorted(info.get('features', {}))}, "
                    f"not fps {self.fps} with {self.video_key}"
                )
            self.rows = pq.read_table(episodes_path).to_pylist()
            hasten = json.loads((self.root / "meta/hasten.json").read_text())
            self.origin = np.asarray(hasten["stats"]["rotation_origin"], float)
            self.shape = tuple(info["features"][self.video_key]["shape"][:2])
            if info.get("total_episodes") != len(self.rows) or len(hasten.get("episodes", [])) != len(self.rows):
                self._write_meta()  # a crash after the last commit: the derived meta catch up

    @property
    def episodes(self) -> int:
        return len(self.rows)

    def append(self, episode: Episode, timestamps: np.ndarray | None = None) -> int:
        """Write one episode (its pose features relative to `self.origin`); returns its index."""
        pa, pq = _pa()
        e = len(self.rows)
        n = len(episode.pose)
        if self.origin is None:
            raise ValueError("the rotation origin is not set (set appender.origin before the first episode)")
        if n < 1:
            raise ValueError(f"episode {e} has no frames")
        if timestamps is not None:
            if len(timestamps) != n:
                raise ValueError(f"episode {e}: {len(timestamps)} timestamps for {n} frames")
            try:
                check_timestamps([timestamps], self.fps)
            except ValueError as exc:
                raise ValueError(str(exc).replace("episode 0,", f"episode {e},", 1)) from None
        h, w = episode.image.shape[1:3]
        if self.shape is not None and (h, w) != tuple(self.shape):
            raise ValueError(f"episode {e}: camera frames are {w}x{h}, the dataset's are {self.shape[1]}x{self.shape[0]}")
        self.shape = (h, w)
        task = self.task_names.get(str(episode.meta.get("task", "")), str(episode.meta.get("task", "")))
        tasks = list(dict.fromkeys([r["tasks"][0] for r in self.rows] + [task]))
        start = self.rows[-1]["dataset_to_index"] if self.rows else 0
        frame_index = np.arange(n)
        columns = {key: _fixed_list(pa, getattr(episode, attr)) for key, (attr, _) in VECTORS.items()}
        columns |= {
            "timestamp": pa.array((frame_index / self.fps).astype(np.float32)),
            "frame_index": pa.array(frame_index.astype(np.int64)),
            "episode_index": pa.array(np.full(n, e, np.int64)),
            "index": pa.array(np.arange(start, start + n, dtype=np.int64)),
            "task_index": pa.array(np.full(n, tasks.index(task), np.int64)),
        }
        data_path = self.root / DATA_PATH.format(chunk_index=0, file_index=e)
        data_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = data_path.with_name(f".{data_path.name}.tmp")
        pq.write_table(pa.table(columns), tmp)
        os.replace(tmp, data_path)
        video_path = self.root / VIDEO_PATH.format(video_key=self.video_key, chunk_index=0, file_index=e)
        tmp = video_path.with_name(f".{video_path.name}.tmp")
        _encode_video(tmp, [episode], self.fps, self.codec, self.crf)
        os.replace(tmp, video_path)
        pixels = episode.image[:: max(1, n // 20)].reshape(-1, 3) / 255.0
        self.rows.append(
            {
                "episode_index": e,
                "tasks": [task],
                "length": n,
                "data/chunk_index": 0,
                "data/file_index": e,
                "dataset_from_index": start,
                "dataset_to_index": start + n,
                f"videos/{self.video_key}/chunk_index": 0,
                f"videos/{self.video_key}/file_index": e,
                f"videos/{self.video_key}/from_timestamp": 0.0,
                f"videos/{self.video_key}/to_timestamp": n / self.fps,
                "meta/episodes/chunk_index": 0,
                "meta/episodes/file_index": 0,
                "hasten/image_stats": json.dumps(_image_stats([episode])),
                "hasten/pixels": json.dumps([len(pixels), pixels.sum(0).tolist(), (pixels**2).sum(0).tolist()]),
                "hasten/meta": json.dumps(episode.meta),
            }
        )
        self._write_meta()
        return e

    def _write_meta(self) -> None:
        pa, pq = _pa()
        import io

        (self.root / EPISODES_PATH).parent.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        pq.write_table(pa.Table.from_pylist(self.rows), buf)
        _replace_bytes(self.root / EPISODES_PATH, buf.getvalue())  # the commit
        tasks = list(dict.fromkeys(r["tasks"][0] for r in self.rows))
        buf = io.BytesIO()
        _write_tasks(pa, pq, buf, tasks)
        _replace_bytes(self.root / "meta/tasks.parquet", buf.getvalue())
        tables = [pq.read_table(self.root / DATA_PATH.format(chunk_index=0, file_index=r["data/file_index"])) for r in self.rows]
        data = pa.concat_tables(tables)
        vec = {key: np.asarray(data.column(key).to_pylist(), np.float64) for key in VECTORS}
        stats = {key: _vector_stats(vec[key]) for key in VECTORS}
        stats[self.video_key] = _aggregate_image_stats([json.loads(r["hasten/image_stats"]) for r in self.rows])
        for key in INDEX_FEATURES:
            stats[key] = _vector_stats(data.column(key).to_numpy())
        _replace_bytes(self.root / "meta/stats.json", json.dumps(stats, indent=1).encode())
        total = int(self.rows[-1]["dataset_to_index"])
        h, w = self.shape
        info = _info(self.video_key, h, w, self.fps, self.codec, self.robot_type, len(self.rows), total, len(tasks))
        _replace_bytes(self.root / "meta/info.json", json.dumps(info, indent=1).encode())
        px = [json.loads(r["hasten/pixels"]) for r in self.rows]
        count = sum(p[0] for p in px)
        pmean = np.sum([p[1] for p in px], 0) / count
        pstd = np.sqrt(np.maximum(np.sum([p[2] for p in px], 0) / count - pmean**2, 0.0))
        hstats = Stats.of(vec["observation.state"], vec["observation.wrench"], vec["action"], pmean, pstd, self.origin)
        metas = [json.loads(r["hasten/meta"]) for r in self.rows]
        hasten = {
            "stats": json.loads(hstats.to_json()),
            "info": {"camera": self.camera, "rate_hz": float(self.fps), "tasks": sorted({str(m.get("task")) for m in metas})},
            "episodes": metas,
        }
        _replace_bytes(self.root / "meta/hasten.json", json.dumps(hasten, indent=1).encode())
