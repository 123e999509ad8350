"""The scenario's environment as shapely geometry: start checks and rejection sampling."""

from __future__ import annotations

import numpy as np
import shapely

from hmpcc.contract.scenario.config import EnvironmentConfig
from hmpcc.contract.scenario.fields import Invalid

DRAW_BATCH = 256  # candidates drawn at a time by the rejection samplers
DRAW_TRIES = 100_000  # candidates tried before a draw is declared impossible


class FreeSpace:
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
            if tries >= DRAW_TRIES:
                raise Invalid(
                    key, f"could not draw {n} points ({why}) after {tries} tries; found {len(out)}"
                )
            cand = rng.uniform(lo, hi, size=(DRAW_BATCH, 2))
            tries += DRAW_BATCH
            for p in cand[accept(cand)]:
                if len(out) and np.min(np.linalg.norm(out - p, axis=1)) < min_sep:
                    continue
                out = np.vstack([out, p])
                if len(out) == n:
                    break
        return out


def min_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) [m] distance from each row of a (N, 2) to the nearest row of b (M, 2); inf if M = 0."""
    if len(b) == 0:
        return np.full(len(a), np.inf)
    return np.min(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2), axis=1)
