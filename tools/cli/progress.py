"""A producer's progress bar, drawn by the command from what the actors write: their JSON log lines.

The refinement scheduler logs `planned` (how many playbacks) and one `iteration` per playback; the
rollouts actor `planned` (how many rollouts) and one `rollout` each. `LogProgress` follows the log
file a supervisor run writes and draws one bar per run, so that no actor draws on a terminal.
"""

from __future__ import annotations

import json
import sys
import threading
from pathlib import Path
from typing import TextIO

POLL_S = 0.2
STEPS = {"iteration", "rollout"}  # one playback of the producer each


class LogProgress:
    """Within `with LogProgress(log, label):`, a bar of the producer's playbacks in `log`, read from
    the file's end at entry (earlier runs appended to it are not this one)."""

    def __init__(self, log: Path, label: str, stream: TextIO | None = None) -> None:
        self.log = log
        self.label = label
        self.stream = stream or sys.stdout
        self.total = 0
        self.done = 0
        self._stop = threading.Event()
        self._offset = log.stat().st_size if log.exists() else 0
        self._thread = threading.Thread(target=self._follow, name="progress", daemon=True)
        self._drawn = False

    def __enter__(self) -> LogProgress:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self._read()  # the last lines
        if self._drawn:
            print(file=self.stream, flush=True)

    def _follow(self) -> None:
        while not self._stop.wait(POLL_S):
            self._read()

    def _read(self) -> None:
        if not self.log.exists():
            return
        with open(self.log) as f:
            f.seek(self._offset)
            chunk = f.read()
        complete, _, _ = chunk.rpartition("\n")  # a line still being written waits for the next read
        if not complete:
            return
        self._offset += len(complete.encode()) + 1
        for text in complete.splitlines():
            try:
                line = json.loads(text)
            except json.JSONDecodeError:
                continue  # not an actor's line (a library's, say)
            if isinstance(line, dict):
                self._on(line)

    def _on(self, line: dict) -> None:
        event = line.get("event")
        if event == "planned":
            self.total = int(line.get("playbacks") or line.get("rollouts") or 0)
        elif event in STEPS:
            self.done += 1
            self._draw(line)

    def _draw(self, line: dict) -> None:
        total = max(self.total, self.done)
        bar = "#" * int(30 * self.done / total) if total else ""
        if line.get("event") == "iteration":
            method, speed, it = line.get("method", ""), line.get("speed", ""), line.get("iteration", "")
            what = f"{method:>8} {speed}x it {it:<2} DTW {line.get('dtw_mm', 0):6.3f} mm"
        else:
            what = f"rollout {line.get('rollout', '')}" + ("  PROTECTIVE STOP" if line.get("protective_stop") else "")
        print(f"\r[{self.label}] {bar:<30} {self.done:>4}/{total}  {what}", end="", file=self.stream, flush=True)
        self._drawn = True
