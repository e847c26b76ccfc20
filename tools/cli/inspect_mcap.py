"""`hasten inspect FILE.mcap`: channels (topic, count, rate), episodes, aborted episodes, and the
recording's parts (a restarted recorder writes one more) with whether each was finished. Reads with
the streaming reader (core/io/mcap.py), so a part without a footer (a killed recorder) yields
every complete message."""

from __future__ import annotations

from pathlib import Path

from core.io.mcap import read_recording


def inspect_report(path: str | Path) -> dict:
    rec = read_recording(path)
    return {
        "channels": [
            {"topic": c.topic, "count": c.count, "rate_hz": round(c.rate_hz, 3)}
            for c in sorted(rec.channels.values(), key=lambda c: c.topic)
        ],
        "episodes": rec.episodes,
        "aborted": rec.aborted,
        "truncated": rec.truncated,
        "parts": rec.parts,
    }
