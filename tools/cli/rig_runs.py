"""Supervisor runs of the deploy configs, as `hasten demo` and `hasten demo --with-policy` chain them:
a teleoperated demonstration (sim-teleop.toml) refined over the actors (sim-refine.toml), and the IL
pipeline's rollouts (sim-rollouts.toml)."""

from __future__ import annotations

import sys
from pathlib import Path

from core.config import SchedulerParams
from core.tasks import format_offset
from tools.cli.progress import LogProgress

ROOT_DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


# The simulated plant every rig of this process runs on (`use_profile`): --set items for rig.profile
# and rig.plant, put before each run's own overrides; and the port of each rig's router (0: a free
# one, so that runs share a machine with other rigs of the same configs).
_PROFILE_SETS: list[str] = []
_ROUTER_PORT: list[int | None] = [0]


def use_profile(name: str, plant: list[str], extra: list[str] = (), router_port: int | None = 0) -> None:
    """Every later `run_rig` runs on rig profile `name` with `plant` overrides (KEY=VALUE, TOML), the
    `extra` --set items (a sweep point's namespace) and its router on `router_port` (0: a free one;
    None: the config's)."""
    _PROFILE_SETS[:] = [f'rig.profile="{name}"', *(f"rig.plant.{item}" for item in plant), *extra]
    _ROUTER_PORT[0] = router_port


def run_rig(config_path: Path, sets: list[str], out: Path, label: str) -> int:
    """One supervisor run of a deploy config with overrides, its actors' logs under out/logs/."""
    from actors.supervisor import Supervisor
    from core.config import load_config, parse_set
    from tools.cli.common import router_port_set

    sets = [*_PROFILE_SETS, *sets]
    if _ROUTER_PORT[0] is not None:
        sets.append(router_port_set(str(config_path), _ROUTER_PORT[0]))
    log = out / "logs" / f"{label.replace(' ', '-')}-{config_path.stem}.jsonl"
    print(f"[{label}] {config_path.name} (actor logs: {log})", flush=True)
    config = load_config(config_path, parse_set(sets))
    extra = [x for item in sets for x in ("--set", item)]
    supervisor = Supervisor(config, None, out.name, extra, log_path=log)
    with LogProgress(log, label):  # the producer's playbacks, from its log lines
        code = supervisor.run()
    if supervisor.interrupted:  # Ctrl-C ends the whole command, not just this stage (its actors stopped)
        raise KeyboardInterrupt(f"{label}: {config_path.name} stopped by {supervisor.interrupted}")
    if code != 0:
        print(f"hasten: {config_path.name} for {label} failed (exit {code}); see {log}", file=sys.stderr)
    return code


def record_and_refine(
    task: str, task_dir: Path, demo_mcap: Path, out: Path, speeds: list[int], iters: int, gain: float,
    offset: tuple[float, float] = (0.0, 0.0), methods: tuple[str, ...] = SchedulerParams.methods, label: str = "",
    bound_shape: str = SchedulerParams.bound_shape, record: bool = True,
) -> int:  # fmt: skip
    """A teleoperated demonstration (sim-teleop.toml) refined over the actors (sim-refine.toml);
    `record=False` refines the demonstration already at `demo_mcap` (another method on the same one)."""
    task_dir.mkdir(parents=True, exist_ok=True)
    rig = [f'rig.task="{task}"', f"rig.offset={format_offset(offset)}"]
    methods_toml = "[" + ", ".join(f'"{m}"' for m in methods) + "]"
    runs = [
        (ROOT_DEPLOY / "sim-teleop.toml", [*rig, f'actors.recorder.path="{demo_mcap}"']),
        (
            ROOT_DEPLOY / "sim-refine.toml",
            [
                *rig,
                f'actors.recorder.path="{task_dir / "refine.mcap"}"',
                f'actors.scheduler.session="{demo_mcap}"',
                f'actors.scheduler.out="{task_dir}"',
                "actors.scheduler.speeds=[" + ", ".join(str(n) for n in speeds) + "]",
                f"actors.scheduler.iterations={iters}",
                f"actors.scheduler.gain={gain}",
                f"actors.scheduler.methods={methods_toml}",
                f'actors.scheduler.bound_shape="{bound_shape}"',
            ],
        ),
    ]
    if not record:
        if not demo_mcap.exists():
            raise FileNotFoundError(f"{demo_mcap}: no demonstration to refine")
        runs = runs[1:]
    for config_path, sets in runs:
        code = run_rig(config_path, sets, out, label or task)
        if code != 0:
            return code
    from tools.cli.plots import write_plots  # matplotlib loads only when a refinement has ended

    write_plots(task_dir)
    print((task_dir / "table.md").read_text(), flush=True)
    return 0
