"""Rig profiles: what the simulated follower is, as named, sourced parameter sets.

`rig` (the default of every command and config) is the paper's rig as far as public sources
describe it: UR's servoj as the ROS driver drives it, FZI's solver as configured by default, the
UR5e's built-in F/T sensor with its bias and drift, OMRON's F/T filter and zeroing, ink that wears
off by Preston's law, and a human operator. `ideal` is the plant without those failures (ideal
servos, one solver iteration, a perfect sensor tare, ink cleared at >= 1 N, scripted demos), for
comparison and for unit tests of one effect (`--profile ideal`).

Every parameter has a unit in its name and a source in `SOURCES`; `profile_table_md()` is the
table in docs/simulated-rig.md (`hasten docs tables` renders it there).
`with_overrides({"ft.bias_force_std_n": 2.0})` gives a variant (the sweep's grid
points, a config's `[rig.plant]` table). `DEFAULT_PROFILE` is the one default (every command's, the UR
emulator's robot's); `SimArm` and the evaluation take the profile they simulate, with no default.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field, replace

DEFAULT_PROFILE = "rig"


@dataclass(frozen=True)
class ServoProfile:
    """The joint position servo between the controller's command and the joints."""

    command_latency_s: float = 0.0  # command -> controller (network, reverse interface)
    delay_s: float = 0.0  # servoj's own transport delay
    lag_s: float = 0.0  # first-order time constant of servoj's lookahead filter (0: none)

    @property
    def total_delay_s(self) -> float:
        return self.command_latency_s + self.delay_s


@dataclass(frozen=True)
class SolverProfile:
    """FZI's forward-dynamics solver settings (core/fdcc.py FdccGains)."""

    iterations: int = 1
    first_pose: str = "measured"  # measured | commanded: the pose the first iteration's error uses
    ee_mass_at: str = "tcp"  # tcp | flange: where the virtual 1 kg end-effector mass sits


@dataclass(frozen=True)
class FtProfile:
    """The F/T sensor and what is done to its signal before FDCC."""

    noise_force_std_n: float = 1.0  # white, per 500 Hz sample
    noise_torque_std_nm: float = 0.05
    bias_force_std_n: float = 0.0  # per session, left after zeroing, per axis
    bias_torque_std_nm: float = 0.0
    drift_force_std_n_per_min: float = 0.0  # per session, rate per axis
    drift_torque_std_nm_per_min: float = 0.0
    max_error_force_n: float = 4.0  # |bias + drift| per axis stays within the datasheet accuracy
    max_error_torque_nm: float = 0.3
    filter: str = "butterworth"  # butterworth (2nd order, 10 Hz) | omron (ft_filter.py as it runs)
    zeroing: str = "ideal"  # ideal: noise-free tare at each scene reset | omron: one filtered sample per session
    reset_duration_s: float = 5.0  # session clock advance per scene reset (the arm driven back)


@dataclass(frozen=True)
class InkProfile:
    """The ink line and how the pad removes it."""

    removal: str = "threshold"  # threshold: cleared under the pad at >= min_force_n | preston
    min_force_n: float = 1.0  # threshold model
    preston_k_per_pa_m: float = 0.0  # preston: ink thickness (1 = fresh) removed per Pa per metre slid
    pressure_threshold_pa: float = 0.0  # preston: below this mean pad pressure nothing is removed
    pad_length_m: float = 0.040
    pad_width_m: float = 0.024
    line_width_m: float = 0.008


@dataclass(frozen=True)
class OperatorProfile:
    """Who demonstrates: the scripted minimum-jerk path, or a simulated person (core/sim/operator.py)."""

    model: str = "scripted"  # scripted | human
    seed: int = 0


@dataclass(frozen=True)
class RigProfile:
    name: str
    servo: ServoProfile = field(default_factory=ServoProfile)
    solver: SolverProfile = field(default_factory=SolverProfile)
    ft: FtProfile = field(default_factory=FtProfile)
    ink: InkProfile = field(default_factory=InkProfile)
    operator: OperatorProfile = field(default_factory=OperatorProfile)
    seed: int = 0  # the plant's random draws (sensor noise, per-session bias and drift)

    def __post_init__(self) -> None:
        _check(self)

    def with_overrides(self, overrides: dict[str, object], name: str | None = None) -> RigProfile:
        """A copy with dotted fields replaced ({"servo.lag_s": 0.05, "seed": 3}); unknown names and
        wrong types are refused with the name."""
        prof = self
        for dotted, value in overrides.items():
            parts = dotted.split(".")
            if len(parts) == 1:
                prof = _replace_field(prof, parts[0], value, dotted)
            elif len(parts) == 2:
                section = getattr(prof, parts[0], None)
                if not dataclasses.is_dataclass(section):
                    raise ValueError(f"unknown profile section {parts[0]!r} in {dotted!r}; sections: {', '.join(SECTIONS)}")
                prof = replace(prof, **{parts[0]: _replace_field(section, parts[1], value, dotted)})
            else:
                raise ValueError(f"profile parameter {dotted!r}: expected section.field")
        if name is not None:
            prof = replace(prof, name=name)
        elif overrides and prof.name == self.name:
            prof = replace(prof, name=f"{self.name}+" + ",".join(f"{k}={v}" for k, v in overrides.items()))
        return prof

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


SECTIONS = ("servo", "solver", "ft", "ink", "operator")


def _replace_field(obj, name: str, value: object, dotted: str):
    fields = {f.name: f for f in dataclasses.fields(obj)}
    if name not in fields:
        raise ValueError(f"unknown profile parameter {dotted!r}; {type(obj).__name__} has {', '.join(fields)}")
    current = getattr(obj, name)
    if isinstance(current, bool) or not isinstance(current, (int, float, str)):
        raise ValueError(f"profile parameter {dotted!r} cannot be set")
    if isinstance(current, str):
        if not isinstance(value, str):
            raise ValueError(f"profile parameter {dotted!r} must be a string, got {value!r}")
    elif isinstance(current, int) and not isinstance(current, bool):
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                raise ValueError(f"profile parameter {dotted!r} must be an integer, got {value!r}")
    else:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"profile parameter {dotted!r} must be a number, got {value!r}")
        value = float(value)
    return replace(obj, **{name: value})


def _check(p: RigProfile) -> None:
    def need(cond: bool, what: str) -> None:
        if not cond:
            raise ValueError(f"profile {p.name!r}: {what}")

    s = p.servo
    for name in ("command_latency_s", "delay_s", "lag_s"):
        need(0.0 <= getattr(s, name) <= 0.2, f"servo.{name} must be in [0, 0.2] s, got {getattr(s, name)}")
    need(1 <= p.solver.iterations <= 50, f"solver.iterations must be in [1, 50], got {p.solver.iterations}")
    need(
        p.solver.first_pose in ("measured", "commanded"),
        f"solver.first_pose must be measured or commanded, got {p.solver.first_pose!r}",
    )
    need(p.solver.ee_mass_at in ("tcp", "flange"), f"solver.ee_mass_at must be tcp or flange, got {p.solver.ee_mass_at!r}")
    f = p.ft
    for name in (
        "noise_force_std_n",
        "noise_torque_std_nm",
        "bias_force_std_n",
        "bias_torque_std_nm",
        "drift_force_std_n_per_min",
        "drift_torque_std_nm_per_min",
        "max_error_force_n",
        "max_error_torque_nm",
        "reset_duration_s",
    ):
        need(0.0 <= getattr(f, name) < 1e3, f"ft.{name} must be >= 0, got {getattr(f, name)}")
    need(f.filter in ("butterworth", "omron"), f"ft.filter must be butterworth or omron, got {f.filter!r}")
    need(f.zeroing in ("ideal", "omron"), f"ft.zeroing must be ideal or omron, got {f.zeroing!r}")
    i = p.ink
    need(i.removal in ("threshold", "preston"), f"ink.removal must be threshold or preston, got {i.removal!r}")
    need(i.min_force_n >= 0 and i.preston_k_per_pa_m >= 0 and i.pressure_threshold_pa >= 0, "ink parameters must be >= 0")
    for name in ("pad_length_m", "pad_width_m", "line_width_m"):
        need(0.002 <= getattr(i, name) <= 0.1, f"ink.{name} must be in [0.002, 0.1] m, got {getattr(i, name)}")
    need(p.operator.model in ("scripted", "human"), f"operator.model must be scripted or human, got {p.operator.model!r}")


IDEAL = RigProfile(name="ideal")

RIG = RigProfile(
    name="rig",
    servo=ServoProfile(command_latency_s=0.002, delay_s=0.002, lag_s=0.030),
    solver=SolverProfile(iterations=10, first_pose="commanded", ee_mass_at="flange"),
    ft=FtProfile(
        bias_force_std_n=1.0,
        bias_torque_std_nm=0.05,
        drift_force_std_n_per_min=0.2,
        drift_torque_std_nm_per_min=0.01,
        filter="butterworth",
        zeroing="omron",
    ),
    ink=InkProfile(
        removal="preston", preston_k_per_pa_m=0.006, pressure_threshold_pa=10_000.0, pad_length_m=0.012, pad_width_m=0.008
    ),
    operator=OperatorProfile(model="human"),
)

PROFILES: dict[str, RigProfile] = {"rig": RIG, "ideal": IDEAL}


def get_profile(name: str | RigProfile | None = None, overrides: dict[str, object] | None = None) -> RigProfile:
    """A named profile (None: the default, `rig`), with `overrides` applied."""
    if isinstance(name, RigProfile):
        prof = name
    else:
        name = name or DEFAULT_PROFILE
        if name not in PROFILES:
            raise ValueError(f"unknown rig profile {name!r}; expected one of {', '.join(PROFILES)}")
        prof = PROFILES[name]
    return prof.with_overrides(overrides) if overrides else prof


# Where each rig value comes from (docs/simulated-rig.md's table is made from this).
SOURCES: dict[str, str] = {
    "servo.command_latency_s": "one 500 Hz controller cycle for the command to reach servoj: UR Client Library "
    "issue #86 measured a 4-6 ms network round trip (~2-3 ms one way)",
    "servo.delay_s": "servoj acts on a target at the controller's next 2 ms cycle (UR script manual, servoj runs "
    "at the controller rate)",
    "servo.lag_s": "= servoj lookahead_time 0.03 s, the ROS driver's default (ur_control.launch, with gain 2000); UR "
    "does not publish the filter, so modelled as a first-order lag; delay + lag = 34 ms to 63 %, the ~34 ms "
    "command-to-motion a user measured (Client Library #86)",
    "solver.iterations": "FZI cartesian_controllers solver/iterations default 10 (ForwardDynamicsSolver.cfg; "
    "OMRON's Solver.cfg); the paper does not state it",
    "solver.first_pose": "FZI computes the first iteration's error from the FK of the previous command "
    "(synchronizeJointPositions does not refresh the cached end-effector pose)",
    "solver.ee_mass_at": "FZI puts the virtual 1 kg at end_effector_link; OMRON's configs use tool0 (the flange)",
    "ft.noise_force_std_n": "UR5e F/T force precision 3.5 N (datasheet); 1 N per 500 Hz sample (measured spread of "
    "the filtered signal of that order)",
    "ft.noise_torque_std_nm": "torque precision 0.2 Nm (datasheet), scaled as the force",
    "ft.bias_force_std_n": "UR5e F/T accuracy +-4.0 N after zeroing (datasheet, via Li et al. 2025 Table 2); "
    "1 N per axis per session: 3 sigma within the accuracy",
    "ft.bias_torque_std_nm": "torque accuracy +-0.3 Nm (datasheet), scaled as the force",
    "ft.drift_force_std_n_per_min": "drift reports in Universal_Robots_ROS_Driver #269/#294/#633 and ROS2 #447 "
    "(one user: ~4 N in 5 min, a worst case); 0.2 N/min per axis",
    "ft.drift_torque_std_nm_per_min": "scaled as the force",
    "ft.max_error_force_n": "the datasheet's +-4.0 N accuracy bounds bias + drift per axis",
    "ft.max_error_torque_nm": "the datasheet's +-0.3 Nm torque accuracy",
    "ft.filter": "the 2nd-order 10 Hz Butterworth OMRON's ft_filter.py designs, run once per sample. The node as "
    "its code runs it (`omron`: lfilter over the last 10 samples at every sample, state kept) passes ~100 Hz and, "
    "with 10 solver iterations and the 4 ms servo delay, makes the arm chatter in free space (measured 0.6-1.2 mm "
    "RMS at rest, peg demonstration 0/3 inserted): a rig that worked cannot have had that",
    "ft.zeroing": "ft_filter.py zero_ftsensor: the offset is one filtered sample of the arm at rest; at the start of "
    "each session",
    "ft.reset_duration_s": "our assumption: driving the arm back to the start between executions takes ~5 s",
    "ink.removal": "Preston's wear law (removed depth = k p ds), as wiping and polishing models use",
    "ink.preston_k_per_pa_m": "no public figure for marker ink: calibrated on playback, the smallest of 0.004/0.006/"
    "0.008 with the 1x demonstration erasing >= 95 % (median of 3 seeds) on both erasing tasks",
    "ink.pressure_threshold_pa": "no public figure: ~1 N on the pad (the ideal profile's threshold force); a pad that "
    "skims below it removes nothing",
    "ink.pad_length_m": "no public figure for the paper's pad: calibrated on playback; 40x24 and 20x12 mm pads "
    "erase 98 % at naive 10x, 12x8 mm 72 % flat / 57 % curved (target <= 60 %)",
    "ink.pad_width_m": "as pad_length_m",
    "ink.line_width_m": "a whiteboard marker's bullet tip draws ~2-5 mm; a chisel tip ~8 mm",
    "operator.model": "a person's demonstration varies in press depth, touch-down/lift-off timing and jitter; the "
    "leader's Dynamixel X encoders have 4096 counts per turn (core/sim/operator.py)",
    "seed": "seeds the plant's random draws (sessions, noise)",
}


def profile_table_md(profile: RigProfile | None = None, compare: RigProfile | None = None) -> str:
    """One markdown table: parameter, rig value, ideal value, source."""
    profile = profile or RIG
    compare = compare or IDEAL
    a, b = flatten(profile), flatten(compare)
    lines = [f"| parameter | {profile.name} | {compare.name} | source |", "|---|---|---|---|"]
    for key, value in a.items():
        if key == "name":
            continue
        lines.append(f"| `{key}` | {value} | {b.get(key)} | {SOURCES.get(key, '')} |")
    return "\n".join(lines) + "\n"


def flatten(profile: RigProfile) -> dict[str, object]:
    out: dict[str, object] = {}
    for key, value in profile.as_dict().items():
        if isinstance(value, dict):
            out.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            out[key] = value
    return out
