"""The typed, frozen scenario (docs/design.md §8): every field with its one default and check.

The random parts (density components, starts) may be left out; `resolve` draws them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hmpcc.contract.scenario.fields import (
    Invalid,
    Point,
    Polygon,
    choice,
    choice_or_reference,
    cov,
    flag,
    inputs,
    integer,
    list_of,
    number,
    optional,
    point,
    polygon,
    rows,
    setting,
    table,
    text,
)
from hmpcc.model.dynamics import DYNAMICS_NAMES, make_dynamics

# One random stream per purpose, so that writing one part out explicitly changes no other.
STREAM_DENSITY = 0
STREAM_INITIAL = 1
STREAM_HUMANS = 2
STREAM_NOISE = 3
STREAM_SENSING = 4  # what the world's sensor adds: noise on, and misses of, sensed humans

HUMAN_MODELS = ("walkers", "replay", "social_force")  # docs/design.md §5
CONTROLLER_KINDS = ("hmpcc", "baseline")
COVERAGE_SCALES = ("mass", "none")
ROBOT_AVOIDANCE = ("bvc", "none")
PREDICTORS = ("constant_velocity", "static", "kalman")
CHANCE_FORMS = ("conservative", "paper")
# backup: a plan flies only when its braking backup stays clear of the predicted paths (or as
# the safest candidate); contingency: braking or an evasive backup, and the flown plan and its
# backup kept as the next step's candidate; none: the paper's controller, the first solve as it is
SAFETY_MODES = ("backup", "contingency", "none")
# where the safety stage's escape solves steer: coverage: back to the cell's centroid (the MPC's
# own cost); away: the solve seeded from the safest manoeuvre steers to where it ends
ESCAPE_TARGETS = ("coverage", "away")


def rng_for(seed: int, stream: int) -> np.random.Generator:
    """The generator of one purpose (``STREAM_*``) for a scenario seed."""
    return np.random.default_rng([int(seed), int(stream)])


class ScenarioError(ValueError):
    """A scenario that cannot run; the message names the key and the file."""


@dataclass(frozen=True, slots=True)
class Circle:
    """A round obstacle (``[[environment.circles]]``)."""
    center: Point = setting(parse=point)
    radius: float = setting(parse=number(gt=0))  # [m]


@dataclass(frozen=True, slots=True)
class Component:
    """One Gaussian of the density (``[[density.components]]``)."""
    weight: float = setting(parse=number(gt=0))
    mean: Point = setting(parse=point)  # [m]
    cov: tuple[Point, Point] = setting(parse=cov)  # [m^2], symmetric positive definite


@dataclass(frozen=True, slots=True)
class EnvironmentConfig:
    """The map (``[environment]``): boundary, polygon obstacles, circles."""
    boundary: Polygon = setting(((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)), polygon)
    obstacles: tuple[Polygon, ...] = setting((), list_of(polygon, "a list of polygons"))  # [m]
    circles: tuple[Circle, ...] = setting((), list_of(table(Circle)))


@dataclass(frozen=True, slots=True)
class DensityConfig:
    """The density of interest (``[density]``): explicit or drawn from the seed."""
    components: tuple[Component, ...] = setting((), list_of(table(Component)))
    # used when `components` is empty: drawn from the seed
    random_components: int = setting(2, integer(0))
    random_cov: float = setting(1.75, number(gt=0))  # [m^2] isotropic cov. of each drawn one


@dataclass(frozen=True, slots=True)
class RobotsConfig:
    """The team (``[robots]``): count, dynamics, sensing, starts, input bounds."""
    count: int = setting(6, integer(0))
    dynamics: str = setting("single_integrator", choice(DYNAMICS_NAMES))
    sensing_range: float = setting(5.0, number(gt=0))  # R [m]; cells have radius R/2
    radius: float = setting(0.1, number(gt=0))  # [m]
    # rows [x, y] or [x, y, theta]
    initial: tuple[tuple[float, ...], ...] | None = setting(
        None, optional(rows((2, 3), "[x, y] or [x, y, theta]"))
    )
    u_min: tuple[float, ...] | None = setting(None, optional(inputs))  # None: the dynamics'
    u_max: tuple[float, ...] | None = setting(None, optional(inputs))  # default bounds
    v_max: float = setting(1.5, number(gt=0))  # [m/s] double-integrator speed limit (per axis)
    # [m]; None: 3 * controller.safety_distance
    start_clearance: float | None = setting(None, optional(number(ge=0)))


# The social-force model's goals: a stream of its own (the walkers keep STREAM_HUMANS), §5.
STREAM_SOCIAL_FORCE = 5


def track_path(key, v) -> str:
    """A track file's path ("" for none), or ``builtin:NAME`` for a shipped one; a relative
    path is made absolute when the scenario is loaded (from the file's folder) or resolved
    (from the working directory)."""
    if not isinstance(v, str):
        raise Invalid(key, f"must be a path (a string), got {v!r}")
    return v


@dataclass(frozen=True, slots=True)
class HumansConfig:
    """The people (``[humans]``): which model moves them, how many, size, speed, its keys."""

    model: str = setting("walkers", choice(HUMAN_MODELS))  # which motion model (§5)
    count: int = setting(0, integer(0))  # walkers and social_force; replay: the file says
    radius: float = setting(0.25, number(gt=0))  # [m]
    speed: float = setting(1.0, number(ge=0))  # [m/s] walkers' speed, social force's desired
    turn_sigma: float = setting(1.0, number(ge=0))  # [rad/s] std of the walkers' heading rate
    # replay: the `frame ped x y` file, its time per frame step [s], where in the recording
    # step 0 is [s], recording time per run time, and the map file -> scenario (mirror x -> -x
    # first, then rotate [deg] counter-clockwise about the origin, then add offset [m])
    tracks: str = setting("", track_path)
    track_dt: float = setting(0.4, number(gt=0))  # [s]
    start: float = setting(0.0, number(ge=0))  # [s]
    time_scale: float = setting(1.0, number(gt=0))
    mirror: bool = setting(False, flag)
    rotate: float = setting(0.0, number())  # [deg]
    offset: Point = setting((0.0, 0.0), point)  # [m]
    # social_force: robots repel the pedestrians as other pedestrians do
    react_to_robots: bool = setting(True, flag)
    # rows [x, y, heading]
    initial: tuple[tuple[float, float, float], ...] | None = setting(
        None, optional(rows((3,), "[x, y, heading]"))
    )


@dataclass(frozen=True, slots=True)
class SensingConfig:
    """What the world tells the robots of the humans (docs/design.md §5, "Perception")."""

    noise: float = setting(0.0, number(ge=0))  # sigma [m] per axis and step on a sensed human
    occlusion: bool = setting(False, flag)  # obstacles block the line of sight to a human
    miss_rate: float = setting(0.0, number(ge=0, lt=1))  # chance per step a seen human is not
    # the seed of the noise and miss draws (none: the scenario's seed); another value senses the
    # same episode (same people, maps and starts) through another draw of the same sensor
    seed: int | None = setting(None, optional(integer(0)))


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    """The controller of every robot (``[controller]``) and its parameters."""
    # a built-in, or a user's "package.module:Name" built as Name(robot, spec) (docs/api.md)
    kind: str = setting("hmpcc", choice_or_reference(CONTROLLER_KINDS))
    horizon: int = setting(10, integer(1))  # T
    alpha: float = setting(0.1, number(gt=0, lt=1))  # risk level of the human chance constraint
    safety_distance: float = setting(0.5, number(gt=0))  # D_s [m]
    # HMPCC
    slack_weight: float = setting(100.0, number(gt=0))  # Omega
    input_weight: float = setting(0.1, number(ge=0))  # R = input_weight * I
    # mass: cost sum_j |p^j - C|^2 ; none: M |p^j - C|^2
    coverage_scale: str = setting("mass", choice(COVERAGE_SCALES))
    sqp_iterations: int = setting(3, integer(1))
    sqp_tolerance: float = setting(1e-3, number(ge=0))  # [m] stop SQP when the plan moves less
    robot_avoidance: str = setting("bvc", choice(ROBOT_AVOIDANCE))
    safety: str = setting("backup", choice(SAFETY_MODES))  # the MPC's safety stage
    escape: str = setting("coverage", choice(ESCAPE_TARGETS))  # its escape solves' target
    # a built-in, or a user's "package.module:Name" built as Name(controller, dt) (docs/api.md)
    predictor: str = setting("constant_velocity", choice_or_reference(PREDICTORS))
    history: int = setting(5, integer(2))  # M, sensed positions used by the predictor
    human_cov0: float = setting(0.1, number(gt=0))  # [m^2] isotropic Sigma^0
    human_cov_growth: float = setting(0.1, number(ge=0))  # [m^2] isotropic Q added per step
    # kalman: a constant-velocity Kalman filter per human; q and sigma_v are fitted on recorded
    # pedestrians (benchmarks/fit_kalman.py: q on exact positions, sigma_v on young tracks too),
    # the sensing noise sigma_m is estimated from what the robot senses, from
    # kalman_measurement_noise on
    kalman_accel_noise: float = setting(0.0583, number(gt=0))  # [m^2/s^3] white-accel. PSD
    kalman_measurement_noise: float = setting(0.05, number(gt=0))  # [m] sensing sigma per axis
    kalman_velocity_prior: float = setting(0.8, number(gt=0))  # [m/s] a new track's sigma_v
    # estimate sigma_m online (agents.tracking.SensingNoise); false: kalman_measurement_noise
    kalman_estimate_noise: bool = setting(True, flag)
    kalman_coast_time: float = setting(2.0, number(ge=0))  # [s] an unseen track is kept this long
    # scale the predicted covariances online so the level-p ellipse holds p of the sensed
    # positions, p = 1 - max(alpha, 0.1) (agents.calibration); false: as the model gives them
    kalman_calibrate: bool = setting(True, flag)
    # the chance rows: "conservative" keeps P <= alpha at every Sigma, "paper" the small disk
    chance: str = setting("conservative", choice(CHANCE_FORMS))
    # [m] added to D_s in the QP, to absorb the solver tolerance
    obstacle_margin: float = setting(0.01, number(ge=0))
    max_obstacles: int = setting(6, integer(0))  # reserved obstacle rows per step (nearest first)
    max_humans: int = setting(9, integer(0))  # reserved human rows per step (nearest first)
    max_neighbors: int = setting(5, integer(0))  # reserved neighbour rows per step (nearest first)
    # baseline
    gain: float = setting(0.8, number(gt=0))  # k
    repulsion_range: float = setting(2.0, number(gt=0))  # D_rep [m], > safety_distance
    repulsion_gamma: float = setting(2.0, number(gt=0))
    velocity_gain: float = setting(2.0, number(gt=0))  # k_v [1/s], double integrator
    # real time
    late_ticks: int = setting(3, integer(0))


@dataclass(frozen=True, slots=True)
class RuntimeConfig:
    """How the distributed runtime treats faults (docs/design.md §3)."""

    # lockstep: a robot that misses this many consecutive steps (no command within the step
    # timeout) is dropped from the run, so one silent member cannot stall it for ever
    missed_steps: int = setting(3, integer(1))


@dataclass(frozen=True, slots=True)
class Scenario:
    """A whole scenario: its name, seed, time step, duration and sections."""
    name: str = setting("default", text)
    seed: int = setting(0, integer(0))
    dt: float = setting(0.1, number(gt=0))  # [s]
    duration: float = setting(15.0, number(gt=0))  # [s]
    environment: EnvironmentConfig = setting(factory=EnvironmentConfig)
    density: DensityConfig = setting(factory=DensityConfig)
    robots: RobotsConfig = setting(factory=RobotsConfig)
    humans: HumansConfig = setting(factory=HumansConfig)
    sensing: SensingConfig = setting(factory=SensingConfig)
    controller: ControllerConfig = setting(factory=ControllerConfig)
    runtime: RuntimeConfig = setting(factory=RuntimeConfig)

    @property
    def steps(self) -> int:
        """Number of simulation steps: duration / dt, rounded."""
        return int(round(self.duration / self.dt))


def check_controller(key: str, c: ControllerConfig) -> None:
    """The controller's checks that involve two of its fields (`key`: its table's dotted key)."""
    if c.repulsion_range <= c.safety_distance:
        raise Invalid(
            f"{key}.repulsion_range",
            f"must exceed {key}.safety_distance = {c.safety_distance:g}, "
            f"got {c.repulsion_range:g}",
        )


_CONTROLLER_TABLE = table(ControllerConfig)


def controller_from_table(table: dict, where: str = "<dict>") -> ControllerConfig:
    """A validated `ControllerConfig` from a ``[controller]`` table (a dict), as a scenario has it.

    Absent keys take their defaults.  Raises `ScenarioError` naming `where` and the key, e.g.
    ``robot spec: controller.alpha: must be a number in (0, 1), got 1.0``.
    """
    try:
        c = _CONTROLLER_TABLE("controller", table)
        check_controller("controller", c)
    except Invalid as e:
        raise ScenarioError(f"{where}: {e.key}: {e.msg}") from None
    return c


def default_input_bounds(dynamics: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(u_min, u_max) of a dynamics model when the scenario gives none (the model's defaults)."""
    lo, hi = make_dynamics(dynamics).default_bounds()
    return tuple(float(x) for x in lo), tuple(float(x) for x in hi)
