"""A reference producer's run journal: its tick and episode counters and the episode in progress.

Saved atomically before every episode starts, so a producer killed at any moment and restarted
within the same launch continues the same clock (its ticks, hence its commands' `t_ns`, never go
back, so episode windows never overlap), continues the episode numbering, and knows which episode
it left unfinished (to abort it and run it again). Rows of finished work (a rollout's summary) can
be kept with it. A journal of another launch is a fresh start.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path


@dataclass(frozen=True)
class OpenEpisode:
    episode: int
    first_tick: int
    ticks: int  # ticks allocated to it: first_tick .. first_tick + ticks - 1
    key: str  # what it executes (a reference digest, a rollout number)


class RunJournal:
    def __init__(self, path: str | Path, launch: str) -> None:
        self.path = Path(path)
        self.launch = launch
        self.next_tick = 0
        self.next_episode = 0
        self.open: OpenEpisode | None = None
        self.rows: dict[str, dict] = {}
        self.resumed = False
        if launch and self.path.exists():
            data = json.loads(self.path.read_text())
            if data.get("launch") == launch:
                self.next_tick = int(data["next_tick"])
                self.next_episode = int(data["next_episode"])
                self.open = OpenEpisode(**data["open"]) if data.get("open") else None
                self.rows = dict(data.get("rows", {}))
                self.resumed = True

    def begin(self, ticks: int, key: str) -> OpenEpisode:
        """Allocate the next episode id and `ticks` ticks for it; on disk before it starts."""
        ep = OpenEpisode(self.next_episode, self.next_tick, ticks, key)
        self.next_episode += 1
        self.next_tick += ticks
        self.open = ep
        self._save()
        return ep

    def finish(self, row_key: str | None = None, row: dict | None = None) -> None:
        """The open episode is complete (and here is its row, if it has one)."""
        self.open = None
        if row_key is not None:
            self.rows[row_key] = row or {}
        self._save()

    def _save(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        data = {
            "launch": self.launch,
            "next_tick": self.next_tick,
            "next_episode": self.next_episode,
            "open": asdict(self.open) if self.open else None,
            "rows": self.rows,
        }
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(data))
        os.replace(tmp, self.path)
