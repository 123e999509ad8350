"""The robot's limited-range Voronoi cell and its density integrals (docs/design.md §4 "Cell").

A robot knows the boundary and the density from the map (`RobotSpec`) and learns the rest from
its `SensedView`: its cell is

    V_i = B(p_i, r) ∩ Q_free ∩ {q : ‖q − p_i‖ <= ‖q − p_j‖ for every sensed neighbour j},

r = R / 2, with Q_free the boundary minus the obstacle pieces and circles it senses.  The cell
is frozen for the whole horizon (as in the paper); the MPC needs its mass M = ∫_V φ and centroid
C = ∫_V q φ / M, and the coverage cost ∫_V ‖q − x‖² φ = second − 2 xᵀ first + ‖x‖² M.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import shapely

from hmpcc.contract.messages import RobotSpec, SensedView
from hmpcc.model.density import Density
from hmpcc.model.geometry import QUAD_SEGS, free_space, limited_voronoi_cell, valid_polygon
from hmpcc.model.quadrature import moments
from hmpcc.model.tolerances import TINY


@dataclass(frozen=True, slots=True, eq=False)
class Cell:
    """A robot's cell at one step.

    polygon:      shapely Polygon / MultiPolygon (empty when nothing is left)
    mass:         ∫_V φ [-]
    first:        (2,) [m] ∫_V q φ
    second:       [m²] ∫_V ‖q‖² φ
    centroid:     (2,) [m] first / mass; the geometric centroid when the mass is ~0, the robot's
                  position when the cell is empty — never NaN
    area:         [m²]
    cell_ms:      [ms] building the free space and the cell
    integrals_ms: [ms] the density integrals
    """

    polygon: shapely.Geometry
    mass: float
    first: np.ndarray
    second: float
    centroid: np.ndarray
    area: float
    cell_ms: float
    integrals_ms: float

    @property
    def timings(self) -> dict:
        """[ms] per phase, keyed for `SolverStats.timings`."""
        return {"cell_geometry": self.cell_ms, "cell_integrals": self.integrals_ms}

    def coverage_cost(self, x: np.ndarray) -> np.ndarray:
        """∫_V ‖q − x‖² φ dq [m²] for positions x (..., 2) [m] (shape (...))."""
        x = np.asarray(x, dtype=float)
        return self.second - 2.0 * (x @ self.first) + self.mass * np.sum(x * x, axis=-1)


class CellModel:
    """Builds a robot's `Cell` from what it senses; holds the boundary and φ of the map.

    The free space is rebuilt only when the sensed obstacles change (it usually stays the same
    for many steps).
    """

    def __init__(self, spec: RobotSpec, quad_segs: int = QUAD_SEGS, tol: float = 1e-3):
        self.boundary = shapely.orient_polygons(valid_polygon(spec.boundary, "spec.boundary"))
        if not spec.sensing_range > 0.0:
            raise ValueError(f"spec.sensing_range must be positive, got {spec.sensing_range}")
        self.density = Density.from_arrays(
            spec.density_weights, spec.density_means, spec.density_covs
        )
        self.radius = 0.5 * float(spec.sensing_range)  # r = R / 2 [m]
        self.quad_segs = int(quad_segs)
        self.tol = float(tol)
        self._region_key: bytes | None = None
        self._region = None

    def region(self, obstacles: tuple[np.ndarray, ...], circles: np.ndarray):
        """The known free space for these sensed pieces and circles (cached on their values)."""
        circles = np.asarray(circles, dtype=float).reshape(-1, 3)
        key = b"|".join(np.ascontiguousarray(v, dtype=float).tobytes() for v in obstacles)
        key += b"#" + circles.tobytes()
        if key != self._region_key:
            self._region = free_space(self.boundary, tuple(obstacles), circles, self.quad_segs)
            self._region_key = key
        return self._region

    def compute(self, view: SensedView) -> Cell:
        """The limited cell of `view.robot` and its integrals."""
        t0 = time.perf_counter()
        state = np.asarray(view.state, dtype=float).reshape(-1)
        if len(state) < 2 or not np.all(np.isfinite(state[:2])):
            raise ValueError(f"view.state: need a finite position, got {view.state!r}")
        p = state[:2]
        region = self.region(view.obstacles, view.circles)
        polygon = limited_voronoi_cell(p, view.neighbors, self.radius, region, self.quad_segs)
        t1 = time.perf_counter()
        mass, first, second = moments(polygon, self.density, self.tol)
        area = float(polygon.area)
        # below TINY a mass has underflowed: its centroid would be meaningless
        if mass > TINY and np.all(np.isfinite(first / mass)):
            centroid = first / mass
        elif area > 0.0:
            centroid = shapely.get_coordinates(shapely.centroid(polygon))[0]
        else:
            centroid = p.copy()
        t2 = time.perf_counter()
        return Cell(
            polygon=polygon,
            mass=mass,
            first=first,
            second=second,
            centroid=centroid,
            area=area,
            cell_ms=1e3 * (t1 - t0),
            integrals_ms=1e3 * (t2 - t1),
        )
