"""Stated bounds on every scenario value that could hang a run, overflow or exhaust memory.

The field parsers check each value's kind and sign (`config`); these bounds check its size, on
the parsed scenario, before anything is built from it (docs/design.md §8, "Limits").  They are
generous for real use and stop what no run can survive: ``dt = 1e-300`` (a run that never
ends), ``sensing_range = 1e308`` (overflow in the geometry), ``controller.horizon = 1e6`` (a QP
that fills the memory), a boundary of millions of vertices (a solver that never returns).  The
map (`RobotSpec`) a robot decodes is held to the same bounds.
"""

from __future__ import annotations

from hmpcc.contract.scenario.fields import Invalid

MAX_FILE_BYTES = 4 * 2**20  # [bytes] a scenario file (a resolved 256-robot file is ~50 kB)
MAX_NAME = 100  # [characters] the scenario's name (it goes into folder names)
MAX_SEED = 2**63 - 1  # it travels and is recorded as an int64
MIN_DT, MAX_DT = 1e-4, 10.0  # [s]
MAX_STEPS = 1_000_000  # round(duration / dt)
MAX_COORD = 1e6  # [m] every coordinate, radius, range and distance (squares stay far from overflow)
MAX_VERTICES = 1000  # of one polygon (boundary or obstacle)
MAX_OBSTACLES = 1000  # polygons
MAX_CIRCLES = 1000
MAX_OBSTACLE_VERTICES = 20_000  # of all the obstacle polygons together
MAX_COMPONENTS = 1000  # density components, given or drawn
MAX_ROBOTS = 256  # one OS process each
MAX_HUMANS = 1000
MAX_RATE = 1e3  # [m/s, rad/s, m/s^2] input bounds, v_max, humans.speed, humans.turn_sigma
MAX_WEIGHT = 1e12  # weights, gains and covariances [m^2] (their products stay finite)
MAX_HORIZON = 200  # T: the QP grows with T times the reserved rows
MAX_SQP_ITERATIONS = 100
MAX_HISTORY = 1000  # M
MAX_RESERVED_ROWS = 100  # controller.max_obstacles, max_humans, max_neighbors
MAX_TICKS = 10_000  # controller.late_ticks, runtime.missed_steps

_COORD_SCALARS = (
    "robots.sensing_range", "robots.radius", "robots.start_clearance", "humans.radius",
    "controller.safety_distance", "controller.sqp_tolerance", "controller.obstacle_margin",
    "controller.repulsion_range", "sensing.noise",
)
_RATE_SCALARS = ("robots.v_max", "humans.speed", "humans.turn_sigma")
_WEIGHT_SCALARS = (
    "density.random_cov", "controller.slack_weight", "controller.input_weight",
    "controller.human_cov0", "controller.human_cov_growth", "controller.gain",
    "controller.repulsion_gamma", "controller.velocity_gain", "controller.kalman_accel_noise",
    "controller.kalman_measurement_noise", "controller.kalman_velocity_prior",
    "controller.kalman_coast_time",
)
_INT_SCALARS = {
    "seed": MAX_SEED, "robots.count": MAX_ROBOTS, "humans.count": MAX_HUMANS,
    "density.random_components": MAX_COMPONENTS, "controller.horizon": MAX_HORIZON,
    "controller.sqp_iterations": MAX_SQP_ITERATIONS, "controller.history": MAX_HISTORY,
    "controller.max_obstacles": MAX_RESERVED_ROWS, "controller.max_humans": MAX_RESERVED_ROWS,
    "controller.max_neighbors": MAX_RESERVED_ROWS, "controller.late_ticks": MAX_TICKS,
    "runtime.missed_steps": MAX_TICKS,
}


def _get(s, dotted: str):
    for part in dotted.split("."):
        s = getattr(s, part)
    return s


def _at_most(key: str, value, limit, what: str = "") -> None:
    if value is not None and abs(value) > limit:
        raise Invalid(key, f"must be at most {limit:g}{what} in magnitude (a stated limit, "
                           f"docs/design.md §8), got {value:g}")


def _point(key: str, xy) -> None:
    for x in xy[:2]:
        _at_most(key, x, MAX_COORD, " m")


def _points(key: str, rows) -> None:
    for i, row in enumerate(rows or ()):
        _point(f"{key}[{i}]", row)


def check_counts(key: str, items, limit: int, what: str) -> None:
    if len(items) > limit:
        raise Invalid(key, f"must have at most {limit} {what} (a stated limit, "
                           f"docs/design.md §8), got {len(items)}")


def _check_environment(env) -> None:
    check_counts("environment.boundary", env.boundary, MAX_VERTICES, "vertices")
    _points("environment.boundary", env.boundary)
    check_counts("environment.obstacles", env.obstacles, MAX_OBSTACLES, "polygons")
    total = 0
    for k, polygon in enumerate(env.obstacles):
        check_counts(f"environment.obstacles[{k}]", polygon, MAX_VERTICES, "vertices")
        _points(f"environment.obstacles[{k}]", polygon)
        total += len(polygon)
    if total > MAX_OBSTACLE_VERTICES:
        raise Invalid("environment.obstacles", f"must have at most {MAX_OBSTACLE_VERTICES} "
                                               f"vertices in all (a stated limit), got {total}")
    check_counts("environment.circles", env.circles, MAX_CIRCLES, "circles")
    for k, c in enumerate(env.circles):
        _point(f"environment.circles[{k}].center", c.center)
        _at_most(f"environment.circles[{k}].radius", c.radius, MAX_COORD, " m")


def _check_density(d) -> None:
    check_counts("density.components", d.components, MAX_COMPONENTS, "components")
    for k, c in enumerate(d.components):
        _at_most(f"density.components[{k}].weight", c.weight, MAX_WEIGHT)
        _point(f"density.components[{k}].mean", c.mean)
        for row in c.cov:
            for x in row:
                _at_most(f"density.components[{k}].cov", x, MAX_WEIGHT, " m^2")


def check_limits(s) -> None:
    """Raise `Invalid` (naming the key) for the first value of `s` beyond its stated bound."""
    if len(s.name) > MAX_NAME:
        raise Invalid("name", f"must have at most {MAX_NAME} characters, got {len(s.name)}")
    for key, limit in _INT_SCALARS.items():
        _at_most(key, _get(s, key), limit)
    if not MIN_DT <= s.dt <= MAX_DT:
        raise Invalid("dt", f"must be between {MIN_DT:g} and {MAX_DT:g} s (a stated limit, "
                            f"docs/design.md §8), got {s.dt:g}")
    if s.duration / s.dt > MAX_STEPS:
        raise Invalid("duration", f"gives {s.duration / s.dt:.3g} steps of dt = {s.dt:g} s, "
                                  f"more than the stated limit of {MAX_STEPS}")
    for key in _COORD_SCALARS:
        _at_most(key, _get(s, key), MAX_COORD, " m")
    for key in _RATE_SCALARS:
        _at_most(key, _get(s, key), MAX_RATE)
    for key in _WEIGHT_SCALARS:
        _at_most(key, _get(s, key), MAX_WEIGHT)
    for name in ("u_min", "u_max"):
        for x in getattr(s.robots, name) or ():
            _at_most(f"robots.{name}", x, MAX_RATE)
    _check_environment(s.environment)
    _check_density(s.density)
    _points("robots.initial", s.robots.initial)
    _points("humans.initial", s.humans.initial)
