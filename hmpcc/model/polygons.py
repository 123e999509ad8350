"""Polygons as vertex arrays: validity, convexity, half-planes and convex decomposition.

Rings are (V, 2) [m] vertex arrays, not closed (the last vertex is not the first again) unless
a function says so.

>>> a, b = convex_halfplanes([[0, 0], [2, 0], [2, 1], [0, 1]])
>>> bool(np.all(a @ [1.0, 0.5] <= b)), bool(np.all(a @ [3.0, 0.5] <= b))
(True, False)
"""

from __future__ import annotations

import numpy as np
import shapely

from hmpcc.model.tolerances import (
    CONVEX_TOL,
    DEGENERATE_AREA_RTOL,
    LENGTH_EPS,
    RELATIVE_EPS,
    TINY,
)


def valid_polygon(points, key: str) -> shapely.Polygon:
    """A simple polygon of positive area from (V, 2) [m] vertices; ValueError naming `key`."""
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


def polygonal(geom):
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


def polygon_parts(geom) -> list:
    """The polygons of a geometry (parts of a multi-polygon or collection; lines and points go)."""
    if geom is None:
        return []
    tid = shapely.get_type_id(geom)
    if tid == 3:  # Polygon
        return [] if geom.is_empty else [geom]
    if tid in (6, 7):  # MultiPolygon, GeometryCollection
        return [q for part in shapely.get_parts(geom) for q in polygon_parts(part)]
    return []


def ring_of(geom: shapely.Polygon) -> np.ndarray:
    """Exterior vertices (V, 2) of a polygon, CCW, not closed, without repeated points."""
    xy = shapely.get_coordinates(shapely.orient_polygons(geom).exterior)[:-1]
    keep = np.linalg.norm(xy - np.roll(xy, 1, axis=0), axis=1) > LENGTH_EPS
    return np.ascontiguousarray(xy[keep])


def turns(closed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The edges of a closed ring (V + 1, 2) and how it turns from each edge to the next.

    Returns the edges ``e (V, 2)`` [m], the next edges ``f (V, 2)`` (f[k] = e[k + 1], cyclic)
    and ``cross (V,)`` [m²] = e × f, positive where the ring turns left (at vertex k + 1).
    """
    e = closed[1:] - closed[:-1]
    f = np.empty_like(e)  # the next edge (np.roll, without its Python overhead)
    f[:-1], f[-1] = e[1:], e[0]
    return e, f, e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0]


def _closed(xy: np.ndarray) -> np.ndarray:
    return np.concatenate([xy, xy[:1]])


def is_convex(xy: np.ndarray, tol: float = CONVEX_TOL) -> bool:
    """True for a convex CCW ring (V, 2) [m] (collinear vertices allowed, up to tol [m²])."""
    return bool(np.all(turns(_closed(np.asarray(xy, dtype=float)))[2] >= -tol))


def is_convex_ring(closed: np.ndarray) -> bool:
    """True when a closed ring (V + 1, 2) turns the same way at every vertex, either way round
    (collinear vertices allowed, up to `RELATIVE_EPS` of the two edges' lengths)."""
    e, f, cross = turns(closed)
    tol = RELATIVE_EPS * np.sqrt((e * e).sum(axis=1) * (f * f).sum(axis=1))
    return bool((cross >= -tol).all() or (cross <= tol).all())


def drop_collinear(xy: np.ndarray, rtol: float = RELATIVE_EPS) -> np.ndarray:
    """A CCW ring (V, 2) without its collinear vertices."""
    while len(xy) > 3:
        e, f, cross = turns(_closed(xy))
        scale = np.linalg.norm(e, axis=1) * np.linalg.norm(f, axis=1)
        # turn k is at vertex k + 1
        flat = np.roll(np.abs(cross) <= rtol * np.maximum(scale, TINY), 1)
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
    xy = drop_collinear(np.asarray(xy, dtype=float))
    d = np.roll(xy, -1, axis=0) - xy
    length = np.linalg.norm(d, axis=1)
    keep = length > LENGTH_EPS
    normal = np.stack([d[keep, 1], -d[keep, 0]], axis=1) / length[keep, None] + 0.0  # no -0
    return normal, np.einsum("ij,ij->i", normal, xy[keep])


def convex_halfplanes(polygon) -> tuple[np.ndarray, np.ndarray]:
    """Half-planes ``A p <= b`` of the convex hull of a polygon (shapely, or (V, 2) [m]).

    The rows are `halfplanes` of the polygon itself when it is convex, else of its hull:
    ``A (K, 2)`` unit outward normals, ``b (K,)`` [m].  What a robot needs of a boundary.
    """
    if not isinstance(polygon, shapely.Geometry):
        polygon = shapely.Polygon(np.asarray(polygon, dtype=float))
    polygon = shapely.orient_polygons(polygon)
    ring = ring_of(polygon)
    if is_convex(ring, tol=RELATIVE_EPS * polygon.area):
        return halfplanes(ring)
    return halfplanes(ring_of(shapely.orient_polygons(shapely.convex_hull(polygon))))


def convex_pieces(polygon: shapely.Polygon) -> tuple[np.ndarray, ...]:
    """Split a polygon (holes allowed) into convex pieces, each (V_p, 2) [m] CCW.

    A convex polygon stays one piece.  Otherwise: constrained Delaunay triangles (input vertices
    only), merged across their diagonals while the union stays convex (Hertel & Mehlhorn 1983:
    at most 4× the optimal number of pieces).  The pieces tile the polygon exactly.
    """
    polygon = shapely.orient_polygons(polygon)
    if polygon.is_empty or polygon.area <= 0.0:
        return ()
    tol = RELATIVE_EPS * polygon.area  # [m²] on a turn
    outer = ring_of(polygon)
    if len(polygon.interiors) == 0 and is_convex(outer, tol=tol):
        return (drop_collinear(outer),)
    verts, faces = _triangles(polygon)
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
    return tuple(np.ascontiguousarray(drop_collinear(verts[face])) for face in faces)


def _triangles(polygon: shapely.Polygon) -> tuple[np.ndarray, list[list[int]]]:
    """Vertices (V, 2) and CCW index triangles of a constrained Delaunay triangulation."""
    tri_xy = shapely.get_coordinates(shapely.constrained_delaunay_triangles(polygon))
    tri_xy = tri_xy.reshape(-1, 4, 2)[:, :3]
    verts, index = np.unique(tri_xy.reshape(-1, 2), axis=0, return_inverse=True)
    faces = []
    for t in index.reshape(-1, 3):
        a, b, c = verts[t]
        cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        if abs(cross) <= DEGENERATE_AREA_RTOL * polygon.area:
            continue  # a degenerate triangle adds nothing
        faces.append(list(t) if cross > 0 else [t[0], t[2], t[1]])
    return verts, faces
