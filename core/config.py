"""Supervisor configs (TOML): the rig, Zenoh, the supervisor, and each actor's parameters.

Everything is validated before anything starts: an unknown key, a missing field, a wrong type, a bad
value or a combination the code cannot honour (a sim follower at another rate than the scene and the
F/T filter were built for) raises `ConfigError` naming the file and the key (`deploy/x.toml:
actors.follower.rate_hz: expected a number, got 'fast'`).

`ACTOR_KINDS` is the one registry of actor kinds: each kind's parameters, its class (as a
"module:Class" string: core/ imports nothing from actors/), where the supervisor starts it, its
checks and the paths that must exist. The CLI, the supervisor and the config all read it.

This module loads no simulator, no pinocchio and no torch (`hasten --help` imports it): the safety
limits' module is imported when a config is built.
"""

from __future__ import annotations

import math
import re
import tomllib
import types
import typing
from collections.abc import Callable
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from core.io.config_files import file_exists, read_toml
from core.keys import validate_namespace
from core.refine.settings import METHODS, SPEEDS, SPHERE_BOUND, LeadConfig, RefinementConfig, TaskBound
from core.rollouts import RolloutConfig, RolloutNoise
from core.sim.profile import DEFAULT_PROFILE, RigProfile, get_profile
from core.tasks import MAX_TASK_OFFSET_M, TASKS, parse_offset
from core.timing import CONTROL_RATE_HZ, MAX_LOCKSTEP_WINDOW, REFERENCE_RATE_HZ

if TYPE_CHECKING:
    from core.safety import FeedbackLimits, SafetyLimits

_ROLLOUTS = RolloutConfig()  # the rollouts' defaults
LEADER_JOINTS = 6  # the leader arm's servos, one per UR5e joint
_CHUNK_NAME = re.compile(r"^[A-Za-z0-9_.\-]+$")  # host, operator and viewer names: one key chunk


def _safety_limits() -> SafetyLimits:
    from core.safety import SafetyLimits

    return SafetyLimits()


def _feedback_limits() -> FeedbackLimits:
    from core.safety import FeedbackLimits

    return FeedbackLimits()


def _hints(cls: type) -> dict[str, Any]:
    from core.safety import FeedbackLimits, SafetyLimits  # pinocchio: only once a config is built

    return typing.get_type_hints(cls, localns={"SafetyLimits": SafetyLimits, "FeedbackLimits": FeedbackLimits})


class ConfigError(ValueError):
    pass


@dataclass(frozen=True)
class RigConfig:
    namespace: str = "hasten/rig1"
    clock: str = "realtime"  # realtime | lockstep (simulation only)
    task: str = "flat-erase"
    offset: tuple[float, float] = (0.0, 0.0)
    out_dir: str = "runs"
    profile: str = DEFAULT_PROFILE  # the simulated plant (core/sim/profile.py): rig | ideal
    plant: dict = field(default_factory=dict)  # overrides of the profile, e.g. [rig.plant.ft] bias_force_std_n = 2.0

    def rig_profile(self) -> RigProfile:
        """The profile with this config's overrides (validated by parse_config)."""
        return get_profile(self.profile, flatten_overrides(self.plant))


def flatten_overrides(table: dict, prefix: str = "") -> dict[str, object]:
    """{"ft": {"bias_force_std_n": 2}} -> {"ft.bias_force_std_n": 2}."""
    out: dict[str, object] = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten_overrides(value, name + "."))
        else:
            out[name] = value
    return out


@dataclass(frozen=True)
class ZenohConfig:
    mode: str = "peer"  # peer | client
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    multicast_scouting: bool = False
    # Endpoint of a router the supervisor runs itself ("" = none); actors connect to it.
    embedded_router: str = ""
    router_host: str = ""  # on a multi-host rig, the host whose supervisor runs it ("" = any)
    # The network profile (core/network.py): open (plain TCP, no credentials: loopback sims) or
    # mtls (a router per [hosts.<name>], mutual TLS everywhere, an access-control list from this config).
    security: str = "open"
    keys: str = ""  # mtls: the directory `hasten keys init` wrote (ca.pem, <role>/<name>.pem|.key)
    operators: tuple[str, ...] = ()  # people who may reset a protective stop (`hasten reset --as NAME`)
    viewers: tuple[str, ...] = ()  # read-only identities (a viewer, a dashboard)
    lease_ms: int = 10_000  # a link silent this long is dead (Zenoh's lease); the follower's watchdog is far shorter
    # mtls: what each router's audit log records (actors/router.py): "messages" = every refused message
    # and declaration too (Zenoh's per-message ACL trace, parsed: a few % of a core per router),
    # "connections" = refused handshakes, unknown identities and links only (no cost).
    audit: str = "messages"


@dataclass(frozen=True)
class HostConfig:
    """One machine of a multi-host rig ([hosts.<name>]): its router and the routers it dials."""

    address: str  # where the other hosts reach this host's router (IP or DNS name)
    router_port: int = 7447
    links: tuple[str, ...] = ()  # hosts whose routers this host's router connects to


@dataclass(frozen=True)
class SupervisorConfig:
    exit_with: str = ""  # stop the rig when this actor exits cleanly (e.g. the leader after a demo)
    stop_timeout_s: float = 3.0
    poll_s: float = 0.1


@dataclass(frozen=True)
class FollowerParams:
    backend: str = "sim"  # sim | ur_rtde
    source: str = "leader"  # which stream it obeys: leader (joints) | pose (cmd/pose)
    rate_hz: float = float(CONTROL_RATE_HZ)  # sim and lockstep: exactly this (the scene and the F/T filter)
    # lockstep: the ticks a producer that asks may have in flight (1 = tick by tick; results are the same)
    lockstep_window: int = 8
    camera_rate_hz: float = 0.0
    camera_width: int = 160
    camera_height: int = 120
    camera: str = "front"
    robot_ip: str = ""  # ur_rtde
    tcp_z_m: float = 0.08  # ur_rtde: flange -> TCP of the real tool, along the flange z axis
    # ur_rtde: the joints a session starts from (() = the sim follower's power-on pose of the task's
    # scene); `hasten doctor` checks the arm is within start_tolerance_rad of them on every joint.
    start_q: tuple[float, ...] = ()
    start_tolerance_rad: float = 0.1
    reconnect_s: float = 60.0  # ur_rtde: a lost controller is reconnected to for this long, then the actor exits
    reset_lift_m: float = 0.06  # ur_rtde: a scene reset lifts the tool this far before moving over the start (peg: 40 mm deep)
    safety: SafetyLimits = field(default_factory=_safety_limits)


@dataclass(frozen=True)
class LeaderParams:
    backend: str = "sim"  # sim | dynamixel
    rate_hz: float = float(REFERENCE_RATE_HZ)  # one reference per tick: exactly this
    force_feedback_gain: float = 0.3  # K_f
    feedback: FeedbackLimits = field(default_factory=_feedback_limits)  # [actors.<leader>.feedback]
    operator_stiffness_n_per_m: float = 2000.0  # how much the simulated hand yields to feedback
    pace: int = 1  # sim: the scripted demonstration at this multiple of its pace (2: flat-erase's 26 s in 13 s)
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
class DatasetWriterParams:
    out: str = ""  # the dataset folder ("" = <rig.out_dir>/<session>/dataset); appended to when it exists
    kinds: tuple[str, ...] = ("rollout",)  # the episode kinds written
    camera: str = "front"
    format: str = "lerobot"
    queue: int = 8192  # per input key


@dataclass(frozen=True)
class SchedulerParams:
    # The refinement; its defaults are core.refine.settings' (one home).
    session: str = ""  # the demonstration's session MCAP ("" = the newest under rig.out_dir)
    episode: int = 0
    speeds: tuple[float, ...] = SPEEDS  # fractional ones too (2.5: resampled on SE(3))
    iterations: int = RefinementConfig.iterations  # I
    gain: float = RefinementConfig.gain  # l
    max_deviation_m: float = SPHERE_BOUND[0]  # bound on a refined reference's distance from the demo's (0: none)
    max_deviation_rad: float = SPHERE_BOUND[1]
    # task (core.refine.task_bound: the task's own shape; what every method is evaluated with, docs/refinement.md)
    # | sphere (max_deviation_m any way). The one default: hasten demo, hasten refine and the configs read it.
    bound_shape: str = "task"
    max_normal_deviation_m: float = TaskBound.normal_m  # bound_shape "task": along the contact normal where the demo touched
    max_tangent_deviation_m: float = 0.0  # bound_shape "task": along the surface (0: the task's own, TASK_BOUND_SHAPES)
    # LIRLC's schedule and gain (core.refine.settings.LeadConfig; `hasten tune` writes tuned ones)
    lirlc_speeds: tuple[float, ...] = LeadConfig.speeds  # its stages, up to the top of `speeds`
    lirlc_iterations: int = LeadConfig.iterations  # playbacks per stage
    lirlc_gain: float = LeadConfig.gain
    lirlc_lead: bool = LeadConfig.lead  # the update on the error one lag ahead (off: the same sample's)
    lirlc_adaptive: bool = LeadConfig.adaptive  # the playbacks per stage chosen from each one's error (LeadConfig)
    out: str = ""  # results folder ("" = next to the session: <session dir>/<task>/)
    wait_for: tuple[str, ...] = ("follower",)
    start_timeout_s: float = 60.0
    methods: tuple[str, ...] = METHODS
    heldout: int = RefinementConfig.heldout  # fresh-noise replays of each method's final reference at each speed (0: none)
    calibration_s: float = RefinementConfig.calibration_s  # each sitting's calibration hold (core/refine/sittings.py; 0: none)
    # The operator in the loop (`hasten confirm`): "none"; "ready": before each playback the scheduler
    # waits until an operator confirms (the board re-inked, the peg put back); "outcome": and after
    # each, for the outcome the operator judged (erased fraction, inserted), kept beside the measured.
    confirm: str = "none"

    def lead_config(self) -> LeadConfig:
        """LIRLC's settings as core.refine takes them (ValueError naming a bad one)."""
        return LeadConfig(
            speeds=tuple(self.lirlc_speeds),
            iterations=self.lirlc_iterations,
            gain=self.lirlc_gain,
            lead=self.lirlc_lead,
            adaptive=self.lirlc_adaptive,
        )


@dataclass(frozen=True)
class RolloutParams:
    # Noisy executions of a refined reference, the IL dataset; the defaults are core.rollouts' (one home).
    references: str = ""  # references.npz of a refinement ("" = <session dir>/<task>/references.npz)
    session: str = ""  # with references "": the session whose refinement it is ("" = the newest under rig.out_dir)
    out: str = ""  # rollouts.json and the journal ("" = next to the references)
    method: str = _ROLLOUTS.method
    speed: float = _ROLLOUTS.speed  # 0 = the highest speed refined; fractional ones (7.5) too
    count: int = _ROLLOUTS.count
    noise_m: float = _ROLLOUTS.noise.sigma_m
    noise_rad: float = _ROLLOUTS.noise.sigma_rad
    noise_cutoff_hz: float = _ROLLOUTS.noise.cutoff_hz
    start_noise_m: float = _ROLLOUTS.noise.start_sigma_m
    fade_fraction: float = _ROLLOUTS.noise.fade_fraction
    seed: int = _ROLLOUTS.seed
    calibrate_every: int = _ROLLOUTS.calibrate_every  # a calibration hold before the first and every this many (0: none)
    wait_for: tuple[str, ...] = ("follower",)
    start_timeout_s: float = 60.0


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
    hosts: dict[str, HostConfig] = field(default_factory=dict)  # empty: one host, [zenoh] endpoints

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
    hints = _hints(cls)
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


def _positive(value: float, where: str) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"{where}: must be > 0, got {value!r}")


def _non_negative(value: float, where: str) -> None:
    if not (math.isfinite(value) and value >= 0):
        raise ConfigError(f"{where}: must be >= 0, got {value!r}")


def _offset(value: tuple[float, float], where: str) -> None:
    try:
        parse_offset(value, MAX_TASK_OFFSET_M)
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _producer_rate(rate_hz: float, where: str) -> None:
    """Leader joints and pose commands are one reference per tick: the follower, the recorder and the
    dataset count ticks at REFERENCE_RATE_HZ, and the scripted demonstrations are sampled at it."""
    _positive(rate_hz, where)
    if rate_hz != REFERENCE_RATE_HZ:
        raise ConfigError(
            f"{where}: references are published once per {REFERENCE_RATE_HZ} Hz tick (the follower, the recorder"
            f" and the demonstrations count ticks at that rate), got {rate_hz:g}"
        )


def _check_follower(p: FollowerParams, rig: RigConfig, where: str) -> None:
    _choice(p.backend, ("sim", "ur_rtde"), f"{where}.backend")
    _choice(p.source, ("leader", "pose"), f"{where}.source")
    if rig.clock == "lockstep" and p.backend != "sim":
        raise ConfigError(f"{where}.backend: lockstep clock needs the sim backend, not {p.backend!r}")
    _positive(p.rate_hz, f"{where}.rate_hz")
    # One control rate: the UR5e's servoJ rate, which the scene, the F/T filter, the lockstep stamps
    # (step_t_ns) and the 10 steps per tick that states, recordings and datasets rely on are built for.
    if p.rate_hz != CONTROL_RATE_HZ:
        what = "a sim follower" if p.backend == "sim" else "the follower"
        raise ConfigError(
            f"{where}.rate_hz: {what} runs at {CONTROL_RATE_HZ} Hz (the scene, the F/T filter and the"
            f" {CONTROL_RATE_HZ // REFERENCE_RATE_HZ} steps per tick are built for it), got {p.rate_hz:g}"
        )
    if not 1 <= p.lockstep_window <= MAX_LOCKSTEP_WINDOW:
        raise ConfigError(f"{where}.lockstep_window: must be 1..{MAX_LOCKSTEP_WINDOW} ticks, got {p.lockstep_window}")
    _non_negative(p.camera_rate_hz, f"{where}.camera_rate_hz")
    if p.camera_rate_hz > 0:
        every = p.rate_hz / p.camera_rate_hz
        if every < 1 or abs(every - round(every)) > 1e-9:
            raise ConfigError(
                f"{where}.camera_rate_hz: must divide the control rate ({p.rate_hz:g} Hz) into whole steps"
                f" (0 = no camera), got {p.camera_rate_hz:g}"
            )
    for key in ("camera_width", "camera_height"):
        if getattr(p, key) < 1:
            raise ConfigError(f"{where}.{key}: must be >= 1, got {getattr(p, key)}")
    if p.backend == "ur_rtde" and not p.robot_ip:
        raise ConfigError(f"{where}.robot_ip: missing (the ur_rtde backend connects to the robot's address)")
    if p.start_q and len(p.start_q) != 6:
        raise ConfigError(f"{where}.start_q: expected 6 joint angles (rad), got {len(p.start_q)}")
    _positive(p.start_tolerance_rad, f"{where}.start_tolerance_rad")
    _positive(p.reconnect_s, f"{where}.reconnect_s")
    _non_negative(p.reset_lift_m, f"{where}.reset_lift_m")


def _check_leader(p: LeaderParams, rig: RigConfig, where: str) -> None:
    _choice(p.backend, ("sim", "dynamixel"), f"{where}.backend")
    _producer_rate(p.rate_hz, f"{where}.rate_hz")
    _non_negative(p.force_feedback_gain, f"{where}.force_feedback_gain")
    _positive(p.operator_stiffness_n_per_m, f"{where}.operator_stiffness_n_per_m")
    if not 1 <= p.pace <= 10:
        raise ConfigError(f"{where}.pace: a whole multiple of the script's pace, 1..10, got {p.pace}")
    _positive(p.start_timeout_s, f"{where}.start_timeout_s")
    for key in ("ids", "offsets", "signs"):
        n = len(getattr(p, key))
        if n != LEADER_JOINTS:
            raise ConfigError(f"{where}.{key}: expected {LEADER_JOINTS} values (one per joint), got {n}")
    if len(set(p.ids)) != len(p.ids) or not all(0 <= i <= 252 for i in p.ids):
        raise ConfigError(f"{where}.ids: expected distinct servo ids in 0..252, got {list(p.ids)}")
    if not all(s in (-1, 1) for s in p.signs):
        raise ConfigError(f"{where}.signs: each sign is 1 or -1, got {list(p.signs)}")
    if not all(math.isfinite(o) for o in p.offsets):
        raise ConfigError(f"{where}.offsets: must be finite, got {list(p.offsets)}")
    if p.backend == "dynamixel":
        _positive(p.baudrate, f"{where}.baudrate")
        if not p.port:
            raise ConfigError(f"{where}.port: missing (the dynamixel backend's serial port, e.g. /dev/ttyUSB0)")
        if rig.clock == "lockstep":
            raise ConfigError(f"{where}.backend: the dynamixel leader runs on the wall clock, not in a lockstep rig")


def _leader_paths(p: LeaderParams) -> list[tuple[str, str]]:
    # A device file; a pyserial URL (socket://, rfc2217://) is not a path.
    return [("port", p.port)] if p.backend == "dynamixel" and p.port.startswith("/") else []


def _check_recorder(p: RecorderParams, rig: RigConfig, where: str) -> None:
    _positive(p.flush_s, f"{where}.flush_s")
    if p.queue < 1:
        raise ConfigError(f"{where}.queue: must be >= 1, got {p.queue}")


def _check_dataset_writer(p: DatasetWriterParams, rig: RigConfig, where: str) -> None:
    _choice(p.format, ("lerobot",), f"{where}.format")
    if not p.kinds:
        raise ConfigError(f"{where}.kinds: at least one episode kind")
    if p.queue < 1:
        raise ConfigError(f"{where}.queue: must be >= 1, got {p.queue}")
    if not p.camera or "/" in p.camera:
        raise ConfigError(f"{where}.camera: a camera name without '/', got {p.camera!r}")


CONFIRM_MODES = ("none", "ready", "outcome")


def _check_scheduler(p: SchedulerParams, rig: RigConfig, where: str) -> None:
    _choice(p.bound_shape, ("sphere", "task"), f"{where}.bound_shape")
    _choice(p.confirm, CONFIRM_MODES, f"{where}.confirm")
    _positive(p.max_normal_deviation_m, f"{where}.max_normal_deviation_m")
    _positive(p.start_timeout_s, f"{where}.start_timeout_s")
    for key in ("max_deviation_m", "max_deviation_rad"):
        _non_negative(getattr(p, key), f"{where}.{key}")
    _non_negative(p.max_tangent_deviation_m, f"{where}.max_tangent_deviation_m")
    try:
        RefinementConfig(
            speeds=list(p.speeds),
            iterations=p.iterations,
            gain=p.gain,
            methods=p.methods,
            heldout=p.heldout,
            calibration_s=p.calibration_s,
        )
        p.lead_config()
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _check_rollouts(p: RolloutParams, rig: RigConfig, where: str) -> None:
    _choice(p.method, METHODS, f"{where}.method")
    _positive(p.start_timeout_s, f"{where}.start_timeout_s")
    try:
        noise = RolloutNoise(p.noise_m, p.noise_rad, p.noise_cutoff_hz, p.start_noise_m, p.fade_fraction)
        RolloutConfig(p.method, p.speed, p.count, noise, p.seed, p.calibrate_every)
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _scheduler_paths(p: SchedulerParams) -> list[tuple[str, str]]:
    return [("session", p.session)] if p.session else []


def _rollouts_paths(p: RolloutParams) -> list[tuple[str, str]]:
    if p.references:
        return [("references", p.references)]
    return [("session", p.session)] if p.session else []


def _check_policy(p: PolicyParams, rig: RigConfig, where: str) -> None:
    _choice(p.mode, ("ensemble", "queue"), f"{where}.mode")
    if not p.checkpoint:
        raise ConfigError(f"{where}.checkpoint: missing (a policy.pt from hasten train)")
    _non_negative(p.ensemble_m, f"{where}.ensemble_m")
    if p.n_action_steps < 0:
        raise ConfigError(f"{where}.n_action_steps: must be >= 0, got {p.n_action_steps}")
    _non_negative(p.duration_s, f"{where}.duration_s")
    _positive(p.max_obs_age_s, f"{where}.max_obs_age_s")
    _positive(p.start_timeout_s, f"{where}.start_timeout_s")
    _offset(p.start_offset, f"{where}.start_offset")


@dataclass(frozen=True)
class ActorKind:
    """One kind of actor, registered once in `ACTOR_KINDS`."""

    params: type  # its [actors.<name>] keys (besides `kind` and `ActorCommon`'s)
    entry: str  # "module:Class" of the actor; imported by `hasten actor` (core/ imports nothing from actors/)
    start_order: int  # the supervisor starts data sinks first, producers last
    check: Callable[[Any, RigConfig, str], None]  # raises ConfigError naming the key
    paths: Callable[[Any], list[tuple[str, str]]] = lambda params: []  # (key, path) that must exist where it runs


ACTOR_KINDS: dict[str, ActorKind] = {
    "recorder": ActorKind(RecorderParams, "actors.recorder:RecorderActor", 0, _check_recorder),
    "follower": ActorKind(FollowerParams, "actors.follower:FollowerActor", 1, _check_follower),
    "dataset_writer": ActorKind(DatasetWriterParams, "actors.dataset_writer:DatasetWriterActor", 1, _check_dataset_writer),
    "leader": ActorKind(LeaderParams, "actors.leader:LeaderActor", 2, _check_leader, _leader_paths),
    "scheduler": ActorKind(SchedulerParams, "actors.scheduler:SchedulerActor", 2, _check_scheduler, _scheduler_paths),
    "rollouts": ActorKind(RolloutParams, "actors.rollouts:RolloutsActor", 2, _check_rollouts, _rollouts_paths),
    "policy": ActorKind(PolicyParams, "actors.policy:PolicyActor", 2, _check_policy, lambda p: [("checkpoint", p.checkpoint)]),
}


def parse_config(data: dict, path: Path) -> LaunchConfig:
    p = str(path)
    known = {"rig", "zenoh", "supervisor", "actors", "hosts"}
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
    _offset(rig.offset, f"{p}: rig.offset")
    if not isinstance(rig.plant, dict):
        raise ConfigError(f"{p}: rig.plant: expected a table, got {rig.plant!r}")
    try:
        rig.rig_profile()
    except ValueError as exc:
        raise ConfigError(f"{p}: rig.profile / rig.plant: {exc}") from None
    zen = _build(ZenohConfig, data.get("zenoh", {}), f"{p}: zenoh")
    _choice(zen.mode, ("peer", "client"), f"{p}: zenoh.mode")
    hosts = _hosts(data.get("hosts", {}), zen, p)
    sup = _build(SupervisorConfig, data.get("supervisor", {}), f"{p}: supervisor")
    _positive(sup.stop_timeout_s, f"{p}: supervisor.stop_timeout_s")
    _positive(sup.poll_s, f"{p}: supervisor.poll_s")
    actors_table = data.get("actors", {})
    if not isinstance(actors_table, dict) or not actors_table:
        raise ConfigError(f"{p}: actors: at least one [actors.<name>] table is required")
    actors = {}
    common_keys = {f.name for f in fields(ActorCommon)}
    for name, table in actors_table.items():
        where = f"{p}: actors.{name}"
        if not isinstance(table, dict):
            raise ConfigError(f"{where}: expected a table")
        kind = table.get("kind")
        if kind not in ACTOR_KINDS:
            raise ConfigError(f"{where}.kind: {kind!r} is not one of {', '.join(ACTOR_KINDS)}")
        common = _build(ActorCommon, {k: v for k, v in table.items() if k in common_keys}, where)
        _choice(common.restart, RESTART_POLICIES, f"{where}.restart")
        if common.max_restarts < 0:
            raise ConfigError(f"{where}.max_restarts: must be >= 0, got {common.max_restarts}")
        _non_negative(common.backoff_s, f"{where}.backoff_s")
        rest = {k: v for k, v in table.items() if k not in common_keys and k != "kind"}
        params = _build(ACTOR_KINDS[kind].params, rest, where)
        ACTOR_KINDS[kind].check(params, rig, where)
        actors[name] = ActorConfig(name=name, kind=kind, params=params, common=common)
    if sup.exit_with and sup.exit_with not in actors:
        raise ConfigError(f"{p}: supervisor.exit_with: no actor named {sup.exit_with!r}")
    for a in actors.values():
        for dep in getattr(a.params, "wait_for", ()):
            if dep not in actors:
                raise ConfigError(f"{p}: actors.{a.name}.wait_for: no actor named {dep!r}")
    if hosts:
        for a in actors.values():
            if a.common.host not in hosts:
                raise ConfigError(f"{p}: actors.{a.name}.host: {a.common.host!r} is not one of the [hosts] ({', '.join(hosts)})")
    return LaunchConfig(path=path, rig=rig, zenoh=zen, supervisor=sup, actors=actors, hosts=hosts)


def _hosts(table: Any, zen: ZenohConfig, p: str) -> dict[str, HostConfig]:
    """[hosts.<name>] tables, and the [zenoh] keys that go with them."""
    from core.network import SECURITY_PROFILES

    _choice(zen.security, SECURITY_PROFILES, f"{p}: zenoh.security")
    if not isinstance(table, dict):
        raise ConfigError(f"{p}: hosts: expected tables [hosts.<name>]")
    hosts = {name: _build(HostConfig, t, f"{p}: hosts.{name}") for name, t in table.items()}
    for name, h in hosts.items():
        where = f"{p}: hosts.{name}"
        if not _CHUNK_NAME.match(name):
            raise ConfigError(f"{where}: a host name is letters, digits, '_', '-', '.'")
        if not h.address:
            raise ConfigError(f"{where}.address: missing (where the other hosts reach this host's router)")
        if not 1 <= h.router_port <= 65535:
            raise ConfigError(f"{where}.router_port: must be in 1..65535, got {h.router_port}")
        for other in h.links:
            if other not in hosts or other == name:
                raise ConfigError(f"{where}.links: {other!r} is not another host (have: {', '.join(hosts)})")
    for key in ("operators", "viewers"):
        for name in getattr(zen, key):
            if not _CHUNK_NAME.match(name):
                raise ConfigError(f"{p}: zenoh.{key}: {name!r}: a name is letters, digits, '_', '-', '.'")
    _choice(zen.audit, ("messages", "connections"), f"{p}: zenoh.audit")
    if zen.lease_ms < 100:
        raise ConfigError(f"{p}: zenoh.lease_ms: must be >= 100, got {zen.lease_ms}")
    if hosts:
        if zen.embedded_router or zen.connect or zen.listen:
            raise ConfigError(
                f"{p}: zenoh: with [hosts], each host runs its own router at its address; "
                "leave zenoh.embedded_router, connect and listen out"
            )
        if len(hosts) > 1 and not any(h.links for h in hosts.values()):
            raise ConfigError(f'{p}: hosts: no host links to another (give e.g. hosts.<name>.links = ["robot-pc"])')
    if zen.security == "mtls":
        if not hosts:
            raise ConfigError(f'{p}: zenoh.security = "mtls" needs [hosts.<name>] tables (one router per host)')
        if not zen.keys:
            raise ConfigError(f"{p}: zenoh.keys: missing (the directory of `hasten keys init DIR --config CONFIG`)")
    return hosts


def check_paths(config: LaunchConfig, names: list[str] | None = None) -> None:
    """The files the actors `names` (default: all) read must exist where they run (relative paths:
    from the working directory, as the actors open them). On a multi-host rig only the actors of this
    host are checked here (`load_config(host=...)`)."""
    for name in config.actors if names is None else names:
        actor = config.actors[name]
        for key, value in ACTOR_KINDS[actor.kind].paths(actor.params):
            if not file_exists(value):
                raise ConfigError(f"{config.path}: actors.{name}.{key}: {value}: no such file")


def check_key_files(config: LaunchConfig, host: str | None) -> None:
    """mtls: the certificates and keys the processes on `host` read must exist (named by path, never
    by content), and each certificate must serve now: valid today, naming the identity the routers'
    ACL has a subject for, a router's carrying the address it is dialled at (core.network
    `certificate_problems`). A process that would start and then be denied everything, or refused
    every link, refuses to start instead, naming the file and the problem."""
    import datetime

    from core.io.certificates import read_certificate
    from core.network import certificate_problems, certificates_needed, files_needed

    for what, path in files_needed(config, host):
        if not file_exists(path):
            raise ConfigError(
                f"{config.path}: zenoh.keys: {path}: no such file ({what}); "
                f"create the lab's keys with `hasten keys init {config.zenoh.keys} --config {config.path}`"
            )
    now = datetime.datetime.now(datetime.UTC)
    for ident, path in certificates_needed(config, host) if config.zenoh.security == "mtls" else []:
        try:
            problems = certificate_problems(config, ident, read_certificate(path), now)
        except ValueError as exc:
            problems = [str(exc)]
        if problems:
            raise ConfigError(f"{config.path}: zenoh.keys: {path}: " + "; ".join(problems))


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


def load_config(
    path: str | Path, overrides: dict[str, Any] | None = None, host: str | None = None, paths: bool = True
) -> LaunchConfig:
    """Read and validate a supervisor config; `overrides` like {"rig.task": "peg-in-hole"}. With
    `paths`, the files read by the actors on `host` (None: every actor) must exist."""
    path = Path(path)
    try:
        data = read_toml(path)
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
    config = parse_config(data, path)
    if paths:
        check_paths(config, [a.name for a in config.actors_on(host)])
        check_key_files(config, host)
    return config
