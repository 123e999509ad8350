"""Typed, frozen scenario configuration (DESIGN §8): the contract of the scenario TOML.

Every parameter has exactly one default, here.  Loading, validation, resolution of the random
parts and writing back live below the dataclasses.
"""

from __future__ import annotations

import importlib.resources
import math
import numbers
import os
import re
import tomllib
from dataclasses import dataclass, field, fields, is_dataclass, replace
from pathlib import Path

import numpy as np
import shapely
import tomli_w

Point = tuple[float, float]
Polygon = tuple[Point, ...]

# One random stream per purpose, so that writing one part out explicitly changes no other.
STREAM_DENSITY = 0
STREAM_INITIAL = 1
STREAM_HUMANS = 2
STREAM_NOISE = 3


def rng_for(seed: int, stream: int) -> np.random.Generator:
    """The generator of one purpose (``STREAM_*``) for a scenario seed."""
    return np.random.default_rng([int(seed), int(stream)])


@dataclass(frozen=True, slots=True)
class Circle:
    center: Point
    radius: float  # [m]


@dataclass(frozen=True, slots=True)
class Component:
    weight: float
    mean: Point  # [m]
    cov: tuple[Point, Point]  # [m^2], symmetric positive definite


@dataclass(frozen=True, slots=True)
class EnvironmentConfig:
    boundary: Polygon = ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0))  # [m]
    obstacles: tuple[Polygon, ...] = ()  # [m]
    circles: tuple[Circle, ...] = ()


@dataclass(frozen=True, slots=True)
class DensityConfig:
    components: tuple[Component, ...] = ()
    random_components: int = 2  # used when `components` is empty: drawn from the seed
    random_cov: float = 1.75  # [m^2] isotropic covariance of each drawn component


@dataclass(frozen=True, slots=True)
class RobotsConfig:
    count: int = 6
    dynamics: str = "single_integrator"  # single_integrator | double_integrator | unicycle
    sensing_range: float = 5.0  # R [m]; cells have radius R/2
    radius: float = 0.1  # [m]
    initial: tuple[tuple[float, ...], ...] | None = None  # rows [x, y] or [x, y, theta]
    u_min: tuple[float, ...] | None = None  # None: the dynamics' default
    u_max: tuple[float, ...] | None = None
    v_max: float = 1.5  # [m/s] double-integrator speed limit (per axis)
    start_clearance: float | None = None  # [m]; None: 3 * controller.safety_distance


@dataclass(frozen=True, slots=True)
class HumansConfig:
    count: int = 0
    radius: float = 0.25  # [m]
    speed: float = 1.0  # [m/s]
    turn_sigma: float = 1.0  # [rad/s] std of the heading rate
    initial: tuple[tuple[float, float, float], ...] | None = None  # rows [x, y, heading]


@dataclass(frozen=True, slots=True)
class ControllerConfig:
    kind: str = "hmpcc"  # hmpcc | baseline
    horizon: int = 10  # T
    alpha: float = 0.1  # risk level of the human chance constraint
    safety_distance: float = 0.5  # D_s [m]
    # HMPCC
    slack_weight: float = 100.0  # Omega
    input_weight: float = 0.1  # R = input_weight * I
    coverage_scale: str = "mass"  # mass: cost sum_j |p^j - C|^2 ; none: M |p^j - C|^2
    sqp_iterations: int = 3
    sqp_tolerance: float = 1e-3  # [m] stop SQP when the plan moves less than this
    robot_avoidance: str = "bvc"  # bvc | none
    predictor: str = "constant_velocity"  # constant_velocity | static
    history: int = 5  # M, sensed positions used by the predictor
    human_cov0: float = 0.1  # [m^2] isotropic Sigma^0
    human_cov_growth: float = 0.1  # [m^2] isotropic Q added per step
    obstacle_margin: float = 0.01  # [m] added to D_s in the QP, to absorb the solver tolerance
    max_obstacles: int = 6  # reserved obstacle rows per step (nearest pieces first)
    max_humans: int = 9  # reserved human rows per step (nearest first)
    max_neighbors: int = 5  # reserved neighbour rows per step (nearest first)
    # baseline
    gain: float = 0.8  # k
    repulsion_range: float = 2.0  # D_rep [m]
    repulsion_gamma: float = 2.0
    velocity_gain: float = 2.0  # k_v [1/s], double integrator
    # real time
    late_ticks: int = 3


@dataclass(frozen=True, slots=True)
class Scenario:
    name: str = "default"
    seed: int = 0
    dt: float = 0.1  # [s]
    duration: float = 15.0  # [s]
    environment: EnvironmentConfig = field(default_factory=EnvironmentConfig)
    density: DensityConfig = field(default_factory=DensityConfig)
    robots: RobotsConfig = field(default_factory=RobotsConfig)
    humans: HumansConfig = field(default_factory=HumansConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)

    @property
    def steps(self) -> int:
        """Number of simulation steps: duration / dt, rounded."""
        return int(round(self.duration / self.dt))


class ScenarioError(ValueError):
    """A scenario that cannot run; the message names the key and the file."""


# -- constants of the contract ---------------------------------------------------------------

DYNAMICS = ("single_integrator", "double_integrator", "unicycle")
INPUT_SIZE = {"single_integrator": 2, "double_integrator": 2, "unicycle": 2}
# Default input bounds per dynamics (velocity [m/s], acceleration [m/s^2], or [v [m/s], w
# [rad/s]]): the authors' +-1.5 on every component.
DEFAULT_U_MIN = {name: (-1.5, -1.5) for name in DYNAMICS}
DEFAULT_U_MAX = {name: (1.5, 1.5) for name in DYNAMICS}
CONTROLLER_KINDS = ("hmpcc", "baseline")
COVERAGE_SCALES = ("mass", "none")
ROBOT_AVOIDANCE = ("bvc", "none")
PREDICTORS = ("constant_velocity", "static")

HUMAN_START_MARGIN = 0.1  # [m] drawn humans keep radius + this from obstacles and the boundary
_DRAW_BATCH = 256  # candidates drawn at a time by the rejection samplers
_DRAW_TRIES = 100_000  # candidates tried before a draw is declared impossible
_SYMMETRY_RTOL = 1e-12  # covariances must be symmetric to this relative tolerance
_SCENARIOS = "scenarios"  # folder of the built-in scenarios, beside this module


class _Invalid(Exception):
    """A bad value at a dotted key; turned into a ScenarioError that also names the file."""

    def __init__(self, key: str, msg: str):
        super().__init__(key, msg)
        self.key = key
        self.msg = msg


# -- value parsers: each takes (dotted key, raw value) and returns the typed value ------------


def _show(v) -> str:
    """A short TOML-like rendering of a raw value for error messages."""
    if isinstance(v, bool | np.bool_):
        return f"{str(bool(v)).lower()} (a bool)"
    if isinstance(v, dict):
        return "a table"
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool | np.bool_)


def _is_real(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool | np.bool_)


def _is_list(v) -> bool:
    return isinstance(v, list | tuple)


def _integer(lo: int):
    what = "a non-negative integer" if lo == 0 else f"an integer >= {lo}"

    def parse(key, v):
        if not _is_int(v) or v < lo:
            raise _Invalid(key, f"must be {what}, got {_show(v)}")
        return int(v)

    return parse


def _number(*, gt: float | None = None, ge: float | None = None, lt: float | None = None):
    if gt == 0 and lt is None:
        what = "a positive number"
    elif ge == 0 and lt is None:
        what = "a non-negative number"
    elif gt is not None and lt is not None:
        what = f"a number in ({gt:g}, {lt:g})"
    else:
        what = "a finite number"

    def parse(key, v):
        ok = _is_real(v) and math.isfinite(v)
        ok = ok and (gt is None or v > gt) and (ge is None or v >= ge) and (lt is None or v < lt)
        if not ok:
            raise _Invalid(key, f"must be {what}, got {_show(v)}")
        return float(v)

    return parse


def _choice(options: tuple[str, ...]):
    def parse(key, v):
        if not isinstance(v, str) or v not in options:
            names = ", ".join(repr(o) for o in options)
            raise _Invalid(key, f"must be one of {names}, got {_show(v)}")
        return v

    return parse


def _text(key, v):
    if not isinstance(v, str) or not v:
        raise _Invalid(key, f"must be a non-empty string, got {_show(v)}")
    return v


def _optional(parse):
    """None stands for "not given" (TOML cannot write it; a dict from code may)."""

    def parse_optional(key, v):
        return None if v is None else parse(key, v)

    return parse_optional


def _vector(key, v, what="a list of numbers") -> tuple[float, ...]:
    if not _is_list(v) or not all(_is_real(x) and math.isfinite(x) for x in v):
        raise _Invalid(key, f"must be {what}, got {_show(v)}")
    return tuple(float(x) for x in v)


def _inputs(key, v) -> tuple[float, ...]:
    out = _vector(key, v, "a list of numbers (one per input)")
    if not out:
        raise _Invalid(key, "must not be empty")
    return out


def _point(key, v) -> Point:
    out = _vector(key, v, "[x, y] (2 numbers)")
    if len(out) != 2:
        raise _Invalid(key, f"must be [x, y] (2 numbers), got {_show(v)}")
    return out


def _polygon(key, v) -> Polygon:
    if not _is_list(v) or len(v) < 3:
        raise _Invalid(key, f"must be a polygon, a list of >= 3 [x, y] vertices, got {_show(v)}")
    pts = tuple(_point(f"{key}[{i}]", p) for i, p in enumerate(v))
    poly = shapely.Polygon(pts)
    if not shapely.is_valid(poly):
        raise _Invalid(key, f"is not a valid polygon ({shapely.is_valid_reason(poly)})")
    if not poly.area > 0.0:
        raise _Invalid(key, "has zero area")
    return pts


def _polygons(key, v) -> tuple[Polygon, ...]:
    if not _is_list(v):
        raise _Invalid(key, f"must be a list of polygons, got {_show(v)}")
    return tuple(_polygon(f"{key}[{i}]", p) for i, p in enumerate(v))


def _cov(key, v) -> tuple[Point, Point]:
    if not _is_list(v) or len(v) != 2:
        raise _Invalid(key, f"must be a 2 x 2 matrix [[a, b], [b, c]], got {_show(v)}")
    (a, b), (c, d) = (_point(f"{key}[{i}]", row) for i, row in enumerate(v))
    if abs(b - c) > _SYMMETRY_RTOL * (abs(b) + abs(c)):
        raise _Invalid(key, f"must be symmetric, got {_show(v)}")
    if not (a > 0.0 and a * d - b * c > 0.0):
        raise _Invalid(key, f"must be positive definite, got {_show(v)}")
    return ((a, b), (c, d))


def _rows(lengths: tuple[int, ...], what: str):
    def parse(key, v):
        if not _is_list(v):
            raise _Invalid(key, f"must be a list of rows {what}, got {_show(v)}")
        rows = tuple(_vector(f"{key}[{i}]", row, what) for i, row in enumerate(v))
        for i, row in enumerate(rows):
            if len(row) not in lengths:
                raise _Invalid(f"{key}[{i}]", f"must be {what}, got {_show(v[i])}")
        return rows

    return parse


def _table(cls, spec: dict, *, required: bool = False):
    """Parse a TOML table into `cls`; unknown keys are refused, absent keys take the default."""

    def parse(key, v):
        if not isinstance(v, dict):
            raise _Invalid(key, f"must be a table, got {_show(v)}")
        prefix = f"{key}." if key else ""
        for k in v:
            if k not in spec:
                known = ", ".join(spec)
                raise _Invalid(f"{prefix}{k}", f"unknown key (known keys: {known})")
        if required:
            for k in spec:
                if k not in v:
                    raise _Invalid(f"{prefix}{k}", "missing")
        return cls(**{k: spec[k](f"{prefix}{k}", x) for k, x in v.items()})

    return parse


def _list_of(parse_item):
    def parse(key, v):
        if not _is_list(v):
            raise _Invalid(key, f"must be a list, got {_show(v)}")
        return tuple(parse_item(f"{key}[{i}]", x) for i, x in enumerate(v))

    return parse


# One parser per dataclass field, so that every field is both readable and checked.
_CIRCLE = {"center": _point, "radius": _number(gt=0)}
_COMPONENT = {"weight": _number(gt=0), "mean": _point, "cov": _cov}
_ENVIRONMENT = {
    "boundary": _polygon,
    "obstacles": _polygons,
    "circles": _list_of(_table(Circle, _CIRCLE, required=True)),
}
_DENSITY = {
    "components": _list_of(_table(Component, _COMPONENT, required=True)),
    "random_components": _integer(0),
    "random_cov": _number(gt=0),
}
_ROBOTS = {
    "count": _integer(0),
    "dynamics": _choice(DYNAMICS),
    "sensing_range": _number(gt=0),
    "radius": _number(gt=0),
    "initial": _optional(_rows((2, 3), "[x, y] or [x, y, theta]")),
    "u_min": _optional(_inputs),
    "u_max": _optional(_inputs),
    "v_max": _number(gt=0),
    "start_clearance": _optional(_number(ge=0)),
}
_HUMANS = {
    "count": _integer(0),
    "radius": _number(gt=0),
    "speed": _number(ge=0),
    "turn_sigma": _number(ge=0),
    "initial": _optional(_rows((3,), "[x, y, heading]")),
}
_CONTROLLER = {
    "kind": _choice(CONTROLLER_KINDS),
    "horizon": _integer(1),
    "alpha": _number(gt=0, lt=1),
    "safety_distance": _number(gt=0),
    "slack_weight": _number(gt=0),
    "input_weight": _number(ge=0),
    "coverage_scale": _choice(COVERAGE_SCALES),
    "sqp_iterations": _integer(1),
    "sqp_tolerance": _number(ge=0),
    "robot_avoidance": _choice(ROBOT_AVOIDANCE),
    "predictor": _choice(PREDICTORS),
    "history": _integer(2),
    "human_cov0": _number(gt=0),
    "human_cov_growth": _number(ge=0),
    "obstacle_margin": _number(ge=0),
    "max_obstacles": _integer(0),
    "max_humans": _integer(0),
    "max_neighbors": _integer(0),
    "gain": _number(gt=0),
    "repulsion_range": _number(gt=0),
    "repulsion_gamma": _number(gt=0),
    "velocity_gain": _number(gt=0),
    "late_ticks": _integer(0),
}
_SCENARIO = {
    "name": _text,
    "seed": _integer(0),
    "dt": _number(gt=0),
    "duration": _number(gt=0),
    "environment": _table(EnvironmentConfig, _ENVIRONMENT),
    "density": _table(DensityConfig, _DENSITY),
    "robots": _table(RobotsConfig, _ROBOTS),
    "humans": _table(HumansConfig, _HUMANS),
    "controller": _table(ControllerConfig, _CONTROLLER),
}
# The specs by dataclass, for the test that each covers exactly the fields.
SPECS = {
    Circle: _CIRCLE,
    Component: _COMPONENT,
    EnvironmentConfig: _ENVIRONMENT,
    DensityConfig: _DENSITY,
    RobotsConfig: _ROBOTS,
    HumansConfig: _HUMANS,
    ControllerConfig: _CONTROLLER,
    Scenario: _SCENARIO,
}


# -- free space ------------------------------------------------------------------------------


class _FreeSpace:
    """The environment as shapely geometry, for the start checks and the rejection samplers."""

    def __init__(self, env: EnvironmentConfig):
        self.boundary = shapely.Polygon(env.boundary)
        self.ring = self.boundary.exterior
        self.obstacles = [shapely.Polygon(o) for o in env.obstacles]
        self.union = shapely.union_all(self.obstacles) if self.obstacles else None
        self.centers = np.array([c.center for c in env.circles], float).reshape(-1, 2)  # [m]
        self.radii = np.array([c.radius for c in env.circles], float)  # [m]
        for g in (self.boundary, self.ring, self.union):
            if g is not None:
                shapely.prepare(g)

    def circle_gap(self, xy: np.ndarray) -> np.ndarray:
        """(N, C) [m] distance from each point to each circle's rim, negative inside."""
        d = np.linalg.norm(xy[:, None, :] - self.centers[None, :, :], axis=2)
        return d - self.radii[None, :]

    def clear_of_obstacles(self, xy: np.ndarray, clearance: float) -> np.ndarray:
        """(N,) bool: the point lies outside every obstacle and at least `clearance` [m] away."""
        ok = np.ones(len(xy), bool)
        if self.union is not None:
            ok &= ~shapely.intersects_xy(self.union, xy[:, 0], xy[:, 1])
            ok &= shapely.distance(self.union, shapely.points(xy)) >= clearance
        if len(self.radii):
            gap = self.circle_gap(xy)
            ok &= np.all((gap > 0.0) & (gap >= clearance), axis=1)
        return ok

    def clear_of_boundary(self, xy: np.ndarray, clearance: float) -> np.ndarray:
        """(N,) bool: the point lies inside the boundary and at least `clearance` [m] from it."""
        ok = shapely.contains_xy(self.boundary, xy[:, 0], xy[:, 1])
        return ok & (shapely.distance(self.ring, shapely.points(xy)) >= clearance)

    def free(self, xy: np.ndarray) -> np.ndarray:
        """(N,) bool: the point lies in the free space (inside the boundary, outside obstacles)."""
        return self.clear_of_boundary(xy, 0.0) & self.clear_of_obstacles(xy, 0.0)

    def draw(self, rng, n, accept, min_sep, key, why) -> np.ndarray:
        """`n` points (n, 2) [m] uniform over the points that `accept`, `min_sep` [m] apart.

        Candidates come uniform from the bounding box in batches (so the draw only depends on
        the generator and the geometry); each candidate that `accept`s is kept if it is at least
        `min_sep` from the points kept before it.
        """
        out = np.empty((0, 2))
        lo, hi = np.array(self.boundary.bounds[:2]), np.array(self.boundary.bounds[2:])
        tries = 0
        while len(out) < n:
            if tries >= _DRAW_TRIES:
                raise _Invalid(
                    key, f"could not draw {n} points ({why}) after {tries} tries; found {len(out)}"
                )
            cand = rng.uniform(lo, hi, size=(_DRAW_BATCH, 2))
            tries += _DRAW_BATCH
            for p in cand[accept(cand)]:
                if len(out) and np.min(np.linalg.norm(out - p, axis=1)) < min_sep:
                    continue
                out = np.vstack([out, p])
                if len(out) == n:
                    break
        return out


def _min_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) [m] distance from each row of a (N, 2) to the nearest row of b (M, 2); inf if M = 0."""
    if len(b) == 0:
        return np.full(len(a), np.inf)
    return np.min(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2), axis=1)


# -- cross-field checks ----------------------------------------------------------------------


def _check_starts(key: str, rows, space: _FreeSpace) -> None:
    """Explicit starts must lie inside the boundary (edge included) and outside every obstacle."""
    if not rows:
        return
    xy = np.array([r[:2] for r in rows], float)
    outside = ~shapely.intersects_xy(space.boundary, xy[:, 0], xy[:, 1])
    hits = [(i, "outside environment.boundary") for i in np.flatnonzero(outside)]
    for k, obstacle in enumerate(space.obstacles):
        inside = shapely.contains_xy(obstacle, xy[:, 0], xy[:, 1])
        hits += [(i, f"inside environment.obstacles[{k}]") for i in np.flatnonzero(inside)]
    if len(space.radii):
        for i, k in zip(*np.nonzero(space.circle_gap(xy) < 0.0), strict=True):
            hits.append((i, f"inside environment.circles[{k}]"))
    if hits:
        i, where = min(hits)
        raise _Invalid(f"{key}[{i}]", f"start ({xy[i, 0]:g}, {xy[i, 1]:g}) lies {where}")


def _check(s: Scenario) -> None:
    """Checks that involve more than one field (the single values are checked by the parsers)."""
    if s.duration < s.dt:
        raise _Invalid("duration", f"must be at least dt = {s.dt:g} s, got {s.duration:g}")
    env = s.environment
    space = _FreeSpace(env)
    for k, obstacle in enumerate(space.obstacles):
        if not space.boundary.covers(obstacle):
            raise _Invalid(f"environment.obstacles[{k}]", "must lie inside environment.boundary")
    for k, circle in enumerate(env.circles):
        c = shapely.Point(circle.center)
        if not space.boundary.covers(c) or space.ring.distance(c) < circle.radius:
            raise _Invalid(f"environment.circles[{k}]", "must lie inside environment.boundary")
    if not s.density.components and s.density.random_components == 0:
        raise _Invalid(
            "density.components", "give components, or random_components > 0 (a random mixture)"
        )
    r = s.robots
    n_u = INPUT_SIZE[r.dynamics]
    for name in ("u_min", "u_max"):
        given = getattr(r, name)
        if given is not None and len(given) != n_u:
            raise _Invalid(
                f"robots.{name}",
                f"must have {n_u} numbers (the input size of {r.dynamics}), got {len(given)}",
            )
    u_min = np.array(r.u_min if r.u_min is not None else DEFAULT_U_MIN[r.dynamics])
    u_max = np.array(r.u_max if r.u_max is not None else DEFAULT_U_MAX[r.dynamics])
    if not np.all(u_min < u_max):
        raise _Invalid(
            "robots.u_min",
            f"must be below robots.u_max in every component, got {u_min.tolist()} and "
            f"{u_max.tolist()}",
        )
    for key, cfg in (("robots", r), ("humans", s.humans)):
        if cfg.initial is not None and len(cfg.initial) != cfg.count:
            raise _Invalid(
                f"{key}.initial",
                f"must have exactly {key}.count = {cfg.count} rows, got {len(cfg.initial)}",
            )
        _check_starts(f"{key}.initial", cfg.initial, space)
    c = s.controller
    if c.repulsion_range <= c.safety_distance:
        raise _Invalid(
            "controller.repulsion_range",
            f"must exceed controller.safety_distance = {c.safety_distance:g}, "
            f"got {c.repulsion_range:g}",
        )


# -- resolution of the random parts ----------------------------------------------------------


def _draw_density(s: Scenario, space: _FreeSpace) -> tuple[Component, ...]:
    """`random_components` components: means uniform over the free space, equal weights."""
    d = s.density
    rng = rng_for(s.seed, STREAM_DENSITY)
    means = space.draw(
        rng, d.random_components, space.free, 0.0, "density.random_components", "in free space"
    )
    w = 1.0 / d.random_components
    cov = ((d.random_cov, 0.0), (0.0, d.random_cov))
    return tuple(Component(weight=w, mean=(float(x), float(y)), cov=cov) for x, y in means)


def _draw_starts(s: Scenario, space: _FreeSpace, start_clearance: float):
    """Initial rows of humans then robots, each group drawn from its own child stream."""
    r, h = s.robots, s.humans
    d_s = s.controller.safety_distance
    rng_humans, rng_robots = rng_for(s.seed, STREAM_INITIAL).spawn(2)
    robots_given = np.array([row[:2] for row in r.initial or ()], float).reshape(-1, 2)

    humans = h.initial
    if humans is None:
        keep = h.radius + HUMAN_START_MARGIN

        def human_ok(xy):
            ok = space.clear_of_boundary(xy, keep) & space.clear_of_obstacles(xy, keep)
            return ok & (_min_distance(xy, robots_given) >= start_clearance)

        why = (
            f"{keep:g} m from obstacles and the boundary, {2 * h.radius:g} m apart, "
            f"{start_clearance:g} m from given robot starts"
        )
        xy = space.draw(rng_humans, h.count, human_ok, 2.0 * h.radius, "humans.initial", why)
        heading = rng_humans.uniform(-np.pi, np.pi, size=h.count)  # [rad]
        humans = tuple(
            (float(x), float(y), float(t)) for (x, y), t in zip(xy, heading, strict=True)
        )

    robots = r.initial
    if robots is None:
        humans_xy = np.array([row[:2] for row in humans], float).reshape(-1, 2)

        def robot_ok(xy):
            ok = space.clear_of_boundary(xy, d_s) & space.clear_of_obstacles(xy, start_clearance)
            return ok & (_min_distance(xy, humans_xy) >= start_clearance)

        why = (
            f"{start_clearance:g} m from obstacles and humans, {d_s:g} m from the boundary, "
            f"{2 * r.radius:g} m apart"
        )
        xy = space.draw(rng_robots, r.count, robot_ok, 2.0 * r.radius, "robots.initial", why)
        theta = rng_robots.uniform(-np.pi, np.pi, size=r.count)  # [rad]
        robots = tuple((float(x), float(y), float(t)) for (x, y), t in zip(xy, theta, strict=True))
    else:
        robots = tuple(tuple(row) + (0.0,) * (3 - len(row)) for row in robots)
    return humans, robots


def resolve(s: Scenario) -> Scenario:
    """The scenario with every random or defaulted part made explicit (no None left).

    - density: with no `components`, `random_components` components are drawn from
      ``rng_for(seed, STREAM_DENSITY)``: means uniform over the free space (boundary minus
      obstacles and circles), equal weights summing to 1, covariance ``random_cov * I``;
    - starts, from ``rng_for(seed, STREAM_INITIAL)`` (one child stream for humans, one for
      robots, so that writing the humans out does not move the robots): drawn humans first,
      uniform over the free space, ``radius + HUMAN_START_MARGIN`` from obstacles and the
      boundary, two radii apart and ``start_clearance`` from given robot starts; then drawn
      robots, ``start_clearance`` from obstacles and humans, ``controller.safety_distance``
      from the boundary and two robot radii from each other.  Robot rows are [x, y, theta]
      (theta drawn uniform in [-pi, pi), or 0 for a given [x, y] row); human rows
      [x, y, heading];
    - `robots.u_min`/`u_max` from the dynamics' defaults, `robots.start_clearance` =
      3 * `controller.safety_distance`.

    The density and the starts use separate streams, so that making the density explicit does
    not move the starts.  Resolving a resolved scenario returns an equal scenario.  Raises
    `ScenarioError` if `s` is invalid or if no starts keeping the clearances are found.
    """
    s = scenario_from_dict(_raw_dict(s), source=f"scenario {s.name!r}")
    space = _FreeSpace(s.environment)
    try:
        density = s.density
        if not density.components:
            density = replace(density, components=_draw_density(s, space))
        r = s.robots
        clearance = 3.0 * s.controller.safety_distance
        if r.start_clearance is not None:
            clearance = r.start_clearance
        humans, robots = _draw_starts(s, space, clearance)
    except _Invalid as e:
        raise ScenarioError(f"scenario {s.name!r}: {e.key}: {e.msg}") from None
    robots_cfg = replace(
        r,
        initial=robots,
        u_min=r.u_min if r.u_min is not None else DEFAULT_U_MIN[r.dynamics],
        u_max=r.u_max if r.u_max is not None else DEFAULT_U_MAX[r.dynamics],
        start_clearance=clearance,
    )
    return replace(s, density=density, robots=robots_cfg, humans=replace(s.humans, initial=humans))


# -- reading and writing ---------------------------------------------------------------------


def scenario_from_dict(d: dict, source: str = "<dict>") -> Scenario:
    """A validated (unresolved) scenario from a TOML-shaped dict; `d` is not modified.

    Raises `ScenarioError` naming `source` and the dotted key, e.g.
    ``crowd.toml: robots.count: must be a non-negative integer, got -1``.
    """
    try:
        s = _table(Scenario, _SCENARIO)("", d)
        _check(s)
    except _Invalid as e:
        raise ScenarioError(f"{source}: {e.key or '(top level)'}: {e.msg}") from None
    return s


def controller_from_dict(
    d: dict, source: str = "<dict>", *, complete: bool = False
) -> ControllerConfig:
    """A validated `ControllerConfig` from a ``[controller]``-shaped dict, by the rules of the
    scenario file (the protocol decodes the map's controller with it); ``complete``: every key
    must be given.  Raises `ScenarioError` naming `source` and the key."""
    try:
        return _table(ControllerConfig, _CONTROLLER, required=complete)("controller", d)
    except _Invalid as e:
        raise ScenarioError(f"{source}: {e.key}: {e.msg}") from None


def _plain(v):
    """Dataclasses to dicts and tuples to lists, recursively, dropping None fields."""
    if is_dataclass(v):
        out = {}
        for f in fields(v):
            x = getattr(v, f.name)
            if x is not None:
                out[f.name] = _plain(x)
        return out
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    return v


def _raw_dict(s: Scenario) -> dict:
    """The scenario as a TOML-shaped dict, as it stands (None fields left out)."""
    return _plain(s)


def scenario_to_dict(s: Scenario) -> dict:
    """The resolved scenario as a TOML-shaped dict: every field, defaults included, no None."""
    return _plain(resolve(s))


def dump_scenario(s: Scenario, path: str | os.PathLike) -> None:
    """Write the resolved scenario to `path` as TOML (floats round-trip bit-identically)."""
    d = scenario_to_dict(s)
    header = (
        f"# Scenario {d['name']!r}, resolved: every field written, random parts made explicit.\n"
        "# Running this file reproduces the run it was written for.\n\n"
    )
    Path(path).write_text(header + _compact(tomli_w.dumps(d)), encoding="utf-8")


# An innermost array of numbers as tomli_w writes it: one item per line.  Strings never hold a
# raw newline in tomli_w's output (it escapes them), so only arrays match.
_NUMBER_ARRAY = re.compile(r"\[\n((?:[ ]+[-+0-9.eE]+,\n)+)[ ]*\]")


def _compact(text: str) -> str:
    """tomli_w's output with each innermost array of numbers on one line: [x, y] rows."""

    def one_line(m: re.Match) -> str:
        items = (item.strip() for item in m.group(1).split(",\n"))
        return "[" + ", ".join(item for item in items if item) + "]"

    return _NUMBER_ARRAY.sub(one_line, text)


def _builtin_dir():
    return importlib.resources.files(__package__ or "world").joinpath(_SCENARIOS)


def builtin_names() -> tuple[str, ...]:
    """The names of the built-in scenarios (world/scenarios/NAME.toml), sorted."""
    names = (f.name[: -len(".toml")] for f in _builtin_dir().iterdir() if f.name.endswith(".toml"))
    return tuple(sorted(names))


def load_scenario(source: str | os.PathLike) -> Scenario:
    """A validated (unresolved) scenario from a built-in name or a TOML file path.

    A string that is a built-in name (see `builtin_names`) loads world/scenarios/NAME.toml;
    anything else is a path.  Raises `ScenarioError` for a missing file, bad TOML, unknown keys
    or bad values, naming the file and the dotted key.
    """
    if isinstance(source, str) and source in builtin_names():
        label = f"{source}.toml"
        text = _builtin_dir().joinpath(label).read_text(encoding="utf-8")
    else:
        label = os.fspath(source)
        try:
            text = Path(label).read_text(encoding="utf-8")
        except OSError as e:
            known = ", ".join(builtin_names())
            raise ScenarioError(
                f"{label}: cannot read the scenario ({e.strerror}); "
                f"give a built-in name ({known}) or a path to a TOML file"
            ) from None
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{label}: invalid TOML: {e}") from None
    return scenario_from_dict(d, source=label)


def with_overrides(
    s: Scenario,
    *,
    seed: int | None = None,
    robots: int | None = None,
    humans: int | None = None,
    duration: float | None = None,
    controller: str | None = None,
    dynamics: str | None = None,
) -> Scenario:
    """The command line's overrides applied to `s`, then resolved (None leaves a field alone).

    The rule: overrides apply to `s` as it stands, then `resolve` draws whatever is still
    random.  So pass the scenario as loaded (unresolved): a new `seed` then re-draws exactly
    the parts the file leaves random, and keeps what the file writes out.  A resolved scenario
    (a run's scenario.toml) has nothing random left, so a new seed changes only the human
    motion and noise streams.  A changed `robots` or `humans` count drops an `initial` of the
    wrong length, which is then drawn.  Explicit input bounds stay when `dynamics` changes
    (every model has 2 inputs).  Bad values raise `ScenarioError` naming the key, e.g.
    ``robots.count``.
    """
    d = _raw_dict(s)
    if seed is not None:
        d["seed"] = seed
    if duration is not None:
        d["duration"] = duration
    if controller is not None:
        d["controller"]["kind"] = controller
    if dynamics is not None:
        d["robots"]["dynamics"] = dynamics
    for key, count in (("robots", robots), ("humans", humans)):
        if count is None:
            continue
        d[key]["count"] = count
        initial = d[key].get("initial")
        if initial is not None and len(initial) != count:
            del d[key]["initial"]
    return resolve(scenario_from_dict(d, source=f"scenario {s.name!r} with overrides"))
