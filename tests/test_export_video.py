"""`hasten export video`: hand-written recordings with camera frames, exported and decoded back with PyAV."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from core.messages import CameraFrame, Episode, Header, encode
from tools.exports.video import ExportError, export_side_by_side, export_video

av = pytest.importorskip("av", reason="hasten export video needs PyAV (pip install av)")

NS = "hasten/rig1"
T0 = 1_000_000_000
TICK_NS = 20_000_000  # 50 Hz ticks
EVERY = 5  # a frame every 5 ticks: 10 Hz
W, H = 96, 64
BG = (40, 40, 40)
SQ = 16


def square_frame(k: int, colour, w: int = W, h: int = H) -> np.ndarray:
    img = np.full((h, w, 3), BG, dtype=np.uint8)
    x = 2 + k
    img[16 : 16 + SQ, x : x + SQ] = colour
    return img


class Session:
    """A recording written the way the recorder does: msgpack on `<ns>/...` topics, publish_time = t_ns."""

    def __init__(self, path: Path) -> None:
        self.stream = open(path, "wb")  # noqa: SIM115 (closed by close())
        self.w = Writer(self.stream, chunk_size=65536, compression=CompressionType.ZSTD)
        self.w.start()
        self.cid: dict[str, int] = {}
        self.tick = 0
        self.n = 0

    def put(self, topic: str, msg) -> None:
        if topic not in self.cid:
            self.cid[topic] = self.w.register_channel(topic=topic, message_encoding="application/msgpack", schema_id=0)
        t = msg.header.t_ns
        self.w.add_message(self.cid[topic], log_time=t + 3_000_000, publish_time=t, sequence=0, data=encode(msg))

    def episode(
        self, frames: dict[str, list[np.ndarray]], kind="demo", method="", speed=1, iteration=0, jitter=None, n=20
    ) -> int:
        """An episode whose camera frames are `frames[camera]`, one per EVERY ticks; returns its number."""
        number, self.n = self.n, self.n + 1
        start = self.tick
        label = dict(kind=kind, task="flat-erase", method=method, speed=speed, iteration=iteration)
        self.put(
            f"{NS}/episodes",
            Episode(event="start", episode=number, header=Header(t_ns=T0 + start * TICK_NS, tick=start), **label),
        )
        count = max((len(f) for f in frames.values()), default=n)  # no camera: n frames' worth of ticks
        for k in range(count):
            tick = start + k * EVERY + EVERY - 1
            t = T0 + tick * TICK_NS + (jitter(k) if jitter else 0)
            for name, imgs in frames.items():
                if k < len(imgs):
                    img = imgs[k]
                    frame = CameraFrame(
                        width=img.shape[1], height=img.shape[0], rgb=img.tobytes(), header=Header(t_ns=t, tick=tick)
                    )
                    self.put(f"{NS}/follower/camera/{name}", frame)
        self.tick = start + count * EVERY
        end = Header(t_ns=T0 + self.tick * TICK_NS, tick=self.tick)
        self.put(f"{NS}/episodes", Episode(event="end", episode=number, header=end, **label))
        self.tick += 10  # a scene reset between episodes: frames there belong to none
        return number

    def close(self) -> None:
        self.w.finish()
        self.stream.close()


def decode_mp4(path: Path) -> tuple[list[np.ndarray], object]:
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(s)]
        info = {"rate": s.average_rate, "codec": s.codec_context.name, "w": s.codec_context.width, "h": s.codec_context.height}
        info["duration_s"] = float(s.duration * s.time_base) if s.duration else None
    return frames, info


def mean_rgb(img: np.ndarray, x: int, y: int, size: int) -> np.ndarray:
    return img[y : y + size, x : x + size].reshape(-1, 3).mean(axis=0)


def close_to(got, want, tol: float = 30.0) -> bool:
    return bool(np.all(np.abs(np.asarray(got, float) - np.asarray(want, float)) < tol))


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    d = tmp_path_factory.mktemp("video")
    s = Session(d / "session.mcap")
    for colour in ((220, 30, 30), (30, 200, 40)):
        s.episode(
            {"front": [square_frame(k, colour) for k in range(30)], "wrist": [square_frame(k, colour, 33, 25) for k in range(30)]}
        )
    s.close()
    report = export_video(d / "session.mcap", d / "out")
    return d, report


def test_one_mp4_per_camera_and_episode(demos):
    d, report = demos
    names = sorted(p.name for p in (d / "out").iterdir())
    assert names == [f"session.{c}.ep{e}.mp4" for c in ("front", "wrist") for e in (0, 1)]
    assert {(v["camera"], v["episode"]) for v in report["videos"]} == {(c, e) for c in ("front", "wrist") for e in (0, 1)}
    assert report["videos"][0]["codec"] in ("libx264", "mpeg4")


def test_frames_size_rate_and_content(demos):
    d, _ = demos
    for ep, colour in ((0, (220, 30, 30)), (1, (30, 200, 40))):
        frames, info = decode_mp4(d / "out" / f"session.front.ep{ep}.mp4")
        assert len(frames) == 30
        assert (info["w"], info["h"]) == (W, H) and frames[0].shape == (H, W, 3)
        assert info["rate"] == 10
        assert info["codec"] in ("h264", "mpeg4")
        for k in (0, 12, 29):
            # the square's inside (3 px in from its edges: chroma is subsampled) has its colour, beside it the background
            assert close_to(mean_rgb(frames[k], 2 + k + 3, 16 + 3, SQ - 6), colour), (ep, k)
            assert close_to(mean_rgb(frames[k], 2 + k + SQ + 2, 16 + 3, 4), BG), (ep, k)
            assert close_to(mean_rgb(frames[k], 2 + k + 3, 2, 8), BG), (ep, k)


def test_odd_size_is_padded_to_even(demos):
    d, report = demos
    frames, info = decode_mp4(d / "out" / "session.wrist.ep1.mp4")
    assert (info["w"], info["h"]) == (34, 26) and len(frames) == 30
    assert close_to(mean_rgb(frames[5], 2 + 5 + 3, 16 + 3, 4), (30, 200, 40))


def test_one_episode_one_camera(demos, tmp_path):
    d, _ = demos
    report = export_video(d / "session.mcap", tmp_path, episode=1, camera="front")
    assert [p.name for p in tmp_path.iterdir()] == ["session.front.ep1.mp4"]
    assert report["videos"][0]["frames"] == 30 and report["videos"][0]["fps"] == 10


def test_cli(demos, tmp_path, capsys):
    from tools.cli.main import main

    d, _ = demos
    assert main(["export", "video", str(d / "session.mcap"), "--out", str(tmp_path), "--episode", "0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert sorted(Path(v["path"]).name for v in out["videos"]) == ["session.front.ep0.mp4", "session.wrist.ep0.mp4"]
    assert main(["export", "video", str(d / "session.mcap"), "--episode", "7", "--out", str(tmp_path)]) == 2
    assert "no episode 7" in capsys.readouterr().err


def test_no_camera_channel(tmp_path):
    s = Session(tmp_path / "nocam.mcap")
    s.episode({})
    s.close()
    with pytest.raises(ExportError, match=r"nocam\.mcap: no camera frames: no channel hasten/rig1/follower/camera/<name>"):
        export_video(tmp_path / "nocam.mcap")
    with pytest.raises(ExportError, match="no channel hasten/rig1/follower/camera/top.*cameras recorded: front"):
        s = Session(tmp_path / "front.mcap")
        s.episode({"front": [square_frame(k, (255, 0, 0)) for k in range(3)]})
        s.close()
        export_video(tmp_path / "front.mcap", camera="top")


def test_irregular_frames_name_the_episode(tmp_path):
    s = Session(tmp_path / "gap.mcap")
    s.episode({"front": [square_frame(k, (255, 0, 0)) for k in range(5)]})
    s.episode({"front": [square_frame(k, (255, 0, 0)) for k in range(6)]}, jitter=lambda k: 100_000_000 if k >= 3 else 0)
    s.close()
    with pytest.raises(ExportError, match=r"gap\.mcap: camera front, episode 1: irregular camera frames: interval 200 ms"):
        export_video(tmp_path / "gap.mcap")


# --- side by side ---------------------------------------------------------------------------------

COLOURS = {"playback": (220, 30, 30), "irlc": (30, 200, 40), "i2rlc": (40, 60, 220)}
RESULTS = {
    "task": "flat-erase",
    "speeds": [2, 4],
    "methods": {
        "playback": {"dtw_mm": {"2": 3.1, "4": 9.87}, "rms_force_n": {"2": 4.0, "4": 12.34}},
        "irlc": {"dtw_mm": {"4": 2.5}, "rms_force_n": {"4": 6.5}, "curve_dtw_mm": {}, "protective_stops": []},
        "i2rlc": {"dtw_mm": {"4": 1.25}, "rms_force_n": {"4": 5.75}, "curve_dtw_mm": {}, "protective_stops": []},
    },
}


def refinement(path: Path, camera: bool = True) -> None:
    """A refinement-like run: playback at 2x and 4x, IRLC at 4x (iterations 1, 2), I2RLC at 4x ending early."""
    s = Session(path)

    def run(method, speed, iteration, colour, n):
        s.episode(
            {"front": [square_frame(k, colour) for k in range(n)]} if camera else {}, "playback", method, speed, iteration, n=n
        )

    run("playback", 2, 0, (255, 255, 0), 20)
    run("playback", 4, 0, COLOURS["playback"], 20)
    run("irlc", 4, 1, (255, 255, 0), 20)  # not the final iteration: must not be shown
    run("irlc", 4, 2, COLOURS["irlc"], 20)
    run("i2rlc", 4, 3, COLOURS["i2rlc"], 15)  # a protective stop: its panel holds the last frame
    s.close()


def test_side_by_side(tmp_path):
    refinement(tmp_path / "session.mcap")
    (tmp_path / "results.json").write_text(json.dumps(RESULTS))
    report = export_side_by_side(tmp_path / "session.mcap", tmp_path / "out")
    assert report["speed"] == 4 and report["results"] == str(tmp_path / "results.json")
    assert [p["episode"] for p in report["panels"]] == [1, 3, 4]
    assert report["panels"][0]["caption"] == ["naive playback 4x", "DTW 9.87 mm", "force 12.34 N"]
    assert report["panels"][2]["caption"] == ["I2RLC 4x", "DTW 1.25 mm", "force 5.75 N"]
    path = Path(report["path"])
    assert path.name == "session.front.side-by-side.4x.mp4" and list((tmp_path / "out").iterdir()) == [path]
    frames, info = decode_mp4(path)
    assert len(frames) == 20 and info["rate"] == 10
    assert info["w"] == 3 * W and info["h"] == report["height"] > H and info["h"] % 2 == 0
    for k in (0, 19):
        for i, method in enumerate(("playback", "irlc", "i2rlc")):
            kk = min(k, 14) if method == "i2rlc" else k
            x = i * W + 2 + kk + 3
            assert close_to(mean_rgb(frames[k], x, 16 + 3, SQ - 6), COLOURS[method]), (k, method)
            # the caption strip below the frame: white text where an uncaptioned frame would have nothing
            strip = frames[k][H + 2 :, i * W : (i + 1) * W].astype(float)
            assert strip.max() > 150 and (strip.mean(axis=2) > 128).sum() > 30, (k, method)
            assert strip.mean() < 120  # text on black, not a blank white area


def test_side_by_side_without_results(tmp_path):
    refinement(tmp_path / "session.mcap")
    report = export_side_by_side(tmp_path / "session.mcap", tmp_path, speed=4)
    assert report["results"] is None and "--results" in report["warnings"][0]
    assert report["panels"][1]["caption"] == ["IRLC 4x", "DTW n/a", "force n/a"]
    with pytest.raises(ExportError, match=r"at 2x not all of playback, irlc and i2rlc ran \(speeds with all three: 4x\)"):
        export_side_by_side(tmp_path / "session.mcap", tmp_path, speed=2)


def test_side_by_side_without_frames_says_how_to_get_them(tmp_path):
    refinement(tmp_path / "refine.mcap", camera=False)
    with pytest.raises(ExportError) as exc:
        export_side_by_side(tmp_path / "refine.mcap")
    msg = str(exc.value)
    assert "refine.mcap: no camera frames: no channel hasten/rig1/follower/camera/front" in msg
    assert "camera_rate_hz" in msg and "deploy/sim-refine.toml" in msg
    assert not list(tmp_path.glob("*.mp4"))
