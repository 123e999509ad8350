"""What every human model gives the world, and the walkable space they share.

A model holds the humans in the run now: ``ids`` (H,) int (the world's human ids, never
reused for another person), ``xy`` (H, 2) [m] true positions, ``heading`` (H,) [rad]; and
``step(dt, robot_xy)`` moves them on by dt [s], given the robots' true positions (N, 2) [m] at
the start of the step (only a reactive model uses them).  The set may change at any step (a
recorded person walks in or out), so callers match humans by id, never by row.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import shapely

from hmpcc.model.geometry import Environment


class HumanModel(Protocol):
    """A crowd the world steps: ids (H,), positions xy (H, 2) [m], headings (H,) [rad]."""
    ids: np.ndarray
    xy: np.ndarray
    heading: np.ndarray
    radius: float

    def step(self, dt: float, robot_xy: np.ndarray | None = None) -> None:
        """Advance every human by `dt` [s]; `robot_xy` (N, 2) [m] for models that react."""
        ...


def walkable_space(env: Environment, radius: float) -> shapely.Geometry:
    """Where a human centre may be: the boundary shrunk and the obstacles grown by `radius`."""
    walkable = env.boundary.buffer(-radius)
    blocked = [shapely.Polygon(p) for p in env.obstacle_pieces]
    blocked += [shapely.Point(c[:2]).buffer(c[2], quad_segs=16) for c in env.circles]
    if blocked:
        walkable = walkable.difference(shapely.union_all(blocked).buffer(radius))
    return walkable
