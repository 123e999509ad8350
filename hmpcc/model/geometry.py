"""Planar geometry shared by the world and the robots: environment, convex pieces, distances, cells.

The world builds one `Environment` from the scenario; a robot knows only the boundary and what it
senses, and builds its free space with `free_space`.  Obstacles are polygons, split once into
convex pieces (the MPC linearizes the distance to each piece, exact only for convex ones), and
circles.  Disks (circles, and the range disk of a limited Voronoi cell) are regular polygons of
``4 * quad_segs`` vertices scaled to the disk's exact area, so that areas and integrals over them
carry no polygonization bias (their vertices lie ≈ 0.5 mm outside a 2.5 m circle at the
default 32 segments per quadrant).

>>> from hmpcc.contract.scenario import EnvironmentConfig
>>> env = Environment.from_config(EnvironmentConfig(obstacles=(((4, 0), (6, 0), (6, 6), (4, 6)),)))
>>> round(env.free.area, 9)
88.0
>>> p = np.array([1.0, 1.0])
>>> env.pieces_within(p, 2.5).tolist(), env.pieces_within(p, 3.5).tolist()
([], [0])
>>> cell = limited_voronoi_cell(np.array([2.0, 2.0]), np.array([[4.0, 2.0]]), 2.5, env.free)
>>> round(cell.bounds[2], 9)  # the bisector x = 3 cuts the disk
3.0
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy.spatial import Delaunay, QhullError

from hmpcc.contract.scenario import EnvironmentConfig

QUAD_SEGS = 32  # segments per quarter circle of every disk polygon (DESIGN §4: ≥ 32)
_EPS = 1e-12  # [m] lengths below this are degenerate


# --------------------------------------------------------------------------- convex pieces


class ConvexSet:
    """Edges of convex polygons, precomputed once for vectorized distance queries.

    pieces: tuple of (V_p, 2) [m] convex polygons (CCW, not closed).  Pieces are padded to a
    common vertex count by repeating their first edge, which changes neither distances nor the
    inside test.
    """

    __slots__ = ("count", "_a", "_ab", "_ab2")

    def __init__(self, pieces: tuple[np.ndarray, ...]):
        self.count = len(pieces)
        vmax = max((len(v) for v in pieces), default=1)
        a = np.zeros((self.count, vmax, 2))
        ab = np.zeros((self.count, vmax, 2))
        for k, v in enumerate(pieces):
            v = np.asarray(v, dtype=float).reshape(-1, 2)
            e = np.roll(v, -1, axis=0) - v
            a[k, : len(v)], ab[k, : len(v)] = v, e
            a[k, len(v) :], ab[k, len(v) :] = v[0], e[0]
        self._a = a  # (P, Vmax, 2) edge starts
        self._ab = ab  # (P, Vmax, 2) edge vectors
        self._ab2 = np.maximum(np.einsum("pvj,pvj->pv", ab, ab), 1e-300)

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``dist (N, P)`` [m] (0 inside a piece) and ``nearest (N, P, 2)`` [m] of points (N, 2)."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        n = len(points)
        if self.count == 0:
            return np.zeros((n, 0)), np.zeros((n, 0, 2))
        ap = points[:, None, None, :] - self._a[None]  # (N, P, V, 2)
        s = np.clip(np.einsum("npvj,pvj->npv", ap, self._ab) / self._ab2, 0.0, 1.0)
        foot = self._a[None] + s[..., None] * self._ab[None]  # (N, P, V, 2)
        diff = points[:, None, None, :] - foot
        d2 = np.einsum("npvj,npvj->npv", diff, diff)
        j = np.argmin(d2, axis=2)  # (N, P) nearest edge of each piece
        dist = np.sqrt(np.take_along_axis(d2, j[..., None], axis=2)[..., 0])
        nearest = np.take_along_axis(foot, j[..., None, None], axis=2)[:, :, 0]
        # inside: left of (or on) every edge of a CCW piece
        cross = self._ab[None, ..., 0] * ap[..., 1] - self._ab[None, ..., 1] * ap[..., 0]
        inside = np.all(cross >= 0.0, axis=2)
        dist[inside] = 0.0
        return dist, nearest

    def distance(self, points: np.ndarray) -> np.ndarray:
        """``dist (N, P)`` [m] from points (N, 2) to each piece (0 inside)."""
        return self.nearest(points)[0]


def nearest_on_convex(points: np.ndarray, pieces: tuple[np.ndarray, ...]):
    """Nearest points of convex polygons to query points, vectorized.

    points: (N, 2) [m]; pieces: tuple of (V_p, 2) [m] convex polygons (CCW, not closed).
    Returns ``dist (N, P)`` [m] (0 for a point inside a piece) and ``nearest (N, P, 2)`` [m].
    """
    return ConvexSet(tuple(pieces)).nearest(points)


def _turns(xy: np.ndarray) -> np.ndarray:
    """Cross products (V,) of consecutive edges at each vertex of a ring (V, 2), not closed."""
    e_in = xy - np.roll(xy, 1, axis=0)
    e_out = np.roll(xy, -1, axis=0) - xy
    return e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]


def is_convex(xy: np.ndarray, tol: float = 1e-9) -> bool:
    """True for a convex CCW ring (V, 2) [m] (collinear vertices allowed, up to tol [m²])."""
    return bool(np.all(_turns(np.asarray(xy, dtype=float)) >= -tol))


def _ring(geom: shapely.Polygon) -> np.ndarray:
    """Exterior vertices (V, 2) of a polygon, CCW, not closed, without repeated points."""
    xy = shapely.get_coordinates(shapely.orient_polygons(geom).exterior)[:-1]
    keep = np.linalg.norm(xy - np.roll(xy, 1, axis=0), axis=1) > _EPS
    return np.ascontiguousarray(xy[keep])


def _drop_collinear(xy: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """A CCW ring (V, 2) without its collinear vertices."""
    while len(xy) > 3:
        e_in = xy - np.roll(xy, 1, axis=0)
        e_out = np.roll(xy, -1, axis=0) - xy
        scale = np.linalg.norm(e_in, axis=1) * np.linalg.norm(e_out, axis=1)
        flat = np.abs(_turns(xy)) <= tol * np.maximum(scale, 1e-300)
        if not np.any(flat):
            break
        xy = xy[~flat]
    return xy


def halfplanes(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Edge half-planes of a CCW ring (V, 2) [m]: ``A (K, 2)``, ``b (K,)`` [m].

    Rows of A are the unit *outward* normals of the edges, so ``A p <= b`` for every row exactly
    when p is inside a convex ring (for a non-convex one the rows are still its edges' lines).
    Collinear vertices are merged, so no two rows repeat.
    """
    xy = _drop_collinear(np.asarray(xy, dtype=float))
    d = np.roll(xy, -1, axis=0) - xy
    length = np.linalg.norm(d, axis=1)
    keep = length > _EPS
    normal = np.stack([d[keep, 1], -d[keep, 0]], axis=1) / length[keep, None] + 0.0  # no -0
    return normal, np.einsum("ij,ij->i", normal, xy[keep])


def convex_pieces(polygon: shapely.Polygon) -> tuple[np.ndarray, ...]:
    """Split a polygon (holes allowed) into convex pieces, each (V_p, 2) [m] CCW.

    A convex polygon stays one piece.  Otherwise: constrained Delaunay triangles (input vertices
    only), merged across their diagonals while the union stays convex (Hertel & Mehlhorn 1983:
    at most 4× the optimal number of pieces).  The pieces tile the polygon exactly.
    """
    polygon = shapely.orient_polygons(polygon)
    if polygon.is_empty or polygon.area <= 0.0:
        return ()
    outer = _ring(polygon)
    if len(polygon.interiors) == 0 and is_convex(outer, tol=1e-12 * polygon.area):
        return (_drop_collinear(outer),)
    tri_xy = shapely.get_coordinates(shapely.constrained_delaunay_triangles(polygon))
    tri_xy = tri_xy.reshape(-1, 4, 2)[:, :3]
    verts, index = np.unique(tri_xy.reshape(-1, 2), axis=0, return_inverse=True)
    faces = []
    for t in index.reshape(-1, 3):
        a, b, c = verts[t]
        cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        if abs(cross) <= 1e-15 * polygon.area:
            continue  # a degenerate triangle adds nothing
        faces.append(list(t) if cross > 0 else [t[0], t[2], t[1]])
    tol = 1e-12 * polygon.area
    merged = True
    while merged:  # merge across any diagonal whose removal keeps the union convex
        merged = False
        owner = {}
        for f, face in enumerate(faces):
            for i in range(len(face)):
                owner[(face[i], face[(i + 1) % len(face)])] = f
        for (u, v), f in owner.items():
            g = owner.get((v, u))
            if g is None or g <= f:
                continue
            a, b = faces[f], faces[g]
            ia, ib = a.index(v), b.index(u)
            joined = a[ia:] + a[:ia]  # starts at v, ends at u
            other = b[ib:] + b[:ib]  # starts at u, ends at v
            candidate = joined + other[1:-1]
            if len(set(candidate)) == len(candidate) and is_convex(verts[candidate], tol=tol):
                faces[f] = candidate
                del faces[g]
                merged = True
                break
    return tuple(np.ascontiguousarray(_drop_collinear(verts[face])) for face in faces)


# --------------------------------------------------------------------------- disks and regions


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


def _circle_polygons(circles: np.ndarray, quad_segs: int) -> list[shapely.Polygon]:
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
        blocked += _circle_polygons(circles, quad_segs)
    region = shapely.difference(boundary, shapely.union_all(blocked)) if blocked else boundary
    region = _polygonal(region)
    if region is boundary:
        region = shapely.Polygon(region.exterior, region.interiors)  # never prepare the input
    shapely.prepare(region)
    return region


def _polygonal(geom):
    """The polygonal part of a geometry (an intersection can leave lines and points)."""
    tid = shapely.get_type_id(geom)
    if tid in (3, 6):
        return geom
    if tid == 7:
        parts = shapely.get_parts(geom)
        parts = parts[np.isin(shapely.get_type_id(parts), (3, 6))]
        if len(parts) == 0:
            return shapely.Polygon()
        return parts[0] if len(parts) == 1 else shapely.union_all(parts)
    return shapely.Polygon()


# --------------------------------------------------------------------------- environment


@dataclass(frozen=True, slots=True, eq=False)
class Environment:
    """The ground-truth environment (DESIGN §4, §7): boundary, obstacles, free space.

    boundary:           shapely Polygon (CCW), prepared
    boundary_xy:        (V, 2) [m] its vertices, CCW
    boundary_convex:    bool
    boundary_halfplanes (A (K, 2), b (K,)): A p <= b inside (rows: unit outward normals;
                        meaningful for a convex boundary)
    hull_halfplanes     (A, b) of the boundary's convex hull (= boundary_halfplanes if convex)
    obstacle_pieces:    tuple of (V_p, 2) [m] convex CCW pieces of the polygon obstacles
    obstacle_of_piece:  (P_obs,) int, the obstacle each piece comes from
    outside_pieces:     tuple of (V_p, 2) [m] convex pieces of hull − boundary (empty if convex):
                        beyond the hull the hull half-planes apply
    all_pieces:         obstacle_pieces + outside_pieces; a piece's id is its index here
    circles:            (C, 3) [m] rows [cx, cy, r]
    free:               prepared shapely geometry of Q_free = boundary − obstacles − circles
    quad_segs:          segments per quarter circle of the circle polygons
    """

    boundary: shapely.Polygon
    boundary_xy: np.ndarray
    boundary_convex: bool
    boundary_halfplanes: tuple[np.ndarray, np.ndarray]
    hull_halfplanes: tuple[np.ndarray, np.ndarray]
    obstacle_pieces: tuple[np.ndarray, ...]
    obstacle_of_piece: np.ndarray
    outside_pieces: tuple[np.ndarray, ...]
    circles: np.ndarray
    free: shapely.Geometry
    quad_segs: int = QUAD_SEGS
    all_pieces: tuple[np.ndarray, ...] = field(init=False)
    _all_set: ConvexSet = field(init=False, repr=False)
    _obstacle_set: ConvexSet = field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "all_pieces", self.obstacle_pieces + self.outside_pieces)
        object.__setattr__(self, "_all_set", ConvexSet(self.all_pieces))
        object.__setattr__(self, "_obstacle_set", ConvexSet(self.obstacle_pieces))

    @classmethod
    def from_config(cls, cfg: EnvironmentConfig, quad_segs: int = QUAD_SEGS) -> Environment:
        """Validate an `EnvironmentConfig` and decompose its obstacles (once)."""
        boundary = _valid_polygon(cfg.boundary, "environment.boundary")
        boundary = shapely.orient_polygons(boundary)
        boundary_xy = _ring(boundary)
        convex = is_convex(boundary_xy, tol=1e-12 * boundary.area)
        planes = halfplanes(boundary_xy)
        hull = shapely.orient_polygons(shapely.convex_hull(boundary))
        hull_planes = planes if convex else halfplanes(_ring(hull))
        outside: tuple[np.ndarray, ...] = ()
        if not convex:
            pockets = _polygonal(shapely.difference(hull, boundary))
            for pocket in shapely.get_parts(pockets):
                if pocket.area > 1e-12 * boundary.area:
                    outside += convex_pieces(pocket)
        pieces: tuple[np.ndarray, ...] = ()
        owner: list[int] = []
        blocked = []
        for k, obstacle in enumerate(cfg.obstacles):
            poly = _valid_polygon(obstacle, f"environment.obstacles[{k}]")
            split = convex_pieces(poly)
            pieces += split
            owner += [k] * len(split)
            blocked.append(poly)
        circles = np.array(
            [(c.center[0], c.center[1], c.radius) for c in cfg.circles], dtype=float
        ).reshape(-1, 3)
        if not np.all(np.isfinite(circles)) or np.any(circles[:, 2] <= 0.0):
            raise ValueError("environment.circles: centers must be finite and radii positive")
        blocked += _circle_polygons(circles, quad_segs)
        if blocked:
            free = _polygonal(shapely.difference(boundary, shapely.union_all(blocked)))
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
            boundary_halfplanes=planes,
            hull_halfplanes=hull_planes,
            obstacle_pieces=pieces,
            obstacle_of_piece=np.array(owner, dtype=int),
            outside_pieces=outside,
            circles=circles,
            free=free,
            quad_segs=int(quad_segs),
        )

    def pieces_within(self, p: np.ndarray, radius: float) -> np.ndarray:
        """Ids (P,) int, ascending, of the pieces of `all_pieces` within `radius` [m] of p (2,)."""
        d = self._all_set.distance(np.asarray(p, dtype=float).reshape(1, 2))[0]
        return np.flatnonzero(d <= radius)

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


def _valid_polygon(points, key: str) -> shapely.Polygon:
    xy = np.asarray(points, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 3:
        raise ValueError(f"{key}: a polygon needs at least 3 [x, y] vertices, got shape {xy.shape}")
    if not np.all(np.isfinite(xy)):
        raise ValueError(f"{key}: vertices must be finite")
    poly = shapely.Polygon(xy)
    if not poly.is_valid or poly.area <= 0.0:
        reason = shapely.is_valid_reason(poly)
        raise ValueError(f"{key}: not a simple polygon with positive area ({reason})")
    return poly


# --------------------------------------------------------------------------- Voronoi cells


def clip_halfplane(xy: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """The part {x : normal · x <= offset} of a convex polygon xy (V, 2) [m], order kept.

    The kept vertices of a convex polygon form one cyclic run; the two crossing points close it.
    Returns (V', 2) (V' = 0 when nothing is left).
    """
    s = xy @ normal
    s -= offset  # (V,) signed distances, scaled by |normal|
    # vertices on the line (up to rounding) are kept, so the kept run stays contiguous
    inside = s <= 1e-12 * np.max(np.abs(s))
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
        q = q[np.hypot(q[:, 0] - p[0], q[:, 1] - p[1]) > _EPS]  # a neighbour at p has no bisector
        xy = _clip_bisectors(xy, p, q)
    if len(xy) < 3:
        return shapely.Polygon()
    cell = shapely.Polygon(xy)
    if region is None or shapely.contains(region, cell):
        return cell
    return _polygonal(shapely.intersection(region, cell))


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
    list of N shapely geometries that partition the region (for the metric H, DESIGN §7).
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
        cells[i] = _polygonal(clipped[k])
    return cells
