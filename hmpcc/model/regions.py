"""Disks as equal-area regular polygons, and the free space a robot knows.

Disks (circles, and the range disk of a limited Voronoi cell) are regular polygons of
``4 * quad_segs`` vertices scaled to the disk's exact area, so that areas and integrals over them
carry no polygonization bias (their vertices lie ≈ 0.5 mm outside a 2.5 m circle at the
default 32 segments per quadrant).
"""

from __future__ import annotations

import functools

import numpy as np
import shapely

from hmpcc.model.polygons import polygonal

QUAD_SEGS = 32  # segments per quarter circle of every disk polygon (docs/design.md §4: ≥ 32)


@functools.lru_cache(maxsize=8)
def _unit_disk(n: int) -> np.ndarray:
    """(n, 2) vertices of the regular n-gon with the unit disk's area (read-only, cached)."""
    theta = np.arange(n) * (2.0 * np.pi / n)
    rho = np.sqrt(2.0 * np.pi / (n * np.sin(2.0 * np.pi / n)))  # equal-area radius
    out = rho * np.stack([np.cos(theta), np.sin(theta)], axis=1)
    out.setflags(write=False)
    return out


def disk_xy(center: np.ndarray, radius: float, quad_segs: int = QUAD_SEGS) -> np.ndarray:
    """Vertices (4 quad_segs, 2) [m], CCW, of a regular polygon with the disk's exact area."""
    n = 4 * int(quad_segs)
    if n < 4 or not radius > 0.0:
        raise ValueError(f"disk: need quad_segs >= 1 and radius > 0, got {quad_segs}, {radius}")
    c = np.asarray(center, dtype=float).reshape(2)
    return c + radius * _unit_disk(n)


def circle_polygons(circles: np.ndarray, quad_segs: int) -> list[shapely.Polygon]:
    """The disk polygons of circles (C, 3) [m], rows [cx, cy, r]."""
    return [shapely.Polygon(disk_xy(c[:2], c[2], quad_segs)) for c in np.reshape(circles, (-1, 3))]


def free_space(
    boundary,
    pieces: tuple[np.ndarray, ...] = (),
    circles: np.ndarray | None = None,
    quad_segs: int = QUAD_SEGS,
):
    """The free space a robot knows: boundary minus the given convex pieces and circles.

    boundary: shapely Polygon or (V, 2) [m] ring; pieces: tuple of (V_p, 2) [m];
    circles: (C, 3) [m] rows [cx, cy, r].  Returns a prepared shapely geometry.
    """
    if not isinstance(boundary, shapely.Geometry):
        boundary = shapely.Polygon(np.asarray(boundary, dtype=float))
    blocked = [shapely.Polygon(v) for v in pieces]
    if circles is not None:
        blocked += circle_polygons(circles, quad_segs)
    region = shapely.difference(boundary, shapely.union_all(blocked)) if blocked else boundary
    region = polygonal(region)
    if region is boundary:
        region = shapely.Polygon(region.exterior, region.interiors)  # never prepare the input
    shapely.prepare(region)
    return region
