"""Where the naive playback's error lies in frequency, without any method: the demonstration's
reference played at `--speed` on the rig plant (demonstration d on plant seed d, as the bench), its
position error to the demonstration's path, and the frequency below which 99 % of that error's energy
lies (the sum over the three axes of its one-sided power spectrum, the mean removed).

    python -m tools.studies.error_spectrum --task peg-in-hole --speed 15 --demos 0,1,8

It is what LIRLC's learning filter (`LeadConfig.learn_below_hz`, 5 Hz) was set from (docs/refinement.md).
"""

from __future__ import annotations

import argparse

import numpy as np

from core.sim.scenes import TASKS


def energy_below(error: np.ndarray, rate_hz: float, fraction: float = 0.99) -> float:
    """The frequency (Hz) below which `fraction` of the (n, 3) `error`'s energy lies."""
    e = np.asarray(error, float) - np.mean(error, axis=0)
    power = (np.abs(np.fft.rfft(e, axis=0)) ** 2).sum(axis=1)
    freqs = np.fft.rfftfreq(len(e), 1.0 / rate_hz)
    cumulative = np.cumsum(power) / power.sum()
    return float(freqs[int(np.searchsorted(cumulative, fraction))])


def naive_error_cutoff(task: str, speed: float, demo_index: int, profile_name: str = "rig") -> tuple[float, float]:
    """(99 % energy frequency in Hz, RMS error in mm) of demonstration `demo_index`'s naive playback."""
    from tools.studies.methods import demonstration_on_plant

    follower, demo, _, _ = demonstration_on_plant(task, demo_index, profile_name)
    desired, reference = demo.at_speed(speed)
    played = follower.execute(reference)
    n = min(len(played.measured), len(desired))
    error = played.measured.positions[:n] - desired.positions[:n]
    rms_mm = float(np.sqrt((error**2).sum(axis=1).mean()) * 1000)
    return energy_below(error, reference.rate_hz), rms_mm


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", choices=TASKS, default="flat-erase")
    ap.add_argument("--speed", type=float, default=10)
    ap.add_argument("--demos", default="0,1,8", help="demonstrations (operator and plant seeds), comma-separated")
    args = ap.parse_args(argv)
    print(f"{args.task}, naive playback at {args.speed:g}x: demonstration, 99 % of the error's energy below, RMS error")
    for d in (int(x) for x in args.demos.split(",")):
        hz, rms = naive_error_cutoff(args.task, args.speed, d)
        print(f"  demo {d}: {hz:.2f} Hz, {rms:.2f} mm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
