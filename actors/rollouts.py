"""The rollouts actor: noisy executions of a refined reference, each a recorded episode of kind
rollout: the IL dataset (paper §IV-D; core/rollouts.py).

It loads `method`'s final reference at `speed` from a refinement's references.npz and plays `count`
noisy copies of it (drawn in order from `seed`), each through actors/producer.py as one episode,
in the rollouts' sensor sitting. A restarted actor skips the rollouts it finished (the same draws,
from the seed). Writes rollouts.json; it logs each rollout (`rollout`) and how many it plans
(`planned`), from which the CLI draws progress.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from actors.producer import ReferenceProducer, newest_session
from actors.refine_files import load_reference
from core.config import RolloutParams
from core.refine import SessionClock
from core.rollouts import RolloutNoise, noisy_reference, rollout_playback


class RolloutsActor(ReferenceProducer):
    kind = "rollouts"
    episode_kind = "rollout"

    def run(self) -> int:
        params: RolloutParams = self.config.actors[self.name].params
        rig = self.config.rig
        if params.references:
            references = Path(params.references)
        else:
            session = Path(params.session) if params.session else newest_session(rig.out_dir, rig.task, exclude=self.session_id)
            references = session.parent / rig.task / "references.npz"
        reference, speed = load_reference(references, params.method, params.speed)
        out = Path(params.out) if params.out else references.parent
        out.mkdir(parents=True, exist_ok=True)
        self.log("rollouts", references=str(references), method=params.method, speed=speed, count=params.count)
        self.connect(params.wait_for, params.start_timeout_s, out / "rollouts-journal.json")
        noise = RolloutNoise(params.noise_m, params.noise_rad, params.noise_cutoff_hz, params.start_noise_m, params.fade_fraction)
        clock = SessionClock(rig.rig_profile().ft.reset_duration_s)
        rng = np.random.default_rng(params.seed)
        self.done_keys = {f"rollout-{k}" for k in self.journal.rows}
        self.resume()
        self.log("planned", task=rig.task, rollouts=params.count)
        for k in range(params.count):
            noisy = noisy_reference(reference, noise, rng)  # drawn in order whether or not it runs again
            playback = rollout_playback(clock, params.method, speed, k + 1, noisy)  # likewise
            if str(k) in self.journal.rows:
                continue
            ex = self.execute(noisy, playback, key=f"rollout-{k}")
            row = {
                "rollout": k + 1,
                **(ex.outcome or {}),
                "protective_stop": ex.protective_stop,
                "peak_force_n": round(ex.peak_force_n, 3),
            }
            self.journal.finish(str(k), row)
            self.log("rollout", **row)
        summary = [self.journal.rows[str(k)] for k in range(params.count)]
        (out / "rollouts.json").write_text(
            json.dumps({"task": rig.task, "method": params.method, "speed": speed, "rollouts": summary}, indent=1)
        )
        self.log("done", out=str(out), stream=self.stream_profile)
        return 0
