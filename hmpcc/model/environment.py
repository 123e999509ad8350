"""The ground-truth environment the world simulates (docs/design.md §4, §7).

The world builds one `Environment` from the scenario's shapes (`Environment.from_shapes`; the
contract's `hmpcc.contract.scenario.model.environment_from` reads them from its config); a robot
knows only the boundary and what it senses (see `hmpcc.model.regions.free_space`).  Obstacles
are polygons, split once into convex pieces (the MPC linearizes the distance to each piece,
exact only for convex ones), and circles.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from hmpcc.model.convex_set import ConvexSet
from hmpcc.model.polygons import (
    convex_pieces,
    is_convex,
    polygonal,
    ring_of,
    valid_polygon,
)
from hmpcc.model.regions import QUAD_SEGS, circle_polygons, free_space
from hmpcc.model.tolerances import RELATIVE_EPS


@dataclass(frozen=True, slots=True, eq=False)
class Environment:
    """Boundary, obstacles and free space.

    boundary:           shapely Polygon (CCW), prepared
    boundary_xy:        (V, 2) [m] its vertices, CCW
    boundary_convex:    bool
    obstacle_pieces:    tuple of (V_p, 2) [m] convex CCW pieces of the polygon obstacles
    outside_pieces:     tuple of (V_p, 2) [m] convex pieces of hull − boundary (empty if convex):
                        beyond the hull the hull's half-planes apply (`convex_halfplanes`)
    all_pieces:         obstacle_pieces + outside_pieces; a piece's id is its index here
    circles:            (C, 3) [m] rows [cx, cy, r]
    free:               prepared shapely geometry of Q_free = boundary − obstacles − circles
    quad_segs:          segments per quarter circle of the circle polygons
    """

    boundary: shapely.Polygon
    boundary_xy: np.ndarray
    boundary_convex: bool
    obstacle_pieces: tuple[np.ndarray, ...]
    outside_pieces: tuple[np.ndarray, ...]
    circles: np.ndarray
    free: shapely.Geometry
    quad_segs: int = QUAD_SEGS
    all_pieces: tuple[np.ndarray, ...] = field(init=False)
    _all_set: ConvexSet = field(init=False, repr=False)
    _obstacle_set: ConvexSet = field(init=False, repr=False)

    def __post_init__(self):
        """Gather the pieces and index them for distance queries."""
        object.__setattr__(self, "all_pieces", self.obstacle_pieces + self.outside_pieces)
        object.__setattr__(self, "_all_set", ConvexSet(self.all_pieces))
        object.__setattr__(self, "_obstacle_set", ConvexSet(self.obstacle_pieces))

    @classmethod
    def from_shapes(
        cls, boundary, obstacles=(), circles=(), quad_segs: int = QUAD_SEGS
    ) -> Environment:
        """Validate the shapes and decompose the obstacles (once).

        boundary:  (V, 2) [m] the boundary's vertices, either orientation
        obstacles: sequence of (V_k, 2) [m] polygons
        circles:   (C, 3) [m] rows [cx, cy, r]
        Bad shapes raise ValueError naming the scenario key they come from
        (``environment.boundary``, ``environment.obstacles[k]``, ``environment.circles``).
        """
        boundary = valid_polygon(boundary, "environment.boundary")
        boundary = shapely.orient_polygons(boundary)
        boundary_xy = ring_of(boundary)
        convex = is_convex(boundary_xy, tol=RELATIVE_EPS * boundary.area)
        outside: tuple[np.ndarray, ...] = ()
        if not convex:
            hull = shapely.orient_polygons(shapely.convex_hull(boundary))
            pockets = polygonal(shapely.difference(hull, boundary))
            for pocket in shapely.get_parts(pockets):
                if pocket.area > RELATIVE_EPS * boundary.area:
                    outside += convex_pieces(pocket)
        pieces: tuple[np.ndarray, ...] = ()
        blocked = []
        for k, obstacle in enumerate(obstacles):
            poly = valid_polygon(obstacle, f"environment.obstacles[{k}]")
            pieces += convex_pieces(poly)
            blocked.append(poly)
        circles = np.array(circles, dtype=float)
        if circles.size == 0:
            circles = circles.reshape(0, 3)
        if circles.ndim != 2 or circles.shape[1] != 3:
            raise ValueError(
                f"environment.circles: rows [cx, cy, r] expected, got shape {circles.shape}"
            )
        if not np.all(np.isfinite(circles)) or np.any(circles[:, 2] <= 0.0):
            raise ValueError("environment.circles: centers must be finite and radii positive")
        blocked += circle_polygons(circles, quad_segs)
        if blocked:
            free = polygonal(shapely.difference(boundary, shapely.union_all(blocked)))
        else:
            free = shapely.Polygon(boundary.exterior)
        if free.is_empty:
            raise ValueError("environment: the obstacles cover the whole boundary")
        shapely.prepare(free)
        shapely.prepare(boundary)
        return cls(
            boundary=boundary,
            boundary_xy=boundary_xy,
            boundary_convex=convex,
            obstacle_pieces=pieces,
            outside_pieces=outside,
            circles=circles,
            free=free,
            quad_segs=int(quad_segs),
        )

    def pieces_within(self, p: np.ndarray, radius: float) -> np.ndarray:
        """Ids (P,) int, ascending, of the pieces of `all_pieces` within `radius` [m] of p (2,)."""
        return np.flatnonzero(self.pieces_distance(np.asarray(p, dtype=float))[0] <= radius)

    def pieces_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance (N, P) [m] from points (N, 2) to each piece of `all_pieces` (0 inside); each
        row is the same whatever the other rows (elementwise arithmetic only)."""
        return self._all_set.distance(np.asarray(points, dtype=float).reshape(-1, 2))

    def circles_within(self, p: np.ndarray, radius: float) -> np.ndarray:
        """Ids (C,) int, ascending, of the circles within `radius` [m] of p (2,) (edge distance)."""
        p = np.asarray(p, dtype=float).reshape(2)
        d = np.hypot(self.circles[:, 0] - p[0], self.circles[:, 1] - p[1]) - self.circles[:, 2]
        return np.flatnonzero(d <= radius)

    def obstacle_distance(self, points: np.ndarray) -> np.ndarray:
        """Distance (N,) [m] from points (N, 2) to the nearest obstacle (0 inside one).

        Polygon obstacles and circles only, not the boundary; ``inf`` without obstacles.
        Circles are measured exactly, not as polygons.
        """
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        out = np.full(len(points), np.inf)
        if self._obstacle_set.count:
            out = np.minimum(out, self._obstacle_set.distance(points).min(axis=1))
        if len(self.circles):
            dc = np.hypot(
                points[:, None, 0] - self.circles[None, :, 0],
                points[:, None, 1] - self.circles[None, :, 1],
            )
            out = np.minimum(out, np.maximum(dc - self.circles[None, :, 2], 0.0).min(axis=1))
        return out

    def inside_boundary(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: points (N, 2) [m] inside the boundary or on it (not outside)."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        # intersects_xy rather than contains_xy: a point on the boundary has not left it
        return shapely.intersects_xy(self.boundary, points[:, 0], points[:, 1])

    def local_free(self, p: np.ndarray, radius: float):
        """The free space a robot at p (2,) with range `radius` [m] knows (prepared geometry):
        the boundary minus the pieces and circles within range, as `free_space` builds it."""
        ids = self.pieces_within(p, radius)
        circles = self.circles[self.circles_within(p, radius)]
        return free_space(
            self.boundary, tuple(self.all_pieces[i] for i in ids), circles, self.quad_segs
        )
