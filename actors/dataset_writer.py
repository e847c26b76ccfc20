"""The dataset writer: the rig's finished rollout episodes, live, into a LeRobot v3.0 dataset.

Subscribes to the pose commands, the follower state, one camera and the episode markers (validated
and counted by its inboxes), feeds them in arrival order to core/dataset_writer.py's EpisodeAssembler
and appends each finished episode to `out` with core/io/lerobot.py's LeRobotAppender (episode-atomic; a
restarted writer continues the numbering). `hasten dataset --format lerobot` replays a recording
through the same code. Logs `episode_written`, `episode_skipped` (a protective stop) and
`episode_failed` (a tick without its state or frame; the writer goes on).
"""

from __future__ import annotations

import time
from pathlib import Path

from actors.runtime import Actor
from core.config import DatasetWriterParams
from core.dataset_writer import EpisodeAssembler, EpisodeError, episode_features
from core.io.lerobot import LeRobotAppender
from core.messages import CameraFrame, Episode, FollowerState, FollowerSteps, PoseCommand, end_of_tick_state
from core.timing import REFERENCE_RATE_HZ  # one episode row per reference tick


class DatasetWriterActor(Actor):
    kind = "dataset_writer"
    announce_when_ready = True  # subscribed before anyone sees it alive (producers start after it)

    def run(self) -> int:
        p: DatasetWriterParams = self.config.actors[self.name].params
        rig = self.config.rig
        out = Path(p.out) if p.out else Path(rig.out_dir) / (self.session_id or "session") / "dataset"
        self.appender = LeRobotAppender(out, fps=REFERENCE_RATE_HZ, camera=p.camera)
        self.assembler = EpisodeAssembler(camera=p.camera, kinds=tuple(p.kinds), source=self.session_id)
        self.written = self.skipped = self.failed = 0
        boxes = [
            self.inbox(self.keys.episodes, Episode, capacity=p.queue),
            self.inbox(self.keys.follower_cmd_pose, PoseCommand, capacity=p.queue),
            self.inbox(
                self.keys.follower_state,
                (FollowerState, FollowerSteps),
                capacity=p.queue,
                keep=lambda m: end_of_tick_state(m) is not None,
            ),
            self.inbox(self.keys.follower_camera(p.camera), CameraFrame, capacity=p.queue),
        ]
        self.announce()
        self.log("writing", out=str(out), episodes=self.appender.episodes, kinds=list(p.kinds), camera=p.camera)
        while not self.stopping.is_set():
            batch = []
            for box in boxes:
                for msg in box.take_all():
                    box.accept()
                    batch.append(msg)
            if not batch:
                time.sleep(0.02)  # pacing an idle poll of four inboxes, no synchronisation
                continue
            # Across keys, the arrival order within a batch is lost: by tick, markers of a tick
            # after its data (a start's first tick is the episode's, an end's is one past its last).
            batch.sort(key=lambda m: (m.header.tick, isinstance(m, Episode) and m.event == "start"))
            for msg in batch:
                self._take(lambda msg=msg: self.assembler.feed(msg))
        self._take(self.assembler.flush)
        self.log("finished", out=str(out), written=self.written, skipped=self.skipped, failed=self.failed)
        return 0

    def _take(self, step) -> None:
        before = len(self.assembler.counts.skipped_stop)
        try:
            done = step()
        except EpisodeError as exc:
            self.failed += 1
            self.log("episode_failed", error=str(exc), failed=self.failed)
            done = getattr(exc, "finished", [])
        for _ in self.assembler.counts.skipped_stop[before:]:
            self.skipped += 1
            self.log("episode_skipped", reason="protective_stop", skipped=self.skipped, written=self.written)
        for f in done:
            if self.appender.origin is None:
                self.appender.origin = f.raw["rotation"][0]
            ep = episode_features(f.raw, self.appender.origin, f.meta)
            try:
                index = self.appender.append(ep, (f.raw["tick"] - f.raw["tick"][0]) / REFERENCE_RATE_HZ)
            except (ValueError, OSError) as exc:  # a gap in its ticks, a frame size not the dataset's, the disk
                self.failed += 1
                self.log("episode_failed", error=f"{exc.__class__.__name__}: {exc}", failed=self.failed)
                continue
            self.written += 1
            self.log(
                "episode_written",
                episode=index,
                frames=len(ep.pose),
                task=f.meta["task"],
                written=self.written,
                skipped=self.skipped,
            )
