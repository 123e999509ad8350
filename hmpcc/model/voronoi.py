"""Voronoi cells: the limited-range cells of the robots and the unlimited partition (metrics).

>>> cell = limited_voronoi_cell(np.array([2.0, 2.0]), np.array([[4.0, 2.0]]), 2.5)
>>> round(cell.bounds[2], 9)  # the bisector x = 3 cuts the disk
3.0
"""

from __future__ import annotations

import numpy as np
import shapely
from scipy.spatial import Delaunay, QhullError

from hmpcc.model.polygons import polygonal
from hmpcc.model.regions import QUAD_SEGS, disk_xy
from hmpcc.model.tolerances import LENGTH_EPS, RELATIVE_EPS


def clip_halfplane(xy: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """The part {x : normal · x <= offset} of a convex polygon xy (V, 2) [m], order kept.

    The kept vertices of a convex polygon form one cyclic run; the two crossing points close it.
    Returns (V', 2) (V' = 0 when nothing is left).
    """
    s = xy @ normal
    s -= offset  # (V,) signed distances, scaled by |normal|
    # vertices on the line (up to rounding) are kept, so the kept run stays contiguous
    inside = s <= RELATIVE_EPS * np.max(np.abs(s))
    n_in = int(np.count_nonzero(inside))
    n = len(xy)
    if n_in == n:
        return xy
    if n_in == 0:
        return xy[:0]
    if np.count_nonzero(inside[1:] != inside[:-1]) + (inside[0] != inside[-1]) != 2:
        return _clip_general(xy, s, inside)  # not convex (never for the cells built here)
    if inside[0]:  # the run may wrap around vertex 0: it starts after the last outside vertex
        start = (n - int(np.argmax(~inside[::-1]))) % n
    else:
        start = int(np.argmax(inside))
    last = (start + n_in - 1) % n
    after, before = (last + 1) % n, (start - 1) % n  # outside neighbours of the run
    out = np.empty((n_in + 2, 2))
    if start + n_in <= n:
        out[:n_in] = xy[start : start + n_in]
    else:
        out[: n - start] = xy[start:]
        out[n - start : n_in] = xy[: start + n_in - n]
    out[n_in] = xy[last] + (s[last] / (s[last] - s[after])) * (xy[after] - xy[last])
    out[n_in + 1] = xy[before] + (s[before] / (s[before] - s[start])) * (xy[start] - xy[before])
    return out


def _clip_general(xy: np.ndarray, s: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Sutherland–Hodgman clip of any polygon xy (V, 2) by the side s <= 0 (s (V,))."""
    s_next = np.roll(s, -1)
    cross = inside != np.roll(inside, -1)  # edge i -> i+1 crosses the line
    nxt = np.roll(xy, -1, axis=0)
    t = np.where(cross, s / np.where(cross, s - s_next, 1.0), 0.0)
    slots = np.stack([xy, xy + t[:, None] * (nxt - xy)], axis=1)  # vertex i, then its crossing
    return slots[np.stack([inside, cross], axis=1)]


def _clip_bisectors(xy: np.ndarray, p: np.ndarray, others: np.ndarray) -> np.ndarray:
    """Clip a convex polygon around p by {x : ‖x − p‖ <= ‖x − q‖} for each row q of others.

    Nearest neighbours first: once a bisector (at half the neighbour's distance) lies beyond the
    polygon's farthest vertex, no farther neighbour can cut it.
    """
    if len(others) == 0:
        return xy
    d = others - p
    dist = np.hypot(d[:, 0], d[:, 1])
    reach = np.max(np.hypot(xy[:, 0] - p[0], xy[:, 1] - p[1]))
    for k in np.argsort(dist, kind="stable"):
        if 0.5 * dist[k] >= reach:
            break
        q = others[k]
        clipped = clip_halfplane(xy, d[k], 0.5 * (q @ q - p @ p))
        if len(clipped) < 3:
            return xy[:0]
        if clipped is not xy:
            xy = clipped
            reach = np.max(np.hypot(xy[:, 0] - p[0], xy[:, 1] - p[1]))
    return xy


def limited_voronoi_cell(
    p: np.ndarray,
    neighbors: np.ndarray,
    radius: float,
    region=None,
    quad_segs: int = QUAD_SEGS,
):
    """Limited-range Voronoi cell B(p, r) ∩ {closer to p than to every neighbour} ∩ region.

    p: (2,) [m]; neighbors: (K, 2) [m] (those too far to cut the disk, and those at p, are
    ignored);
    radius: r [m]; region: shapely geometry (prepare it when reused) or None for the plane.
    The disk ∩ bisector half-planes is clipped in numpy (it is convex); the one shapely
    intersection with the region happens only when the region does not contain it.
    Returns a shapely Polygon or MultiPolygon (empty when nothing is left).
    """
    p = np.asarray(p, dtype=float).reshape(2)
    xy = disk_xy(p, radius, quad_segs)
    q = np.asarray(neighbors, dtype=float).reshape(-1, 2)
    if len(q):
        # a neighbour at p has no bisector
        q = q[np.hypot(q[:, 0] - p[0], q[:, 1] - p[1]) > LENGTH_EPS]
        xy = _clip_bisectors(xy, p, q)
    if len(xy) < 3:
        return shapely.Polygon()
    cell = shapely.polygons(xy)  # = shapely.Polygon(xy), without its Python checks
    if region is None or shapely.contains(region, cell):
        return cell
    return polygonal(shapely.intersection(region, cell))


def limited_voronoi_cells(points: np.ndarray, radius: float, region=None, quad_segs=QUAD_SEGS):
    """The limited cells of all points (N, 2) [m], each against every other point.

    Only Delaunay neighbours can bound a Voronoi cell, so each cell is clipped by those alone.
    Coincident points: the first keeps the cell, the later ones get empty cells (so the cells
    still partition the union of the disks).  Returns a list of N shapely geometries.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    first = _first_occurrence(points)
    unique = np.flatnonzero(first == np.arange(len(points)))
    neighbours = _delaunay_neighbours(points[unique])
    cells = [shapely.Polygon()] * len(points)
    for k, i in enumerate(unique):
        nb = points[unique[neighbours[k]]]
        cells[i] = limited_voronoi_cell(points[i], nb, radius, region, quad_segs)
    return cells


def _delaunay_neighbours(points: np.ndarray) -> list[np.ndarray]:
    """Indices of the Delaunay neighbours of each of N distinct points (all others if N < 4 or
    the points are collinear)."""
    n = len(points)
    everyone = [np.delete(np.arange(n), i) for i in range(n)]
    if n < 4:
        return everyone
    try:
        indptr, indices = Delaunay(points).vertex_neighbor_vertices
    except QhullError:  # collinear points: no triangulation, every point may matter
        return everyone
    return [indices[indptr[i] : indptr[i + 1]] for i in range(n)]


def _first_occurrence(points: np.ndarray) -> np.ndarray:
    """(N,) int: the index of the first row equal to each row."""
    _, first, inverse = np.unique(points, axis=0, return_index=True, return_inverse=True)
    return first[inverse.reshape(-1)]


def voronoi_partition(points: np.ndarray, region) -> list:
    """The (unlimited) Voronoi cells of points (N, 2) [m] clipped to a region.

    Coincident points: the first keeps the cell, the later ones get empty cells.  Returns a
    list of N shapely geometries that partition the region (for the metric H, docs/design.md §7).
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    n = len(points)
    if n == 0:
        return []
    first = _first_occurrence(points)
    unique = np.flatnonzero(first == np.arange(n))
    rx0, ry0, rx1, ry1 = region.bounds
    xmin, ymin = np.minimum([rx0, ry0], points.min(axis=0))
    xmax, ymax = np.maximum([rx1, ry1], points.max(axis=0))
    pad = 1.0 + max(xmax - xmin, ymax - ymin)
    envelope = shapely.box(xmin - pad, ymin - pad, xmax + pad, ymax + pad)
    if len(unique) == 1:
        diagram = [envelope]
    else:
        diagram = shapely.get_parts(
            shapely.voronoi_polygons(
                shapely.multipoints(points[unique]), extend_to=envelope, ordered=True
            )
        )
    clipped = shapely.intersection(np.asarray(diagram, dtype=object), region)
    cells = [shapely.Polygon()] * n
    for k, i in enumerate(unique):
        cells[i] = polygonal(clipped[k])
    return cells
