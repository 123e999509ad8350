"""Could any robot have stayed outside D_s? Reachability with perfect foresight.

For a run whose people do not react to robots (the conflict battery's walkers), their true
positions at every step are known after the run. An ideal single integrator (|u_x|, |u_y| <=
``speed``: per axis, as the model's bounds) that knows them all stays outside D_s of every
person at every step if and only if the set of positions it can reach while doing so is never
empty. That set is computed on a grid: each step it grows by one step's motion (a square of
half-side speed x dt) and loses the positions inside D_s of a person, outside the boundary
(shrunk by the robot's radius, as the MPC's state rows) or within D_s of an obstacle.

A robot whose input bounds per axis are no larger (every dynamics of this project at its
defaults: a unicycle's and a double integrator's positions move no faster) cannot do better, so
a run inside D_s where this says "escapable" is the controller's miss, and one where it says
"not escapable" was lost at the start. The grid is ``cell`` fine: a position within a cell's
diagonal of the edge of D_s can be misjudged.
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy import ndimage

CELL = 0.02  # [m] the grid's spacing


def escapable(start, people: np.ndarray, boundary, obstacles=(), *, speed: float, dt: float,
              safety_distance: float, radius: float, cell: float = CELL) -> float | None:
    """None when an ideal single integrator starting at ``start`` (2,) [m] can keep outside
    ``safety_distance`` [m] of every person over the whole run, ``people`` (S, K, 2) [m]: the
    true positions at steps 0..S-1 (NaN: not in the run then); else the first time [s] at which
    no position it can reach is still outside D_s (0: already inside at the start)."""
    poly = shapely.Polygon(boundary)
    x0, y0, x1, y1 = poly.bounds
    gx = x0 + cell * np.arange(int(np.ceil((x1 - x0) / cell)) + 1)
    gy = y0 + cell * np.arange(int(np.ceil((y1 - y0) / cell)) + 1)
    x, y = np.meshgrid(gx, gy, indexing="ij")
    room = shapely.contains_xy(poly.buffer(-radius), x, y)
    for o in obstacles:
        room &= ~shapely.contains_xy(shapely.Polygon(o).buffer(safety_distance), x, y)
    k = max(1, int(round(speed * dt / cell)))
    reach = np.zeros_like(room)
    reach[int(np.argmin(np.abs(gx - start[0]))), int(np.argmin(np.abs(gy - start[1])))] = True
    w = int(np.ceil(safety_distance / cell))  # a person's disk fits in a (2w+1)^2 window
    for s, xy in enumerate(np.asarray(people, dtype=float)):
        if s:  # one step's motion: a square, dilated per axis
            reach = ndimage.maximum_filter(reach, size=2 * k + 1)
        reach &= room
        for px, py in xy[np.isfinite(xy).all(axis=1)]:
            i, j = int(round((px - x0) / cell)), int(round((py - y0) / cell))
            si = slice(max(i - w - 1, 0), max(i + w + 2, 0))
            sj = slice(max(j - w - 1, 0), max(j + w + 2, 0))
            near = (x[si, sj] - px) ** 2 + (y[si, sj] - py) ** 2 < safety_distance ** 2
            reach[si, sj] &= ~near
        if not reach.any():
            return s * dt
    return None
