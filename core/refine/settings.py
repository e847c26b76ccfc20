"""The refinement's settings, each defined once: the methods, speeds, iterations, gain and bound
(`RefinementConfig`), LIRLC's schedule (`LeadConfig`) and the task-shaped bound (`TaskBound`).
Every other place reads its defaults from here: the scheduler's parameters (core/config.py), the
CLI's options, the studies. Light on purpose (dataclasses only, no pinocchio): `hasten --help`
and the config import it."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from core.tasks import HOLE_DEPTH_M


def as_speed(x: float) -> int | float:
    """A speed as results.json keys it: 3 (not 3.0) for an integer, 2.5 for a fractional one."""
    x = float(x)
    return int(x) if x.is_integer() else x


@dataclass(frozen=True)
class TaskBound:
    """How far a refined reference may move from the demonstration's, shaped by the task's contact.

    Where the demonstration touched (its measured force above `contact_n`), the deviation along the
    contact normal (the force's direction) is held within `normal_m` either way: that is what presses
    the board, the peg and the arm. FDCC turns reference depth into force at about 0.3 N/mm on this
    rig (measured on the demonstrations: median force / reference depth in contact, flat-erase 0.29,
    peg 0.31), so the default 20 mm adds at most ~6 N to the contact force, an eighth of the 50 N
    protective stop. Along the surface (the path) it may go `tangent_m`: a reference leading the arm
    along the path is what speed needs. In free space it may go `free_m` in any direction, except in
    the `near_s` of playback time before a touch-down and after a lift-off, where it may not go
    deeper than `normal_m` past the demonstration's reference along that contact's normal, so that a
    leading reference cannot ram the surface. Rotations: `max_rad`, as the sphere.

    `guided_depth_m` (None: no such part): where the demonstration's reference is within this of its
    lowest point (a peg in its hole), the deviation across the vertical is held within `guided_m`,
    whatever the force: there the walls guide the tool, a sideways reference cannot move it, only press
    it into a wall, and from about 10 mm on it can wedge the peg (`python -m tools.studies.peg_wedge`)."""

    normal_m: float = 0.02
    tangent_m: float = 0.06
    free_m: float = 0.06
    max_rad: float = 0.3
    near_s: float = 0.2
    contact_n: float = 3.0
    guided_depth_m: float | None = None
    guided_m: float = 0.005

    def __post_init__(self) -> None:
        for name in ("normal_m", "tangent_m", "free_m", "max_rad", "contact_n", "guided_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"task bound: {name} must be > 0, got {getattr(self, name)}")
        if self.near_s < 0:
            raise ValueError(f"task bound: near_s must be >= 0, got {self.near_s}")
        if self.guided_depth_m is not None and not self.guided_depth_m > 0:
            raise ValueError(f"task bound: guided_depth_m must be > 0 or None, got {self.guided_depth_m}")


# The shape per task where it is not the board's. A peg in a hole has no "along the surface": the walls
# make every lateral direction a contact normal, so in contact it is held within normal_m every way; and
# inside the hole the demonstration's force is often below contact_n (the peg between the walls), so
# "free space" there is held to the 30 mm sphere's radius: FDCC presses a wall with K_c times the
# deviation (~0.3 N/mm), 9 N at 30 mm. (Measured: with the board's 60 mm, LIRLC's reference led the
# peg 12-18 mm sideways and 51 mm down in the hole at 10x, and tripped the stop on 3 of 3 demonstrations.)
# In the hole sideways is held to 5 mm whatever the force, over the last HOLE_DEPTH_M of the descent and
# 20 mm more (the reference goes on past the bottom: the operator pushes, 15 mm the simulated one; and
# an entry margin). Measured without any method (`python -m tools.studies.peg_wedge --demos 0,7,10,11,12`):
# the demonstration's own reference offset sideways there presses the wall with at most 14 N up to 8 mm,
# at 2x and 15x; at 10 mm one of the ten playbacks wedged the peg (70 N, the protective stop).
TASK_BOUND_SHAPES: dict[str, dict[str, float]] = {
    "peg-in-hole": {"tangent_m": 0.02, "free_m": 0.03, "guided_depth_m": HOLE_DEPTH_M + 0.02},
}


def task_bound(task: str, **overrides: float) -> TaskBound:
    """The task-shaped bound of `task`: TaskBound's defaults (the board's), with the task's own shape
    (TASK_BOUND_SHAPES) and then `overrides` (e.g. normal_m) on top."""
    return TaskBound(**{**TASK_BOUND_SHAPES.get(task, {}), **overrides})


Bound = tuple[float, float] | TaskBound | None


@dataclass(frozen=True)
class LeadConfig:
    """The lead-compensated incremental refinement ("lirlc"; docs/refinement.md: *LIRLC*). Each part
    can be switched off alone (the ablations): `lead` (the update on the error `lag` samples ahead,
    the lag measured on the first playback; off: the paper's same-sample update), `extrapolate` (a
    stage starts from the last two stages' corrections extrapolated in speed; off: the last stage's
    correction as it is), `carry_update` (the next stage starts from the reference updated after the
    stage's last playback; off: the one played last, as I2RLC does), `gain`, and the coarse `speeds`
    with `iterations` playbacks at each.

    `force_backoff` (off: None): where the next playback would press harder than `force_backoff` N (a
    fraction of the protective stop's limit), predicted from this playback's force and how much deeper
    the update goes, the reference is drawn back along that force (`back_off`): the update backs off
    instead of tripping the stop.

    `learn_below_hz` (off: None): the update learns the error below this frequency only (`low_pass`,
    zero-phase). Above it is what one playback does not repeat: a peg rattling between the hole's
    walls at ~6 Hz, which the update would feed back in, larger at each playback, until the stop.
    5 Hz: 99 % of a naive playback's error energy lies below 4 Hz at 10x on erasing.

    `adaptive` (off: each stage `iterations` playbacks): how many playbacks a stage gets is chosen
    from what each one measured (`replay_stage`), within a budget of `playbacks_per_stage` times the
    stages (8 to 10x over 2, 4, 7, 10). After a playback at stage n, replay at n (the update applied)
    if it pressed harder than `force_backoff`; below the top, if its DTW is above `accept_mm` and n
    has had fewer than `playbacks_per_stage`; at the top, after its first playback there, and then
    while its DTW is above `accept_mm`. Else go on to the next stage (one whose first playback was
    within `accept_mm` is left at once: its budget goes to the top). A replay is made only while the
    budget left covers one playback at each later stage and a second at the top, never more than
    `iterations` at one speed. The final is the last playback at the top."""

    speeds: tuple[float, ...] = (2, 4, 7, 10)
    iterations: int = 3
    gain: float = 0.6
    lead: bool = True
    extrapolate: bool = True
    carry_update: bool = True
    max_lag: int = 25
    force_backoff: float | None = 25.0  # N: half the follower's 50 N protective stop
    backoff_m_per_n: float = 1.0 / 300.0  # FDCC's compliance along a contact, 1/K_c (the paper's 300 N/m)
    learn_below_hz: float | None = 5.0  # Hz
    adaptive: bool = False
    accept_mm: float = 1.0  # adaptive: a stage whose playback tracked within this needs no replay
    playbacks_per_stage: int = 2  # adaptive: the budget, this many times the stages

    def __post_init__(self) -> None:
        if not self.speeds or min(self.speeds) <= 1 or sorted(set(self.speeds)) != list(self.speeds):
            raise ValueError(f"lirlc speeds must be increasing numbers > 1, got {list(self.speeds)}")
        if self.iterations < 1:
            raise ValueError(f"lirlc iterations must be >= 1, got {self.iterations}")
        if not self.gain > 0:
            raise ValueError(f"lirlc gain must be > 0, got {self.gain}")
        if self.adaptive and (not self.accept_mm > 0 or self.playbacks_per_stage < 1):
            raise ValueError(
                f"lirlc adaptive: accept_mm must be > 0 and playbacks_per_stage >= 1,"
                f" got {self.accept_mm} and {self.playbacks_per_stage}"
            )
        if self.learn_below_hz is not None and not self.learn_below_hz > 0:
            raise ValueError(f"lirlc learn_below_hz must be > 0 Hz or None, got {self.learn_below_hz}")
        if self.force_backoff is not None and not self.force_backoff > 0:
            raise ValueError(f"lirlc force_backoff must be > 0 N or None, got {self.force_backoff}")

    @property
    def playbacks(self) -> int:
        """The playbacks of the schedule: exactly (fixed), at most (adaptive)."""
        return len(self.speeds) * (min(self.playbacks_per_stage, self.iterations) if self.adaptive else self.iterations)

    def up_to(self, top: float, asked: list[float] | tuple[float, ...] = ()) -> LeadConfig:
        """The schedule for a refinement whose top speed is `top`: its stages below `top`, every speed
        `asked` for past the schedule's own end (12x and 15x after 10x), then `top`."""
        below = {as_speed(n) for n in self.speeds if n < top}
        beyond = {as_speed(n) for n in asked if max(self.speeds) < n < top}
        return replace(self, speeds=tuple(sorted(below | beyond)) + (as_speed(top),))


METHODS = ("playback", "irlc", "i2rlc", "lirlc")
LABELS = {"playback": "playback", "irlc": "IRLC", "i2rlc": "I2RLC", "lirlc": "LIRLC"}  # as tables and plots name them
SPEEDS = (2, 3, 4, 5, 6, 7, 8, 9, 10)  # the paper's N = 10
SPHERE_BOUND = (0.03, 0.3)  # m, rad: the default bound, a sphere around the demonstration's reference
# A sitting's calibration hold (core/refine/sittings.py): the demonstration's start pose held this long
# under FDCC, which settles within ~0.6 s of a reset at the paper's 300 N/m; its offset is the mean after
# CALIBRATION_SETTLED_S.
CALIBRATION_S = 1.5
CALIBRATION_SETTLED_S = 0.8


@dataclass
class RefinementConfig:
    speeds: list[float] = field(default_factory=lambda: list(SPEEDS))  # fractional ones too (2.5: resampled on SE(3))
    iterations: int = 3  # I
    gain: float = 0.4  # l
    # Largest deviation of a refined reference from the demonstration's (m, rad); None: unbounded,
    # as in the paper.
    bound: Bound = SPHERE_BOUND
    methods: tuple[str, ...] = METHODS  # which to run (an IL dataset needs only one)
    lead: LeadConfig = field(default_factory=LeadConfig)  # the lirlc method's schedule and parts
    heldout: int = 3  # K: fresh noise realisations each final reference is replayed under (0: none)
    # Each method's sitting ends with a calibration hold of this long, and each new sitting starts with
    # one; a final replayed there is adapted to it (core/refine/sittings.py). 0: no holds, finals replayed as they are.
    calibration_s: float = CALIBRATION_S

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown or not self.methods:
            raise ValueError(f"methods must be some of {', '.join(METHODS)}, got {list(self.methods)}")
        if self.calibration_s and self.calibration_s <= CALIBRATION_SETTLED_S:
            raise ValueError(
                f"calibration_s must be 0 (none) or > {CALIBRATION_SETTLED_S} s (it settles first), got {self.calibration_s}"
            )
        if self.heldout < 0:
            raise ValueError(f"heldout must be >= 0 replays, got {self.heldout}")
        if not self.speeds or min(self.speeds) <= 1 or sorted(set(self.speeds)) != list(self.speeds):
            raise ValueError(f"speeds must be increasing numbers > 1 (e.g. 2, 2.5, 3), got {self.speeds}")
        self.speeds = [as_speed(n) for n in self.speeds]
        if self.iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {self.iterations}")
        if not 0.0 < self.gain <= 1.0:
            raise ValueError(f"gain must be in (0, 1], got {self.gain}")

    @property
    def lead_schedule(self) -> LeadConfig:
        """lirlc's settings for this refinement: its schedule up to the top of `speeds`."""
        return self.lead.up_to(max(self.speeds), self.speeds)
