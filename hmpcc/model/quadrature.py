"""Integrals of the density over polygons: mass, first and second moments (docs/design.md §4, §7).

For a polygonal region V (non-convex, multi-part and holed are fine) and the mixture φ,

    mass = ∫_V φ,   first = ∫_V q φ (2,),   second = ∫_V ‖q‖² φ,

accurate to well below 1e-3 relative.  V is triangulated once (``constrained_delaunay_triangles``,
no Steiner points), then each triangle gets the 7-point degree-5 rule (Radon), refined where an
a-priori error estimate asks for it: the rule's error on a triangle of diameter h is bounded by
C h⁶ ∫|D⁶φ|, and for a Gaussian |D⁶ N| ≲ N (3 + d_M²)³ / σ_min⁶ (d_M the Mahalanobis distance),
so the estimate costs one extra column per evaluated point.  A triangle is accepted when its
estimate is below ``tol`` times its area share of the region's mass; otherwise it is split so
that its diameter shrinks by the needed power of two (thin triangles, the ones a disk polygon
yields, are cut into strips along their length; others into n² similar triangles).  The
constant C was calibrated on random triangles and Gaussians (observed error/estimate ≤ 1.1e-7
over 300 draws, C = 1e-6), so the estimate is pessimistic: with the default ``tol`` = 1e-3 the
observed errors on random cells and mixtures stay below 1e-5 relative (tests/test_geometry.py).
Everything is vectorized over all triangles of all regions at once; the loop is over refinement
passes (2 to 4 on typical cells).

>>> import shapely
>>> from hmpcc.model.density import Density
>>> phi = Density.from_arrays([1.0], [[0.0, 0.0]], [[[1.0, 0.0], [0.0, 1.0]]])
>>> mass, first, second = moments(shapely.box(-10, -10, 10, 10), phi)
>>> round(mass, 6), round(second, 6)  # ∫ φ = 1 and ∫ ‖q‖² φ = trace(S) = 2
(1.0, 2.0)
"""

from __future__ import annotations

import logging

import numpy as np
import shapely

from hmpcc.model.density import Density
from hmpcc.model.polygons import is_convex_ring, polygon_parts
from hmpcc.model.tolerances import TINY

log = logging.getLogger(__name__)

# 7-point degree-5 rule on the triangle (Radon 1948): barycentric points and weights (sum 1)
_S15 = np.sqrt(15.0)
_A1, _A2 = (6.0 - _S15) / 21.0, (6.0 + _S15) / 21.0
_W1, _W2 = (155.0 - _S15) / 1200.0, (155.0 + _S15) / 1200.0
_BARY = np.array(
    [
        [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0],
        [_A1, _A1, 1.0 - 2.0 * _A1],
        [_A1, 1.0 - 2.0 * _A1, _A1],
        [1.0 - 2.0 * _A1, _A1, _A1],
        [_A2, _A2, 1.0 - 2.0 * _A2],
        [_A2, 1.0 - 2.0 * _A2, _A2],
        [1.0 - 2.0 * _A2, _A2, _A2],
    ]
)
_WEIGHTS = np.array([9.0 / 40.0, _W1, _W1, _W1, _W2, _W2, _W2])

_ERROR_CONSTANT = 1e-6  # C of the a-priori estimate (see the module docstring)
_MAX_PASSES = 24
_MAX_TRIANGLES = 400_000  # refinement stops (with a warning) beyond this many live triangles


def _uniform_template(n: int) -> np.ndarray:
    """(n², 3, 3) barycentric vertices of the n×n similar subdivision of a triangle."""
    tris = []
    for i in range(n):
        for j in range(n - i):
            a = (i, j)
            b = (i + 1, j)
            c = (i, j + 1)
            tris.append((a, b, c))
            if j < n - i - 1:
                tris.append((b, (i + 1, j + 1), c))
    out = np.empty((len(tris), 3, 3))
    for k, tri in enumerate(tris):
        for v, (i, j) in enumerate(tri):
            out[k, v] = (1.0 - (i + j) / n, i / n, j / n)
    return out


def _strip_template(n: int) -> np.ndarray:
    """(2n − 1, 3, 3) barycentric vertices of n strips of a triangle across its vertex 0.

    Strip k lies between the lines at fractions k/n and (k+1)/n of the way from vertex 0 to the
    opposite edge: a thin triangle whose short edge is (1, 2) becomes 2n − 1 short triangles.
    """

    def point(f: float, side: int) -> tuple[float, float, float]:
        return (1.0 - f, f, 0.0) if side == 1 else (1.0 - f, 0.0, f)

    tris = [(point(0.0, 1), point(1.0 / n, 1), point(1.0 / n, 2))]
    for k in range(1, n):
        f0, f1 = k / n, (k + 1) / n
        tris.append((point(f0, 1), point(f1, 1), point(f1, 2)))
        tris.append((point(f0, 1), point(f1, 2), point(f0, 2)))
    return np.array(tris)


_HALVINGS = (1, 2, 3)  # diameter shrinks by 2, 4 or 8 per pass


def _row_template(bary: np.ndarray) -> np.ndarray:
    """(6, S * 6) matrix taking a triangle row [x0, y0, x1, y1, x2, y2] to its S sub-triangles."""
    s = len(bary)
    out = np.zeros((6, s * 6))
    for t in range(s):
        for v in range(3):
            for d in range(2):
                out[d::2, t * 6 + 2 * v + d] = bary[t, v]
    return out


# keyed by 2 k + thin (k halvings; thin: strips along the long direction, else n² similar)
_TEMPLATES = {
    2 * k + thin: _row_template(_strip_template(2**k) if thin else _uniform_template(2**k))
    for k in _HALVINGS
    for thin in (0, 1)
}
# column orders of a triangle row that put the vertex opposite edge e = (e, e + 1) first
_ROTATE6 = np.array([[4, 5, 0, 1, 2, 3], [0, 1, 2, 3, 4, 5], [2, 3, 4, 5, 0, 1]])


def _fan(ring: np.ndarray) -> np.ndarray:
    """Triangles (V, 3, 2) of a convex closed ring (V + 1, 2), fanned from its vertex mean."""
    c = ring[:-1].mean(axis=0)
    tris = np.empty((len(ring) - 1, 3, 2))
    tris[:, 0] = c
    tris[:, 1] = ring[:-1]
    tris[:, 2] = ring[1:]
    return tris


def triangulate(geoms) -> tuple[np.ndarray, np.ndarray]:
    """Triangles covering polygonal geometries exactly (input vertices plus fan centres).

    A convex polygon without holes is fanned from its vertex mean (cheap, and its triangles are
    half as long as a Delaunay triangulation's on a disk polygon); any other polygon gets the
    constrained Delaunay triangulation (``shapely.constrained_delaunay_triangles``).

    geoms: one shapely geometry or a sequence of G.  Returns ``tris (T, 3, 2)`` [m] and
    ``owner (T,)`` int, the index of the geometry each triangle belongs to.
    """
    if isinstance(geoms, shapely.Geometry):
        geoms = [geoms]
    fans, fan_owner, hard, hard_owner = [], [], [], []
    for i, geom in enumerate(geoms):
        for poly in polygon_parts(geom):
            ring = shapely.get_coordinates(poly.exterior)
            if shapely.get_num_interior_rings(poly) == 0 and is_convex_ring(ring):
                fans.append(_fan(ring))
                fan_owner.append(np.full(len(ring) - 1, i))
            else:
                hard.append(poly)
                hard_owner.append(i)
    if hard:
        collections = shapely.constrained_delaunay_triangles(np.array(hard, dtype=object))
        counts = shapely.get_num_geometries(collections)
        fans.append(shapely.get_coordinates(collections).reshape(-1, 4, 2)[:, :3])
        fan_owner.append(np.repeat(np.array(hard_owner), counts))
    if not fans:
        return np.zeros((0, 3, 2)), np.zeros(0, dtype=int)
    return np.concatenate(fans), np.concatenate(fan_owner)


def _mixture_terms(density: Density, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """φ (T, 7) and the rule-weighted sixth-derivative bound (T,) at rule points x, y (T, 7).

    The bound is Σ_q W_q Σ_c w_c N_c(x_q) (3 + d_M²)³ / σ_c⁶.
    """
    f = d6 = None
    for k in range(len(density)):  # loop over components (few), never over points
        dx, dy = x - density.means[k, 0], y - density.means[k, 1]
        p = density.precisions[k]
        q = p[0, 0] * (dx * dx) + (2.0 * p[0, 1]) * (dx * dy) + p[1, 1] * (dy * dy)
        fk = np.exp(-0.5 * q)
        fk *= density.norms[k]
        q += 3.0
        gk = fk * (q * q * q)
        gk *= density.sigma_min[k] ** -6.0
        if f is None:
            f, d6 = fk, gk
        else:
            f += fk
            d6 += gk
    return f, d6 @ _WEIGHTS


# triangle rows [x0, y0, x1, y1, x2, y2] @ these: x and y of the edges (0,1), (1,2), (2,0)
_EDGE_X = np.array([[-1, 0, 1], [0, 0, 0], [1, -1, 0], [0, 0, 0], [0, 1, -1], [0, 0, 0]], float)
_EDGE_Y = np.roll(_EDGE_X, 1, axis=0)
_BARY_T = np.ascontiguousarray(_BARY.T)  # (3, 7)


def batch_moments(geoms, density: Density, tol: float = 1e-3):
    """Moments of many regions at once (vectorized over all their triangles).

    geoms: one shapely geometry or a sequence of G (polygonal parts are used; empty allowed).
    tol: relative accuracy asked of the a-priori error estimate (the achieved error is far
    smaller, see the module docstring).
    Returns ``mass (G,)`` [-], ``first (G, 2)`` [m] and ``second (G,)`` [m²]:
    ∫φ, ∫ q φ and ∫ ‖q‖² φ over each region.
    """
    if not tol > 0.0:
        raise ValueError(f"tol must be positive, got {tol!r}")
    geoms = [geoms] if isinstance(geoms, shapely.Geometry) else list(geoms)
    g = len(geoms)
    tris, owner = triangulate(geoms)
    if len(tris) == 0:
        return np.zeros(g), np.zeros((g, 2)), np.zeros(g)
    return _integrate(tris, owner, g, density, tol)


def _integrate(tris, owner, g, density, tol):
    """The adaptive rule over triangles (T, 3, 2) owned by G regions; see `batch_moments`."""
    acc = np.zeros((g, 4))  # accepted [mass, first x, first y, second] per region
    tri6 = np.ascontiguousarray(tris, dtype=float).reshape(-1, 6)
    tol_density = None
    for npass in range(_MAX_PASSES):
        ex, ey = tri6 @ _EDGE_X, tri6 @ _EDGE_Y  # (T, 3) edge vectors
        area = 0.5 * np.abs(ex[:, 0] * ey[:, 2] - ey[:, 0] * ex[:, 2])  # (T,) [m²]
        if tol_density is None:  # per unit area and unit mass of each region
            region_area = area.sum() if g == 1 else np.bincount(owner, area, minlength=g)
            tol_density = tol / np.maximum(region_area, TINY)
        x, y = tri6[:, 0::2] @ _BARY_T, tri6[:, 1::2] @ _BARY_T  # (T, 7) rule points
        f, d6 = _mixture_terms(density, x, y)
        fw = f * (area[:, None] * _WEIGHTS)  # (T, 7) quadrature terms
        edges2 = ex * ex + ey * ey  # (T, 3) squared edge lengths
        long2 = edges2.max(axis=1)
        est = (_ERROR_CONSTANT * long2 * long2 * long2) * d6  # error per unit area
        if g == 1:
            allowed = tol_density * (acc[0, 0] + fw.sum())
        else:
            mass_now = acc[:, 0] + np.bincount(owner, fw.sum(axis=1), minlength=g)
            allowed = (tol_density * mass_now)[owner]
        done = est <= allowed
        all_done = bool(done.all())
        if not all_done and (npass == _MAX_PASSES - 1 or len(tri6) > _MAX_TRIANGLES):
            log.warning(
                "quadrature: refinement stopped after %d passes with %d triangles "
                "(estimated relative error %.1e)",
                npass + 1,
                len(tri6),
                float(np.max(est / np.maximum(allowed, TINY))) * tol,
            )
            done[:], all_done = True, True
        if not all_done:
            fw, x, y = fw[done], x[done], y[done]
        r2 = x * x
        r2 += y * y
        if g == 1:
            acc[0] += (fw.sum(), np.vdot(fw, x), np.vdot(fw, y), np.vdot(fw, r2))
        else:
            own = owner if all_done else owner[done]
            acc[:, 0] += np.bincount(own, fw.sum(axis=1), minlength=g)
            acc[:, 1] += np.bincount(own, (fw * x).sum(axis=1), minlength=g)
            acc[:, 2] += np.bincount(own, (fw * y).sum(axis=1), minlength=g)
            acc[:, 3] += np.bincount(own, (fw * r2).sum(axis=1), minlength=g)
        if all_done:
            break
        keep = ~done
        ratio = est[keep] / np.maximum(allowed if g == 1 else allowed[keep], TINY)
        tri6, owner = _refine(tri6[keep], owner[keep], edges2[keep], ratio)
    return acc[:, 0], acc[:, 1:3], acc[:, 3]


def _refine(tri6, owner, edges2, ratio):
    """Split each triangle so that its diameter shrinks by 2^k, k from its error ratio.

    tri6: (T, 6) rows [x0, y0, x1, y1, x2, y2]; edges2: (T, 3) squared lengths of the edges
    (0,1), (1,2), (2,0).  Returns the sub-triangles (T', 6) and their owners (T',).
    """
    n = len(tri6)
    rows = np.arange(n)
    # the error scales as h⁶: k halvings divide it by 64^k
    k = np.ceil(np.log2(np.maximum(ratio, 1.0)) / 6.0)
    k = np.minimum(np.maximum(k, 1), _HALVINGS[-1]).astype(int)
    shortest = np.argmin(edges2, axis=1)
    # the vertex opposite the shortest edge becomes vertex 0 (orientation is kept)
    tri6 = tri6[rows[:, None], _ROTATE6[shortest]]
    thin = edges2[rows, shortest] * 4.0**k <= edges2.max(axis=1)  # short edge already small
    code = 2 * k + thin
    out_t, out_o = [], []
    for c in np.flatnonzero(np.bincount(code)):  # the codes present (np.unique, cheaper)
        sel = code == c
        template = _TEMPLATES[int(c)]  # (6, S * 6): parent rows -> sub-triangle rows
        out_t.append((tri6[sel] @ template).reshape(-1, 6))
        out_o.append(np.repeat(owner[sel], template.shape[1] // 6))
    if len(out_t) == 1:
        return out_t[0], out_o[0]
    return np.concatenate(out_t), np.concatenate(out_o)


def moments(geom, density: Density, tol: float = 1e-3) -> tuple[float, np.ndarray, float]:
    """Moments of φ over one region: ``(mass, first (2,) [m], second [m²])``.

    mass = ∫_V φ, first = ∫_V q φ, second = ∫_V ‖q‖² φ; zeros for an empty region.
    """
    mass, first, second = batch_moments([geom], density, tol)
    return float(mass[0]), first[0], float(second[0])


def centroid_and_mass(geom, density: Density, tol: float = 1e-3) -> tuple[np.ndarray, float]:
    """Centroid C = ∫ q φ / ∫ φ (2,) [m] and mass ∫ φ of a region.

    A region of zero mass (or empty) gets its geometric centroid (NaN only for an empty region).
    """
    mass, first, _ = moments(geom, density, tol)
    if mass > 0.0 and np.all(np.isfinite(first / mass)):
        return first / mass, mass
    polys = polygon_parts(geom)
    if not polys:
        return np.full(2, np.nan), 0.0
    return shapely.get_coordinates(shapely.centroid(shapely.MultiPolygon(polys)))[0], mass
