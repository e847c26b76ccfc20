"""Supervisor configs (TOML): the rig, Zenoh, the supervisor, and each actor's parameters.

Everything is validated before anything starts: an unknown key, a missing field, a wrong type or a
bad value raises `ConfigError` naming the file and the key (`deploy/x.toml: actors.follower.rate_hz:
expected a number, got 'fast'`).
"""

from __future__ import annotations

import types
import typing
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any

import tomllib

from core.keys import validate_namespace
from core.safety import FeedbackLimits, SafetyLimits
from core.sim.scenes import TASKS


class ConfigError(ValueError):
    pass


@dataclass(frozen=True)
class RigConfig:
    namespace: str = "hasten/rig1"
    clock: str = "realtime"  # realtime | lockstep (simulation only)
    task: str = "flat-erase"
    offset: tuple[float, float] = (0.0, 0.0)
    out_dir: str = "runs"


@dataclass(frozen=True)
class ZenohConfig:
    mode: str = "peer"  # peer | client
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = False
    # Endpoint of a router the supervisor runs itself ("" = none); actors connect to it.
    embedded_router: str = ""
    router_host: str = ""  # on a multi-host rig, the host whose supervisor runs it ("" = any)


@dataclass(frozen=True)
class SupervisorConfig:
    exit_with: str = ""  # stop the rig when this actor exits cleanly (e.g. the leader after a demo)
    stop_timeout_s: float = 3.0
    poll_s: float = 0.1


@dataclass(frozen=True)
class FollowerParams:
    backend: str = "sim"  # sim | ur_rtde
    source: str = "leader"  # which stream it obeys: leader (joints) | pose (cmd/pose)
    rate_hz: float = 500.0
    camera_rate_hz: float = 0.0
    camera_width: int = 160
    camera_height: int = 120
    camera: str = "front"
    robot_ip: str = ""  # ur_rtde
    tcp_z_m: float = 0.08  # ur_rtde: flange -> TCP of the real tool, along the flange z axis
    ft_noise_n: float = 1.0
    safety: SafetyLimits = field(default_factory=SafetyLimits)


@dataclass(frozen=True)
class LeaderParams:
    backend: str = "sim"  # sim | dynamixel
    rate_hz: float = 50.0
    force_feedback_gain: float = 0.3  # K_f
    feedback: FeedbackLimits = field(default_factory=FeedbackLimits)  # [actors.<leader>.feedback]
    operator_stiffness_n_per_m: float = 2000.0  # how much the simulated hand yields to feedback
    wait_for: tuple[str, ...] = ("follower",)  # actors whose liveliness must be seen before starting
    start_timeout_s: float = 30.0
    # dynamixel backend
    port: str = ""
    baudrate: int = 4_000_000
    ids: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    offsets: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    signs: tuple[int, ...] = (1, 1, 1, 1, 1, 1)


@dataclass(frozen=True)
class RecorderParams:
    flush_s: float = 1.0
    queue: int = 16384
    path: str = ""  # the MCAP to write ("" = <rig.out_dir>/<session>/session.mcap)


@dataclass(frozen=True)
class SchedulerParams:
    session: str = ""  # the demonstration's session MCAP ("" = the newest under rig.out_dir)
    episode: int = 0
    speeds: tuple[int, ...] = (2, 3, 4, 5, 6, 7, 8, 9, 10)
    iterations: int = 3  # I
    gain: float = 0.4  # l
    max_deviation_m: float = 0.03  # bound on a refined reference's distance from the demo's (0: none)
    max_deviation_rad: float = 0.3
    out: str = ""  # results folder ("" = next to the session: <session dir>/<task>/)
    wait_for: tuple[str, ...] = ("follower",)
    start_timeout_s: float = 60.0
    methods: tuple[str, ...] = ("playback", "irlc", "i2rlc")
    # mode "rollouts": noisy executions of a refined reference, the IL dataset (core/rollouts.py)
    mode: str = "refine"  # refine | rollouts
    references: str = ""  # references.npz of a refinement ("" = <session dir>/<task>/references.npz)
    method: str = "i2rlc"
    rollout_speed: int = 0  # 0 = the highest speed refined
    rollouts: int = 30
    noise_m: float = 0.002
    noise_rad: float = 0.01
    noise_cutoff_hz: float = 2.0
    start_noise_m: float = 0.0
    fade_fraction: float = 0.3
    seed: int = 0


@dataclass(frozen=True)
class PolicyParams:
    checkpoint: str = ""  # policy.pt from `hasten train`
    mode: str = "ensemble"  # ensemble | queue
    ensemble_m: float = 0.01  # temporal ensembling w_i = exp(-m i)
    n_action_steps: int = 0  # queue mode: actions per query (0 = the whole chunk)
    duration_s: float = 0.0  # how long to run (0 = the training episodes' length + 0.2 s)
    camera: str = "front"
    start_offset: tuple[float, float] = (0.0, 0.0)  # lockstep sim: start pose offset from the demo's, m
    max_obs_age_s: float = 0.1  # realtime: older observations stop the stream (the follower holds)
    out: str = ""  # write the run's report (ticks, outcome, rejections) here
    wait_for: tuple[str, ...] = ("follower",)
    start_timeout_s: float = 60.0


PARAMS_BY_KIND = {
    "follower": FollowerParams,
    "leader": LeaderParams,
    "recorder": RecorderParams,
    "scheduler": SchedulerParams,
    "policy": PolicyParams,
}
RESTART_POLICIES = ("never", "on-failure", "always")


@dataclass(frozen=True)
class ActorCommon:
    """Keys every [actors.<name>] table may carry besides `kind` and the kind's parameters."""

    host: str = "local"
    restart: str = "on-failure"  # never | on-failure | always
    max_restarts: int = 5
    backoff_s: float = 0.5  # doubled after each restart


@dataclass(frozen=True)
class ActorConfig:
    name: str
    kind: str
    params: Any
    common: ActorCommon


@dataclass(frozen=True)
class LaunchConfig:
    path: Path
    rig: RigConfig
    zenoh: ZenohConfig
    supervisor: SupervisorConfig
    actors: dict[str, ActorConfig]

    def actors_on(self, host: str | None) -> list[ActorConfig]:
        return [a for a in self.actors.values() if host is None or a.common.host == host]


def _coerce(value: Any, hint: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if isinstance(hint, type) and hasattr(hint, "__dataclass_fields__"):
        return _build(hint, value, where)
    if isinstance(hint, types.UnionType):
        raise ConfigError(f"{where}: unsupported type {hint}")
    return value


def _build(cls: type, table: Any, where: str) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table, got {table!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(table) - names)
    if unknown:
        raise ConfigError(f"{where}.{unknown[0]}: unknown key (known: {', '.join(sorted(names))})")
    kwargs = {}
    for f in fields(cls):
        if f.name in table:
            kwargs[f.name] = _coerce(table[f.name], hints[f.name], f"{where}.{f.name}")
        elif f.default is MISSING and f.default_factory is MISSING:
            raise ConfigError(f"{where}.{f.name}: missing")
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _choice(value: str, choices: tuple[str, ...], where: str) -> None:
    if value not in choices:
        raise ConfigError(f"{where}: {value!r} is not one of {', '.join(choices)}")


def parse_config(data: dict, path: Path) -> LaunchConfig:
    p = str(path)
    known = {"rig", "zenoh", "supervisor", "actors"}
    for key in data:
        if key not in known:
            raise ConfigError(f"{p}: {key}: unknown section (known: {', '.join(sorted(known))})")
    rig = _build(RigConfig, data.get("rig", {}), f"{p}: rig")
    try:
        validate_namespace(rig.namespace)
    except ValueError as exc:
        raise ConfigError(f"{p}: rig.namespace: {exc}") from None
    _choice(rig.clock, ("realtime", "lockstep"), f"{p}: rig.clock")
    _choice(rig.task, TASKS, f"{p}: rig.task")
    zen = _build(ZenohConfig, data.get("zenoh", {}), f"{p}: zenoh")
    _choice(zen.mode, ("peer", "client"), f"{p}: zenoh.mode")
    sup = _build(SupervisorConfig, data.get("supervisor", {}), f"{p}: supervisor")
    actors_table = data.get("actors", {})
    if not isinstance(actors_table, dict) or not actors_table:
        raise ConfigError(f"{p}: actors: at least one [actors.<name>] table is required")
    actors = {}
    for name, table in actors_table.items():
        where = f"{p}: actors.{name}"
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: expected a table")
        kind = table.get("kind")
        if kind not in PARAMS_BY_KIND:
            raise ConfigError(f"{where}.kind: {kind!r} is not one of {', '.join(PARAMS_BY_KIND)}")
        common_keys = {f.name for f in fields(ActorCommon)}
        common = _build(ActorCommon, {k: v for k, v in table.items() if k in common_keys}, where)
        rest = {k: v for k, v in table.items() if k not in common_keys and k != "kind"}
        params = _build(PARAMS_BY_KIND[kind], rest, where)
        actor = ActorConfig(name=name, kind=kind, params=params, common=common)
        _choice(common.restart, RESTART_POLICIES, f"{where}.restart")
        if kind == "follower":
            _choice(params.backend, ("sim", "ur_rtde"), f"{where}.backend")
            _choice(params.source, ("leader", "pose"), f"{where}.source")
            if rig.clock == "lockstep" and params.backend != "sim":
                raise ConfigError(f"{where}.backend: lockstep clock needs the sim backend, not {params.backend!r}")
        if kind == "leader":
            _choice(params.backend, ("sim", "dynamixel"), f"{where}.backend")
        if kind == "policy":
            _choice(params.mode, ("ensemble", "queue"), f"{where}.mode")
            if not params.checkpoint:
                raise ConfigError(f"{where}.checkpoint: missing (a policy.pt from hasten train)")
        if kind == "scheduler":
            _choice(params.mode, ("refine", "rollouts"), f"{where}.mode")
            _choice(params.method, ("playback", "irlc", "i2rlc"), f"{where}.method")
            try:
                from core.refine import RefinementConfig
                from core.rollouts import RolloutNoise

                RefinementConfig(
                    speeds=list(params.speeds), iterations=params.iterations, gain=params.gain, methods=params.methods
                )
                RolloutNoise(params.noise_m, params.noise_rad, params.noise_cutoff_hz, params.start_noise_m, params.fade_fraction)
                if params.rollouts < 1:
                    raise ValueError(f"rollouts must be >= 1, got {params.rollouts}")
            except ValueError as exc:
                raise ConfigError(f"{where}: {exc}") from None
        actors[name] = actor
    if sup.exit_with and sup.exit_with not in actors:
        raise ConfigError(f"{p}: supervisor.exit_with: no actor named {sup.exit_with!r}")
    for a in actors.values():
        if a.kind in ("leader", "scheduler", "policy"):
            for dep in a.params.wait_for:
                if dep not in actors:
                    raise ConfigError(f"{p}: actors.{a.name}.wait_for: no actor named {dep!r}")
    return LaunchConfig(path=path, rig=rig, zenoh=zen, supervisor=sup, actors=actors)


def parse_set(items: list[str]) -> dict[str, Any]:
    """`--set actors.scheduler.speeds=[2,3]` style overrides; values are TOML (strings quoted)."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f'--set {item!r}: expected KEY=VALUE, e.g. rig.task="peg-in-hole"')
        try:
            out[key.strip()] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = value.strip()  # a bare word: take it as a string
    return out


def load_config(path: str | Path, overrides: dict[str, Any] | None = None) -> LaunchConfig:
    """Read and validate a supervisor config; `overrides` like {"rig.task": "peg-in-hole"}."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    for dotted, value in (overrides or {}).items():
        node = data
        *parents, last = dotted.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[last] = value
    return parse_config(data, path)
