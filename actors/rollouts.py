"""The rollouts actor: noisy executions of a refined reference, each a recorded episode of kind
rollout: the IL dataset (paper §IV-D; core/rollouts.py).

It loads `method`'s final reference at `speed` from a refinement's references.npz and plays `count`
noisy copies of it (drawn in order from `seed`), each through actors/producer.py as one episode,
in the rollouts' sensor sitting. That sitting is not the refinement's: before the first rollout and
after every `calibrate_every` a calibration hold (an episode of kind playback, in no dataset), and
each rollout's reference adapted from the refinement's sitting to the last hold's
(core/refine/sittings.py; the refinement's results.json says where and what its sitting showed).
A restarted actor skips the rollouts it finished (the same draws, from the seed) and holds again
before the next. Writes rollouts.json; it logs each rollout (`rollout`), each hold (`calibration`)
and how many it plans (`planned`), from which the CLI draws progress.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from actors.producer import ReferenceProducer, newest_session
from actors.refine_files import load_reference, load_sitting
from core.config import RolloutParams
from core.refine import CALIBRATION_S, SessionClock, SittingOffset, adapt, calibration_hold, rest_offset
from core.rollouts import RolloutNoise, calibration_playback, noisy_reference, rollout_playback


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
        sitting = load_sitting(references.parent / "results.json", params.method) if params.calibrate_every else None
        if params.calibrate_every and sitting is None:
            self.log("warning", note="the refinement calibrated no sitting: its reference is rolled out as refined")
        hold = None if sitting is None else calibration_hold(sitting[0].pose(0), reference.rate_hz, CALIBRATION_S)
        here: SittingOffset | None = None  # the last hold's
        self.log("planned", task=rig.task, rollouts=params.count)
        block_hold = None  # this block's hold: its place in the sitting's time
        for k in range(params.count):
            noisy = noisy_reference(reference, noise, rng)  # drawn in order whether or not it runs again
            if hold is not None and k % params.calibrate_every == 0:
                block_hold = calibration_playback(clock, speed, k // params.calibrate_every + 1, hold)  # likewise
            playback = rollout_playback(clock, params.method, speed, k + 1, noisy)  # likewise
            if str(k) in self.journal.rows:
                continue
            if block_hold is not None and (k % params.calibrate_every == 0 or here is None):
                # (a restarted actor holds again at its block's hold: the same place in the sitting's time)
                measured = self.execute(hold, block_hold, key=f"calibration-{k}", kind="playback")
                self.journal.finish()
                here = rest_offset(hold, measured.measured)
                self.log("calibration", before=k + 1, offset_mm=[round(1000 * v, 3) for v in here.offset[:3]])
            if here is not None:
                noisy = adapt(noisy, here, sitting[1])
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
