"""Distances from points to convex polygons, vectorized over points, pieces and edges.

One implementation serves the world (metrics, the baseline's repulsion) and the robot's MPC
(obstacle half-planes): `edge_table` precomputes the pieces' edges once, `support` gives, at
many points, each piece's distance and its supporting half-plane.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from hmpcc.model.tolerances import DIRECTION_EPS


@dataclass(frozen=True, slots=True)
class EdgeTable:
    """Edges of P convex pieces, each padded to V vertices by repeating its last one.

    tab (10, P V) rows: edge start ax, ay; edge vector bx, by; 1/|b|^2 and 1/|b| (0 on the
    padding's zero-length edges); the outward unit normal nx, ny; its offset n'a; a mask
    (+inf on padding edges, which are never "nearest" from inside). box (P, 4): each piece's
    bounding box [x_min, y_min, x_max, y_max] [m] (`near_pieces`).
    """

    tab: np.ndarray
    n_pieces: int
    n_vertices: int
    box: np.ndarray


def edge_table(pieces: tuple[np.ndarray, ...]) -> EdgeTable:
    """The edge table of convex pieces (V_k, 2) [m] (CCW or CW)."""
    n_p, vm = len(pieces), max(len(v) for v in pieces)
    v = np.empty((n_p, vm, 2))
    for k, piece in enumerate(pieces):
        v[k, : len(piece)] = piece
        v[k, len(piece) :] = piece[-1]
    nxt = np.concatenate([v[:, 1:], v[:, :1]], axis=1)
    area2 = np.sum(v[..., 0] * nxt[..., 1] - nxt[..., 0] * v[..., 1], axis=1)
    for k in np.flatnonzero(area2 < 0.0):  # clockwise: reverse to CCW (rare)
        m = len(pieces[k])
        v[k, :m] = pieces[k][::-1]
        v[k, m:] = pieces[k][0]
        nxt[k] = np.concatenate([v[k, 1:], v[k, :1]])
    tab = np.empty((10, n_p * vm))
    tab[0:2] = v.reshape(-1, 2).T
    tab[2:4] = (nxt - v).reshape(-1, 2).T
    length = np.hypot(tab[2], tab[3])
    real = length > DIRECTION_EPS
    il = np.where(real, 1.0 / np.where(real, length, 1.0), 0.0)
    tab[4], tab[5] = il * il, il
    tab[6], tab[7] = tab[3] * il, -tab[2] * il
    tab[8] = tab[6] * tab[0] + tab[7] * tab[1]
    tab[9] = np.where(real, 0.0, np.inf)
    box = np.concatenate([v.min(axis=1), v.max(axis=1)], axis=1)
    return EdgeTable(tab, n_p, vm, box)


def select_edges(edges: EdgeTable, sel: np.ndarray) -> EdgeTable:
    """The edge table of the pieces ``sel`` (indices) only."""
    tab, n_p, vm = edges.tab, edges.n_pieces, edges.n_vertices
    return EdgeTable(tab.reshape(10, n_p, vm)[:, sel].reshape(10, -1), len(sel), vm,
                     edges.box[sel])


BOX_MARGIN = 1e-3  # [m] far beyond any rounding of `support`'s distances (and DIRECTION_EPS)


def near_pieces(px: np.ndarray, py: np.ndarray, edges: EdgeTable, gap: float) -> np.ndarray:
    """(N,) bool: which points px, py (N,) [m] come within ``gap`` [m] (plus BOX_MARGIN) of
    some piece's bounding box. Every other point is farther than ``gap`` from every piece, so
    a caller that only asks "is a distance below gap?" runs `support` on these points alone
    (its results per point do not depend on the other points)."""
    g = float(gap) + BOX_MARGIN
    b = edges.box
    return ((px[:, None] >= b[:, 0] - g) & (px[:, None] <= b[:, 2] + g)
            & (py[:, None] >= b[:, 1] - g) & (py[:, None] <= b[:, 3] + g)).any(axis=1)


def near_distances(points: np.ndarray, edges: EdgeTable, gap: float):
    """The points (N, 2) [m] that `near_pieces` keeps for ``gap`` [m]: their indices (n,) and
    their distances (n, P) [m] to every piece (0 inside). A point left out is farther than
    ``gap`` from every piece; the distances are `support`'s, bit for bit."""
    near = np.flatnonzero(near_pieces(points[:, 0], points[:, 1], edges, gap))
    if not len(near):
        return near, np.zeros((0, edges.n_pieces))
    return near, support(points[near, 0], points[near, 1], edges)[3]


def support(px: np.ndarray, py: np.ndarray, edges: EdgeTable):
    """Supporting half-planes of convex pieces at points px, py (N,) [m].

    Returns n_x, n_y (N, P) unit normals away from each piece, off (N, P) with n' p >= off on
    the point's side, and the distance (N, P) [m] (0 inside). Outside a piece the normal points
    from its nearest point to p; inside (or on it), it is the outward normal of the nearest edge.
    """
    n_p, vm = edges.n_pieces, edges.n_vertices
    ax, ay, bx, by, il2, il, onx, ony, ooff, mask = edges.tab
    n = len(px)
    apx = px[:, None] - ax  # (N, E) from each edge's start to p
    apy = py[:, None] - ay
    s = apx * bx
    s += apy * by
    s *= il2
    np.maximum(s, 0.0, out=s)
    np.minimum(s, 1.0, out=s)  # the nearest point's fraction along each edge
    dx = apx - s * bx  # from each edge's nearest point to p
    dy = apy - s * by
    d2 = dx * dx
    d2 += dy * dy
    sd = bx * apy
    sd -= by * apx
    sd *= il
    sd += mask  # signed distance to each edge line (+ inside; padding edges +inf)
    start = _starts(n, n_p, vm)  # (N, P) flat offsets of each point's pieces
    j = start + np.argmin(d2.reshape(n, n_p, vm), axis=2)  # nearest edge (flat index)
    dist = np.sqrt(d2.ravel()[j])
    # inside a piece: on the inner side of all its edge lines (padding edges never count)
    inside = (sd.reshape(n, n_p, vm).min(axis=2) >= 0.0) | (dist < DIRECTION_EPS)
    inv = 1.0 / np.maximum(dist, DIRECTION_EPS)
    nox = dx.ravel()[j] * inv
    noy = dy.ravel()[j] * inv
    off = nox * px[:, None]
    off += noy * py[:, None]
    off -= dist  # n' f = n' p - |p - f| at the nearest point f
    if not inside.any():  # (as mostly)
        return nox, noy, off, dist
    e = np.argmin(sd.reshape(n, n_p, vm), axis=2) + np.arange(n_p) * vm  # nearest edge line
    n_x = np.where(inside, onx[e], nox)
    n_y = np.where(inside, ony[e], noy)
    return n_x, n_y, np.where(inside, ooff[e], off), np.where(inside, 0.0, dist)


@functools.lru_cache(maxsize=64)
def _starts(n: int, n_p: int, vm: int) -> np.ndarray:
    """(N, P) the flat offsets of each point's pieces in the (N, P V) tables of `support`."""
    out = np.arange(n)[:, None] * (n_p * vm) + np.arange(n_p) * vm
    out.flags.writeable = False
    return out


class ConvexSet:
    """Convex polygons, precomputed once for vectorized distance queries.

    pieces: tuple of (V_p, 2) [m] convex polygons (CCW or CW, not closed).
    """

    __slots__ = ("count", "_edges")

    def __init__(self, pieces: tuple[np.ndarray, ...]):
        pieces = tuple(np.asarray(v, dtype=float).reshape(-1, 2) for v in pieces)
        self.count = len(pieces)
        self._edges = edge_table(pieces) if pieces else None

    def nearest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``dist (N, P)`` [m] (0 inside a piece) and ``nearest (N, P, 2)`` [m] of points (N, 2);
        a point inside a piece is its own nearest point."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        n = len(points)
        if self.count == 0:
            return np.zeros((n, 0)), np.zeros((n, 0, 2))
        n_x, n_y, _, dist = support(points[:, 0], points[:, 1], self._edges)
        nearest = points[:, None, :] - dist[..., None] * np.stack([n_x, n_y], axis=-1)
        return dist, nearest

    def distance(self, points: np.ndarray) -> np.ndarray:
        """``dist (N, P)`` [m] from points (N, 2) to each piece (0 inside)."""
        return self.nearest(points)[0]


def nearest_on_convex(points: np.ndarray, pieces: tuple[np.ndarray, ...]):
    """Nearest points of convex polygons to query points, vectorized.

    points: (N, 2) [m]; pieces: tuple of (V_p, 2) [m] convex polygons (not closed).
    Returns ``dist (N, P)`` [m] (0 for a point inside a piece) and ``nearest (N, P, 2)`` [m].
    """
    return ConvexSet(tuple(pieces)).nearest(points)
