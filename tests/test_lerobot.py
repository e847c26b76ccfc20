"""core/io/lerobot.py: a hasten Dataset written as LeRobot v3.0 and read back; the layout the notes give;
timestamps refused when not k/fps; and, where a lerobot venv exists, LeRobot's own loader on it."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("av")
import pyarrow.parquet as pq  # noqa: E402

from core.act.data import Dataset, Episode, Stats  # noqa: E402
from core.io.lerobot import read_lerobot, write_lerobot  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CAM = "observation.images.front"


def _dataset(lengths=(12, 9, 15)) -> Dataset:
    rng = np.random.default_rng(0)
    eps = []
    for i, n in enumerate(lengths):
        img = np.zeros((n, 48, 64, 3), np.uint8)
        for k in range(n):
            img[k] = (20 * k + 60 * i) % 256  # a flat colour per frame: decoded frames are checkable
        eps.append(
            Episode(
                image=img,
                pose=rng.normal(size=(n, 6)),
                wrench=rng.normal(size=(n, 6)),
                action=rng.normal(size=(n, 6)),
                meta={"task": "peg-in-hole" if i < 2 else "wipe", "method": "i2rlc", "rollout": i},
            )
        )
    info = {"rate_hz": 50.0, "camera": "front", "tasks": ["peg-in-hole", "wipe"]}
    return Dataset(eps, Stats.compute(eps, np.eye(3)), info)


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    ds = _dataset()
    root = write_lerobot(ds, tmp_path_factory.mktemp("lr") / "ds", fps=50, task_names={"peg-in-hole": "insert the peg"})
    return ds, root


def test_round_trip(written):
    ds, root = written
    back = read_lerobot(root)
    assert len(back.episodes) == len(ds.episodes) and len(back) == len(ds)
    for a, b in zip(ds.episodes, back.episodes, strict=True):
        for name in ("pose", "wrench", "action"):
            np.testing.assert_allclose(getattr(b, name), getattr(a, name), atol=1e-6)  # float32 in parquet
        assert b.image.shape == a.image.shape and b.image.dtype == np.uint8
        assert np.abs(b.image.astype(int) - a.image).max() <= 3  # h264, lossy but near
        assert b.meta == a.meta
    for k, v in vars(ds.stats).items():
        np.testing.assert_allclose(getattr(back.stats, k), v)
    assert back.info["rate_hz"] == 50.0 and back.info["camera"] == "front"


def test_layout_as_the_notes_say(written):
    ds, root = written
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 50 and info["robot_type"] == "ur5e"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, 36, 2)
    assert info["splits"] == {"train": "0:3"}
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    f = info["features"]
    for key in ("observation.state", "observation.wrench", "action"):
        assert f[key]["dtype"] == "float32" and f[key]["shape"] == [6] and len(f[key]["names"]) == 6
    assert f[CAM]["dtype"] == "video" and f[CAM]["shape"] == [48, 64, 3]
    assert f[CAM]["names"] == ["height", "width", "channels"]
    assert {k: f[k]["dtype"] for k in ("timestamp", "frame_index", "episode_index", "index", "task_index")} == {
        "timestamp": "float32",
        "frame_index": "int64",
        "episode_index": "int64",
        "index": "int64",
        "task_index": "int64",
    }
    ep = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [r["episode_index"] for r in ep] == [0, 1, 2] and [r["length"] for r in ep] == [12, 9, 15]
    assert [r["tasks"] for r in ep] == [["insert the peg"], ["insert the peg"], ["wipe"]]
    assert [(r["dataset_from_index"], r["dataset_to_index"]) for r in ep] == [(0, 12), (12, 21), (21, 36)]
    assert [r[f"videos/{CAM}/from_timestamp"] for r in ep] == pytest.approx([0, 12 / 50, 21 / 50])
    assert [r[f"videos/{CAM}/to_timestamp"] for r in ep] == pytest.approx([12 / 50, 21 / 50, 36 / 50])
    for r in ep:
        assert r["data/chunk_index"] == r["data/file_index"] == r["meta/episodes/chunk_index"] == 0
    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    assert str(data.schema.field("observation.state").type) == "fixed_size_list<element: float>[6]"
    np.testing.assert_array_equal(data.column("index").to_numpy(), np.arange(36))
    fi = data.column("frame_index").to_numpy()
    np.testing.assert_allclose(data.column("timestamp").to_numpy(), fi / 50, atol=1e-6)
    assert list(data.column("task_index").to_numpy()) == [0] * 21 + [1] * 15
    tasks = pq.read_table(root / "meta/tasks.parquet")
    assert tasks.column("task").to_pylist() == ["insert the peg", "wipe"]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]  # the string is the index
    stats = json.loads((root / "meta/stats.json").read_text())
    assert set(stats) == set(f)
    assert np.array(stats[CAM]["mean"]).shape == (3, 1, 1) and stats["action"]["count"] == [36]
    import av

    with av.open(str(root / f"videos/{CAM}/chunk-000/file-000.mp4")) as c:
        assert sum(1 for _ in c.decode(video=0)) == 36  # one video frame per data row


def test_bad_timestamp_is_refused(tmp_path):
    ds = _dataset((5, 6))
    ts = [np.arange(5) / 50, np.arange(6) / 50]
    ts[1][4] += 0.01  # a late frame
    with pytest.raises(ValueError, match=r"episode 1, frame 4: timestamp"):
        write_lerobot(ds, tmp_path / "bad", fps=50, timestamps=ts)
    with pytest.raises(ValueError, match="50.0 Hz"):
        write_lerobot(ds, tmp_path / "bad2", fps=30)


@pytest.fixture(scope="module")
def lerobot_python() -> Path:
    """LeRobot's own code runs in a venv of its own (its pins clash with hasten's torch): made here on the
    first run (about a minute from the package index), kept in .venv-lerobot/ (tools/exports/lerobot_env.py)."""
    from tools.exports.lerobot_env import ensure

    return ensure()


def _check(py: Path, *args: str) -> dict:
    r = subprocess.run(
        [str(py), str(ROOT / "tools/exports/check_lerobot.py"), *args], capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 0, r.stdout + r.stderr[-4000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_lerobot_own_loader(written, lerobot_python):
    _, root = written
    report = _check(lerobot_python, str(root), "--episodes", "3", "--frames", "36")
    assert report["len"] == 36 and report["num_episodes"] == 3 and report["task"] == "insert the peg"
    assert report["image_shape"] == [3, 48, 64] and report["pad_at_first_end"] == 9


def test_lerobot_own_act_trains_on_the_export(tmp_path, lerobot_python):
    """LeRobot's ACTPolicy, configured from the export's features as LeRobot's training example does, trains
    on it: its L1 loss falls, and it scores a held-out episode. The episodes are learnable: the tool moves
    along a line at a constant speed and the command leads it by 5 mm. (How well it does on a real export,
    beside hasten's ACT: `hasten study act-lerobot`, in docs/imitation.md.)"""
    eps = []
    for i in range(4):
        n = 40
        t = np.arange(n)[:, None]
        pose = np.zeros((n, 6))
        pose[:, :3] = 0.01 * i + 0.002 * t * np.array([1.0, 0.5, 0.0])
        action = pose.copy()
        action[:, :3] += 0.005 * np.array([1.0, 0.5, 0.0]) / np.linalg.norm([1.0, 0.5, 0.0])
        img = np.zeros((n, 48, 64, 3), np.uint8)
        img[:, :, :, 0] = (5 * t).astype(np.uint8)[:, :, None]
        eps.append(Episode(image=img, pose=pose, wrench=np.zeros((n, 6)), action=action, meta={"task": "wipe"}))
    ds = Dataset(eps, Stats.compute(eps, np.eye(3)), {"rate_hz": 50.0, "camera": "front", "tasks": ["wipe"]})
    root = write_lerobot(ds, tmp_path / "ds", fps=50)
    report = _check(lerobot_python, str(root), "--train-act", "--steps", "40", "--held-out", "1", "--eval-every", "3")
    assert report["train_episodes"] == 3 and report["inputs"] == [CAM, "observation.state", "observation.wrench"]
    assert report["l1_last10"] < 0.7 * report["l1_first10"], report
    assert report["held_out_frames"] == 13 and np.isfinite(report["held_out_translation_l1_mm"])
