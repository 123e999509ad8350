"""Validation of a whole scenario: the field parsers, then the checks across fields."""

from __future__ import annotations

import numpy as np
import shapely

from hmpcc.contract.scenario.config import (
    CONTROLLER_KINDS,
    PREDICTORS,
    ControllerConfig,
    Scenario,
    ScenarioError,
    check_controller,
    default_input_bounds,
)
from hmpcc.contract.scenario.fields import Invalid, table
from hmpcc.contract.scenario.limits import check_limits
from hmpcc.contract.scenario.plugins import import_reference
from hmpcc.contract.scenario.replay import check_replay
from hmpcc.contract.scenario.space import FreeSpace
from hmpcc.model.dynamics import make_dynamics

_SCENARIO_TABLE = table(Scenario)


def scenario_from_dict(d: dict, source: str = "<dict>") -> Scenario:
    """A validated (unresolved) scenario from a TOML-shaped dict; `d` is not modified.

    Raises `ScenarioError` naming `source` and the dotted key, e.g.
    ``crowd.toml: robots.count: must be a non-negative integer, got -1``.
    """
    try:
        s = _SCENARIO_TABLE("", d)
        check_scenario(s)
    except Invalid as e:
        raise ScenarioError(f"{source}: {e.key or '(top level)'}: {e.msg}") from None
    return s


def check_starts(key: str, rows, space: FreeSpace) -> None:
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
        raise Invalid(f"{key}[{i}]", f"start ({xy[i, 0]:g}, {xy[i, 1]:g}) lies {where}")


def check_scenario(s: Scenario) -> None:
    """Checks that involve more than one field (the single values are checked by the parsers),
    and the stated limits, first (nothing is built from a value beyond its bound)."""
    check_limits(s)
    if s.duration < s.dt:
        raise Invalid("duration", f"must be at least dt = {s.dt:g} s, got {s.duration:g}")
    env = s.environment
    space = FreeSpace(env)
    for k, obstacle in enumerate(space.obstacles):
        if not space.boundary.covers(obstacle):
            raise Invalid(f"environment.obstacles[{k}]", "must lie inside environment.boundary")
    for k, circle in enumerate(env.circles):
        c = shapely.Point(circle.center)
        if not space.boundary.covers(c) or space.ring.distance(c) < circle.radius:
            raise Invalid(f"environment.circles[{k}]", "must lie inside environment.boundary")
    if not s.density.components and s.density.random_components == 0:
        raise Invalid(
            "density.components", "give components, or random_components > 0 (a random mixture)"
        )
    r = s.robots
    n_u = make_dynamics(r.dynamics).nu
    for name in ("u_min", "u_max"):
        given = getattr(r, name)
        if given is not None and len(given) != n_u:
            raise Invalid(
                f"robots.{name}",
                f"must have {n_u} numbers (the input size of {r.dynamics}), got {len(given)}",
            )
    lo, hi = default_input_bounds(r.dynamics)
    u_min = np.array(r.u_min if r.u_min is not None else lo)
    u_max = np.array(r.u_max if r.u_max is not None else hi)
    if not np.all(u_min < u_max):
        raise Invalid(
            "robots.u_min",
            f"must be below robots.u_max in every component, got {u_min.tolist()} and "
            f"{u_max.tolist()}",
        )
    if s.humans.model == "replay":  # the recording says who is there, not count/initial
        check_replay(s.humans, space.boundary, s.duration)
    for key, cfg in (("robots", r), ("humans", s.humans)):
        if key == "humans" and s.humans.model == "replay":
            continue
        if cfg.initial is not None and len(cfg.initial) != cfg.count:
            raise Invalid(
                f"{key}.initial",
                f"must have exactly {key}.count = {cfg.count} rows, got {len(cfg.initial)}",
            )
        check_starts(f"{key}.initial", cfg.initial, space)
    check_controller("controller", s.controller)


def check_plugins(c: ControllerConfig) -> None:
    """Import the user's controller and predictor that `c` names (``package.module:Name``),
    building nothing: a name that cannot be imported fails here, before a run starts, with the
    `PluginError` (naming the key) that a robot process would raise."""
    if c.kind not in CONTROLLER_KINDS:
        import_reference(c.kind, "controller.kind")
    if c.predictor not in PREDICTORS:
        import_reference(c.predictor, "controller.predictor")
