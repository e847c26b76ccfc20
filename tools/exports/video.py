"""`hasten export video SESSION.mcap`: a recording's camera frames as mp4 files, one per camera and episode.

Encoded with PyAV (FFmpeg): H.264 through libx264 where the wheel has it, else MPEG-4 part 2; yuv420p,
so a frame of odd width or height is padded to even by repeating its last column / row. The frame
rate is the recording's camera rate, from the frames' sender times (`t_ns`): the median interval,
which every interval of the episode must be within `REGULAR_TOLERANCE` of (a dropped frame or a
stalled camera is refused, naming the episode, rather than played back at the wrong speed). The
video's frame i is the episode's frame i: a lockstep recording's video runs at the rig's simulated
speed, whatever the wall clock did while it was recorded.

A frame belongs to the episode whose ticks hold its header's tick (start.tick <= tick < end.tick;
an unfinished episode: to the end of the recording). Aborted episodes are not exported.

`--side-by-side`: a refinement run's final executions at one speed, naive playback | IRLC | I2RLC
(the paper's supplementary video), in one mp4; the final execution of a method at a speed is its
last episode of kind `playback` at that speed (the last iteration: the one results.json reports).
Each panel carries a caption: method, speed, and the run's DTW (mm) and RMS contact force (N) from
the refinement's results.json (`--results FILE`; by default results.json beside the session or in
its `<task>/` folder, where the scheduler writes it when it records into the demo's run folder).
A panel whose execution ended early (a protective stop) holds its last frame. Refinement launch
files record no frames unless the follower's `camera_rate_hz` is set (deploy/sim-refine.toml
leaves it at 0): such a recording is refused, naming the file and the missing camera channel.
"""

from __future__ import annotations

import argparse
import json
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np

from core.io.mcap import read_recording
from core.messages import CameraFrame
from core.recording import decoded
from tools.cli.common import print_json

CAMERA_INFIX = "/follower/camera/"
REGULAR_TOLERANCE = 0.25  # each frame interval within 25 % of the median one
SIDE_BY_SIDE_METHODS = ("playback", "irlc", "i2rlc")
METHOD_LABELS = {"playback": "naive playback", "irlc": "IRLC", "i2rlc": "I2RLC"}
CRF = "18"  # libx264 quality (lower is better; 23 is its default): robot frames are small


class ExportError(ValueError):
    """A recording that cannot be exported; the message names the file (and the episode)."""


def pick_codec() -> str:
    """libx264 (H.264) where this FFmpeg build has the encoder, else mpeg4."""
    import av

    return "libx264" if "libx264" in av.codecs_available else "mpeg4"


def camera_topics(rec) -> dict[str, str]:
    """camera name -> topic, for every camera channel of the recording."""
    return {s.topic.split(CAMERA_INFIX, 1)[1]: s.topic for s in rec.channels.values() if CAMERA_INFIX in s.topic}


def namespace(rec) -> str:
    for s in rec.channels.values():
        for suffix in ("/episodes", "/follower/state"):
            if s.topic.endswith(suffix):
                return s.topic[: -len(suffix)]
    return "<ns>"


def episode_frames(frames: list[CameraFrame], ep: dict) -> list[CameraFrame]:
    end = ep["end_tick"]
    return [f for f in frames if f.header.tick >= ep["start_tick"] and (end is None or f.header.tick < end)]


def frame_rate(frames: list[CameraFrame], where: str) -> Fraction:
    """The frames' rate from their sender times; ExportError (naming `where`) if they are irregular."""
    if len(frames) < 2:
        raise ExportError(f"{where}: {len(frames)} camera frame(s): the frame rate needs at least 2")
    t = np.array([f.header.t_ns for f in frames], dtype=np.int64)
    dt = np.diff(t)
    period = float(np.median(dt))
    if period <= 0:
        raise ExportError(f"{where}: camera frames' times do not increase (median interval {period:g} ns)")
    bad = np.flatnonzero(np.abs(dt - period) > REGULAR_TOLERANCE * period)
    if bad.size:
        i = int(bad[0])
        raise ExportError(
            f"{where}: irregular camera frames: interval {dt[i] / 1e6:g} ms between frames {i} and {i + 1}"
            f" (tick {frames[i].header.tick} -> {frames[i + 1].header.tick}) vs the median {period / 1e6:g} ms"
            f" ({bad.size} of {dt.size} intervals off by more than {REGULAR_TOLERANCE:.0%})"
        )
    return Fraction(1_000_000_000 / period).limit_denominator(1001)


def to_array(frame: CameraFrame, where: str) -> np.ndarray:
    n = frame.width * frame.height * 3
    if len(frame.rgb) != n:
        raise ExportError(f"{where}: a {frame.width}x{frame.height} frame with {len(frame.rgb)} bytes (want {n})")
    return np.frombuffer(frame.rgb, dtype=np.uint8).reshape(frame.height, frame.width, 3)


def pad_even(img: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return img
    return np.pad(img, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")


def encode_mp4(images, path: Path, fps: Fraction, width: int, height: int) -> str:
    """Write `images` (HxWx3 uint8, even sizes) to `path`; returns the codec used."""
    import av

    codec = pick_codec()
    with av.open(str(path), mode="w", format="mp4") as container:
        stream = container.add_stream(codec, rate=fps)
        stream.width, stream.height = width, height
        stream.pix_fmt = "yuv420p"
        stream.time_base = Fraction(1) / fps
        if codec == "libx264":
            stream.options = {"crf": CRF}
        else:
            stream.bit_rate = max(400_000, width * height * 8 * int(fps))
        for i, img in enumerate(images):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            frame.pts = i
            container.mux(stream.encode(frame))
        container.mux(stream.encode(None))
    return codec


def _read(src: Path):
    try:
        return read_recording(src, keep_messages=True)
    except FileNotFoundError:
        raise ExportError(f"{src}: no such file") from None


def _no_camera(src: Path, rec, camera: str | None) -> ExportError:
    topic = f"{namespace(rec)}{CAMERA_INFIX}{camera or '<name>'}"
    have = sorted(camera_topics(rec))
    return ExportError(
        f"{src}: no camera frames: no channel {topic}"
        + (f" (cameras recorded: {', '.join(have)})" if have else "")
        + ". The follower publishes frames only with camera_rate_hz > 0: set camera_rate_hz (e.g. 10) under"
        " [actors.follower] of the launch file (deploy/sim-refine.toml leaves it at 0) and record again"
    )


def _cameras(src: Path, rec, camera: str | None) -> dict[str, list[CameraFrame]]:
    topics = camera_topics(rec)
    if camera is not None:
        topics = {camera: topics[camera]} if camera in topics else {}
    out = {name: decoded(rec.topic(topic), CameraFrame) for name, topic in sorted(topics.items())}
    out = {name: frames for name, frames in out.items() if frames}
    if not out:
        raise _no_camera(src, rec, camera)
    return out


def export_video(
    src: str | Path, out_dir: str | Path | None = None, episode: int | None = None, camera: str | None = None
) -> dict:
    """One mp4 per (camera, episode): `<out_dir>/<stem>.<camera>.ep<N>.mp4` (out_dir: the session's folder)."""
    src = Path(src)
    rec = _read(src)
    out = Path(out_dir) if out_dir is not None else src.parent
    cams = _cameras(src, rec, camera)
    episodes = [e for e in rec.episodes if episode is None or e["episode"] == episode]
    if not episodes:
        have = ", ".join(str(e["episode"]) for e in rec.episodes) or "none"
        what = f"no episode {episode}" if episode is not None else "no episodes"
        raise ExportError(f"{src}: {what} (finished or unfinished, not aborted: {have})")
    out.mkdir(parents=True, exist_ok=True)
    written, skipped = [], []
    for name, frames in cams.items():
        for ep in episodes:
            where = f"{src}: camera {name}, episode {ep['episode']}"
            mine = episode_frames(frames, ep)
            if not mine:
                if episode is not None:
                    raise ExportError(f"{where}: no camera frames in the episode's ticks")
                skipped.append({"camera": name, "episode": ep["episode"], "reason": "no frames"})
                continue
            fps = frame_rate(mine, where)
            size = {(f.width, f.height) for f in mine}
            if len(size) != 1:
                raise ExportError(f"{where}: frames of several sizes {sorted(size)}")
            w, h = next(iter(size))
            path = out / f"{src.stem}.{name}.ep{ep['episode']}.mp4"
            images = (pad_even(to_array(f, where)) for f in mine)
            codec = encode_mp4(images, path, fps, w + w % 2, h + h % 2)
            written.append(
                {
                    "path": str(path),
                    "camera": name,
                    "episode": ep["episode"],
                    "kind": ep["kind"],
                    "method": ep["method"],
                    "speed": ep["speed"],
                    "iteration": ep["iteration"],
                    "frames": len(mine),
                    "fps": float(fps),
                    "width": w + w % 2,
                    "height": h + h % 2,
                    "codec": codec,
                }
            )
    return {"input": str(src), "videos": written, "skipped": skipped}


# --- side by side ---------------------------------------------------------------------------------


def find_results(src: Path, task: str) -> Path | None:
    for p in (src.parent / "results.json", src.parent / task / "results.json"):
        if p.is_file():
            return p
    return None


def caption(method: str, speed: int, results: dict | None) -> list[str]:
    """The panel's caption lines: method and speed, DTW, RMS contact force (n/a where results.json has none)."""
    line1 = f"{METHOD_LABELS.get(method, method)} {speed}x"
    if results is None:
        return [line1, "DTW n/a", "force n/a"]
    m = results.get("methods", {}).get(method, {})
    dtw = m.get("dtw_mm", {}).get(str(speed))
    force = m.get("rms_force_n", {}).get(str(speed))
    stopped = any(s.get("speed") == speed for s in m.get("protective_stops", []))
    return [
        line1,
        f"DTW {dtw:.2f} mm" if dtw is not None else "DTW n/a",
        f"force {force:.2f} N" if force is not None else ("force n/a (stop)" if stopped else "force n/a"),
    ]


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def caption_strip(lines: list[str], width: int) -> np.ndarray:
    """A black strip of `width` with the lines in white, as an HxWx3 array: the font as large as fits
    (up to width / 12), down to 8 px, below which a narrow panel clips its text."""
    from PIL import Image, ImageDraw

    size = max(8, width // 12)
    font = _font(size)
    while size > 8 and max(font.getlength(line) for line in lines) > width - 4:
        size -= 1
        font = _font(size)
    pad = max(2, size // 4)
    height = pad + len(lines) * (size + pad)
    img = Image.new("RGB", (width, height), (0, 0, 0))
    draw = ImageDraw.Draw(img)
    for i, line in enumerate(lines):
        draw.text((2, pad + i * (size + pad)), line, fill=(255, 255, 255), font=font)
    return np.asarray(img)


def export_side_by_side(
    src: str | Path,
    out_dir: str | Path | None = None,
    camera: str | None = None,
    speed: int | None = None,
    results_path: str | Path | None = None,
) -> dict:
    """`<out_dir>/<stem>.<camera>.side-by-side.<speed>x.mp4`: playback | IRLC | I2RLC, captioned."""
    src = Path(src)
    rec = _read(src)
    runs = [e for e in rec.episodes if e["kind"] == "playback" and e["method"] in SIDE_BY_SIDE_METHODS]
    if not runs:
        raise ExportError(f"{src}: no refinement run: no episodes of kind playback with method playback / irlc / i2rlc")
    by_speed: dict[int, set[str]] = {}
    for e in runs:
        by_speed.setdefault(e["speed"], set()).add(e["method"])
    complete = sorted(n for n, ms in by_speed.items() if ms == set(SIDE_BY_SIDE_METHODS))
    if speed is None:
        if not complete:
            raise ExportError(f"{src}: no speed at which all of playback, irlc and i2rlc ran ({by_speed})")
        speed = complete[-1]
    elif speed not in complete:
        have = ", ".join(f"{n}x" for n in complete) or "none"
        raise ExportError(f"{src}: at {speed}x not all of playback, irlc and i2rlc ran (speeds with all three: {have})")
    cams = _cameras(src, rec, camera or "front")
    name, frames = next(iter(cams.items()))
    task = runs[0]["task"]
    rpath = Path(results_path) if results_path is not None else find_results(src, task)
    results = None
    warnings = []
    if rpath is not None:
        try:
            results = json.loads(rpath.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ExportError(f"{rpath}: cannot read the refinement's results ({exc})") from None
        if results.get("task") not in (None, task):
            warnings.append(f"{rpath} is of task {results.get('task')!r}, the recording of {task!r}")
    else:
        warnings.append(
            f"no results.json beside {src} (nor in {src.parent / task}/): captions without DTW and force;"
            " pass --results runs/<demo>/<task>/results.json"
        )
    panels = []
    for method in SIDE_BY_SIDE_METHODS:
        ep = [e for e in runs if e["method"] == method and e["speed"] == speed][-1]  # the final execution
        where = f"{src}: camera {name}, episode {ep['episode']} ({method} {speed}x)"
        mine = episode_frames(frames, ep)
        if not mine:
            raise _no_camera(src, rec, name) if not frames else ExportError(f"{where}: no camera frames in its ticks")
        fps = frame_rate(mine, where)
        panels.append({"method": method, "episode": ep, "frames": mine, "fps": fps, "where": where})
    fps = panels[0]["fps"]
    for p in panels[1:]:
        if abs(float(p["fps"]) - float(fps)) > 1e-6 * float(fps):
            raise ExportError(f"{p['where']}: camera at {float(p['fps']):g} fps, the playback's at {float(fps):g} fps")
    w, h = panels[0]["frames"][0].width, panels[0]["frames"][0].height
    for p in panels:
        sizes = {(f.width, f.height) for f in p["frames"]}
        if sizes != {(w, h)}:
            raise ExportError(f"{p['where']}: frames of size {sorted(sizes)}, the playback's {w}x{h}")
        p["caption"] = caption(p["method"], speed, results)
        p["strip"] = caption_strip(p["caption"], w)
    n = max(len(p["frames"]) for p in panels)

    def composite():
        for i in range(n):
            cols = []
            for p in panels:
                f = p["frames"][min(i, len(p["frames"]) - 1)]  # an execution that stopped early holds its last frame
                cols.append(np.concatenate([to_array(f, p["where"]), p["strip"]], axis=0))
            yield pad_even(np.concatenate(cols, axis=1))

    out = Path(out_dir) if out_dir is not None else src.parent
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{src.stem}.{name}.side-by-side.{speed}x.mp4"
    width, height = 3 * w, h + panels[0]["strip"].shape[0]
    codec = encode_mp4(composite(), path, fps, width + width % 2, height + height % 2)
    return {
        "input": str(src),
        "path": str(path),
        "camera": name,
        "speed": speed,
        "results": str(rpath) if rpath is not None else None,
        "frames": n,
        "fps": float(fps),
        "width": width + width % 2,
        "height": height + height % 2,
        "codec": codec,
        "panels": [
            {"method": p["method"], "episode": p["episode"]["episode"], "frames": len(p["frames"]), "caption": p["caption"]}
            for p in panels
        ],
        "warnings": warnings,
    }


# --- CLI ------------------------------------------------------------------------------------------


def add_parser(subparsers, json_help: str) -> argparse.ArgumentParser:
    """`video` on the `hasten export` group's subparsers."""
    p = subparsers.add_parser(
        "video",
        help="camera frames as mp4 (H.264), one per camera and episode; --side-by-side: playback | IRLC | I2RLC",
        description=__doc__.split("\n\n", 1)[0],
    )
    p.add_argument("file", help="the session MCAP (runs/<id>/session.mcap; later parts session.N.mcap are read too)")
    p.add_argument("--out", help="folder to write into (default: the session's)")
    p.add_argument("--episode", type=int, help="only this episode (default: every episode with frames)")
    p.add_argument("--camera", help="only this camera (default: every camera; --side-by-side: front)")
    p.add_argument("--side-by-side", action="store_true", help="a refinement run's final executions in one captioned mp4")
    p.add_argument("--speed", type=int, help="--side-by-side: the speed (default: the highest all three methods ran)")
    p.add_argument("--results", help="--side-by-side: the refinement's results.json (default: beside the session)")
    p.add_argument("--json", action="store_true", help=json_help)
    p.set_defaults(func=cmd_export_video)
    return p


def cmd_export_video(args: argparse.Namespace) -> int:
    # ExportError (a ValueError) reaches hasten's main: the message on stderr, exit 2
    if args.side_by_side:
        if args.episode is not None:
            raise ExportError("--episode and --side-by-side: the side-by-side picks its episodes itself")
        report = export_side_by_side(args.file, args.out, args.camera, args.speed, args.results)
    else:
        report = export_video(args.file, args.out, args.episode, args.camera)
    if args.json:
        print_json(report)
        return 0
    if args.side_by_side:
        for w in report["warnings"]:
            print(f"warning: {w}", file=sys.stderr)
        print(f"{report['path']}: {report['frames']} frames at {report['fps']:g} fps, {report['codec']}", file=sys.stdout)
        for p in report["panels"]:
            print(f"  episode {p['episode']:>4}  {' | '.join(p['caption'])}", file=sys.stdout)
        return 0
    for v in report["videos"]:
        print(f"{v['path']}: {v['frames']} frames at {v['fps']:g} fps, {v['width']}x{v['height']}, {v['codec']}", file=sys.stdout)
    for s in report["skipped"]:
        print(f"  skipped camera {s['camera']} episode {s['episode']}: {s['reason']}", file=sys.stdout)
    return 0
