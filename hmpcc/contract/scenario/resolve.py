"""Resolution of a scenario's random and defaulted parts (docs/design.md §8)."""

from __future__ import annotations

import os
from dataclasses import fields, is_dataclass, replace

import numpy as np

from hmpcc.contract.scenario.config import (
    STREAM_DENSITY,
    STREAM_INITIAL,
    Component,
    Scenario,
    ScenarioError,
    default_input_bounds,
    rng_for,
)
from hmpcc.contract.scenario.fields import Invalid
from hmpcc.contract.scenario.replay import absolute_tracks, replay_at, replay_tracks
from hmpcc.contract.scenario.space import FreeSpace, min_distance
from hmpcc.contract.scenario.validate import scenario_from_dict

HUMAN_START_MARGIN = 0.1  # [m] drawn humans keep radius + this from obstacles and the boundary


def plain(v):
    """Dataclasses to dicts and tuples to lists, recursively, dropping None fields: the
    scenario as a TOML-shaped dict, as it stands."""
    if is_dataclass(v):
        out = {}
        for f in fields(v):
            x = getattr(v, f.name)
            if x is not None:
                out[f.name] = plain(x)
        return out
    if isinstance(v, tuple | list):
        return [plain(x) for x in v]
    return v


def _draw_density(s: Scenario, space: FreeSpace) -> tuple[Component, ...]:
    """`random_components` components: means uniform over the free space, equal weights."""
    d = s.density
    rng = rng_for(s.seed, STREAM_DENSITY)
    means = space.draw(
        rng, d.random_components, space.free, 0.0, "density.random_components", "in free space"
    )
    w = 1.0 / d.random_components
    cov = ((d.random_cov, 0.0), (0.0, d.random_cov))
    return tuple(Component(weight=w, mean=(float(x), float(y)), cov=cov) for x, y in means)


def _draw_starts(s: Scenario, space: FreeSpace, start_clearance: float):
    """Initial rows of humans then robots, each group drawn from its own child stream."""
    r, h = s.robots, s.humans
    d_s = s.controller.safety_distance
    rng_humans, rng_robots = rng_for(s.seed, STREAM_INITIAL).spawn(2)
    robots_given = np.array([row[:2] for row in r.initial or ()], float).reshape(-1, 2)

    humans, humans_xy = h.initial, None
    if h.model == "replay":  # nobody drawn: robots keep clear of who is recorded at step 0
        humans = ()
        humans_xy = replay_at(h, replay_tracks(h), space.boundary, 0.0)[1]
    elif humans is None:
        keep = h.radius + HUMAN_START_MARGIN

        def human_ok(xy):
            ok = space.clear_of_boundary(xy, keep) & space.clear_of_obstacles(xy, keep)
            return ok & (min_distance(xy, robots_given) >= start_clearance)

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
        if humans_xy is None:
            humans_xy = np.array([row[:2] for row in humans], float).reshape(-1, 2)

        def robot_ok(xy):
            ok = space.clear_of_boundary(xy, d_s) & space.clear_of_obstacles(xy, start_clearance)
            return ok & (min_distance(xy, humans_xy) >= start_clearance)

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
    s = scenario_from_dict(absolute_tracks(plain(s), os.getcwd()), source=f"scenario {s.name!r}")
    space = FreeSpace(s.environment)
    try:
        density = s.density
        if not density.components:
            density = replace(density, components=_draw_density(s, space))
        r = s.robots
        clearance = 3.0 * s.controller.safety_distance
        if r.start_clearance is not None:
            clearance = r.start_clearance
        humans, robots = _draw_starts(s, space, clearance)
    except Invalid as e:
        raise ScenarioError(f"scenario {s.name!r}: {e.key}: {e.msg}") from None
    lo, hi = default_input_bounds(r.dynamics)
    robots_cfg = replace(
        r,
        initial=robots,
        u_min=r.u_min if r.u_min is not None else lo,
        u_max=r.u_max if r.u_max is not None else hi,
        start_clearance=clearance,
    )
    return replace(s, density=density, robots=robots_cfg, humans=replace(s.humans, initial=humans))
