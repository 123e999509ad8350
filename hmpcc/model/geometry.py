"""Planar geometry shared by the world and the robots, one job per module, gathered here.

- `hmpcc.model.polygons`: validity, convexity, half-planes, convex decomposition;
- `hmpcc.model.convex_set`: distances from points to convex pieces;
- `hmpcc.model.regions`: equal-area disk polygons and the free space a robot knows;
- `hmpcc.model.environment`: the world's ground-truth `Environment`;
- `hmpcc.model.voronoi`: limited-range Voronoi cells and the Voronoi partition.

>>> square = ((0, 0), (10, 0), (10, 10), (0, 10))
>>> env = Environment.from_shapes(square, obstacles=(((4, 0), (6, 0), (6, 6), (4, 6)),))
>>> round(env.free.area, 9)
88.0
>>> p = np.array([1.0, 1.0])
>>> env.pieces_within(p, 2.5).tolist(), env.pieces_within(p, 3.5).tolist()
([], [0])
>>> cell = limited_voronoi_cell(np.array([2.0, 2.0]), np.array([[4.0, 2.0]]), 2.5, env.free)
>>> round(cell.bounds[2], 9)  # the bisector x = 3 cuts the disk
3.0
"""

import numpy as np  # noqa: F401  (the examples above)

from hmpcc.model.convex_set import nearest_on_convex
from hmpcc.model.environment import Environment
from hmpcc.model.polygons import (
    convex_halfplanes,
    convex_pieces,
    halfplanes,
    is_convex,
    valid_polygon,
)
from hmpcc.model.regions import QUAD_SEGS, disk_xy, free_space
from hmpcc.model.voronoi import limited_voronoi_cell, limited_voronoi_cells, voronoi_partition

__all__ = [
    "QUAD_SEGS",
    "Environment",
    "convex_halfplanes",
    "convex_pieces",
    "disk_xy",
    "free_space",
    "halfplanes",
    "is_convex",
    "limited_voronoi_cell",
    "limited_voronoi_cells",
    "nearest_on_convex",
    "valid_polygon",
    "voronoi_partition",
]
