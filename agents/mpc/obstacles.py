"""Obstacle geometry: supporting half-planes of convex pieces and circles, and their selection.

An obstacle row reads n' p^j >= off + D_s + obstacle_margin, with n the unit normal of the
obstacle's supporting half-plane at the linearization point (pointing away from it). Pieces
are handled together through an edge table (vectorized over points and pieces).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.mpc.constants import DIRECTION_EPS, DIVISION_FLOOR


def convex_halfplanes(polygon) -> tuple[np.ndarray, np.ndarray]:
    """Inward half-planes ``A p <= b`` of the convex hull of a polygon (V, 2) [m].

    Returns ``A (K, 2)`` with unit rows and ``b (K,)`` [m].

    >>> a, b = convex_halfplanes([[0, 0], [2, 0], [2, 1], [0, 1]])
    >>> bool(np.all(a @ [1.0, 0.5] <= b)), bool(np.all(a @ [3.0, 0.5] <= b))
    (True, False)
    """
    import shapely

    hull = shapely.convex_hull(shapely.Polygon(np.asarray(polygon, dtype=float)))
    v = np.asarray(shapely.get_coordinates(shapely.orient_polygons(hull)))[:-1]  # CCW
    e = np.roll(v, -1, axis=0) - v
    length = np.hypot(e[:, 0], e[:, 1])
    keep = length > DIRECTION_EPS
    n = np.stack([e[keep, 1], -e[keep, 0]], axis=1) / length[keep, None]  # outward normals
    return n, np.einsum("ij,ij->i", n, v[keep])


@dataclass(frozen=True, slots=True)
class EdgeTable:
    """Edges of P convex pieces, each padded to V vertices by repeating its last one.

    tab (10, P V) rows: edge start ax, ay; edge vector bx, by; 1/|b|^2 and 1/|b| (0 on the
    padding's zero-length edges); the outward unit normal nx, ny; its offset n'a; a mask
    (+inf on padding edges, which are never "nearest" from inside).
    """

    tab: np.ndarray
    n_pieces: int
    n_vertices: int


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
    return EdgeTable(tab, n_p, vm)


def select_edges(edges: EdgeTable, sel: np.ndarray) -> EdgeTable:
    """The edge table of the pieces ``sel`` (indices) only."""
    tab, n_p, vm = edges.tab, edges.n_pieces, edges.n_vertices
    return EdgeTable(tab.reshape(10, n_p, vm)[:, sel].reshape(10, -1), len(sel), vm)


class EdgeCache:
    """``edge_table(pieces)``, cached on the pieces' values (they change only now and then)."""

    def __init__(self):
        self._key: tuple | None = None
        self._val: EdgeTable | None = None

    def __call__(self, pieces: tuple[np.ndarray, ...]) -> EdgeTable:
        key = tuple(v.tobytes() for v in pieces)
        if key != self._key:
            self._key, self._val = key, edge_table(pieces)
        return self._val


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
    start = np.arange(n)[:, None] * (n_p * vm) + np.arange(n_p) * vm  # (N, P) flat offsets
    j = start + np.argmin(d2.reshape(n, n_p, vm), axis=2)  # nearest edge (flat index)
    e = start + np.argmin(sd.reshape(n, n_p, vm), axis=2)  # nearest edge line from inside
    dist = np.sqrt(d2.ravel()[j])
    inside = (sd.ravel()[e] >= 0.0) | (dist < DIRECTION_EPS)
    inv = 1.0 / np.maximum(dist, DIRECTION_EPS)
    nox = dx.ravel()[j] * inv
    noy = dy.ravel()[j] * inv
    off = nox * px[:, None]
    off += noy * py[:, None]
    off -= dist  # n' f = n' p - |p - f| at the nearest point f
    e %= n_p * vm  # the edge's column in the table
    n_x = np.where(inside, onx[e], nox)
    n_y = np.where(inside, ony[e], noy)
    return n_x, n_y, np.where(inside, ooff[e], off), np.where(inside, 0.0, dist)


def circle_halfplanes(px, py, circles: np.ndarray, p0: np.ndarray):
    """Supporting half-planes n' p >= off of circles (C, 3) [cx, cy, r] at points px, py (N,).

    Returns n_x, n_y, off (N, C). A point on a centre takes the direction from the centre to
    p0 (or +x if p0 is there too).
    """
    cx, cy, cr = circles[:, 0], circles[:, 1], circles[:, 2]
    dx, dy = px[:, None] - cx, py[:, None] - cy  # (N, C)
    r = np.hypot(dx, dy)
    fb = p0 - circles[:, :2]  # fallback direction: from the centre to p_0
    fr = np.hypot(fb[:, 0], fb[:, 1])
    fb = np.where(
        (fr > DIRECTION_EPS)[:, None],
        fb / np.maximum(fr, DIVISION_FLOOR)[:, None],
        np.array([1.0, 0.0]),
    )
    ok = r > DIRECTION_EPS
    r = np.maximum(r, DIRECTION_EPS)
    c_x = np.where(ok, dx / r, fb[:, 0])
    c_y = np.where(ok, dy / r, fb[:, 1])
    return c_x, c_y, c_x * cx + c_y * cy + cr


@dataclass(frozen=True, slots=True)
class ObstacleSelection:
    """The obstacles that get rows in one solve, nearest first: pieces (EdgeTable or None),
    circles (C', 3), and count (pieces + circles, <= max_obstacles)."""

    pieces: EdgeTable | None
    circles: np.ndarray
    count: int

    def halfplanes(self, px, py, p0, at=None, cols=None):
        """Supporting half-planes n' p >= off of the selected pieces and circles.

        px, py: (T,) [m] the linearization points. Returns n_x, n_y (T, O') (unit normals,
        pointing away from the obstacle) and off (T, O') [m]. For a point inside a piece (or on
        it) the outward normal of the piece's nearest edge. ``at``: ``support`` of all the
        pieces at these points already, of which the columns ``cols`` are the selected ones.
        """
        circ = self.circles
        if self.pieces is not None:
            if at is None:
                n_x, n_y, off, _ = support(px, py, self.pieces)
            else:
                n_x, n_y, off = (v[:, cols] for v in at[:3])
            if not len(circ):
                return n_x, n_y, off
        c_x, c_y, c_off = circle_halfplanes(px, py, circ, p0)
        if self.pieces is None:
            return c_x, c_y, c_off
        return np.hstack([n_x, c_x]), np.hstack([n_y, c_y]), np.hstack([off, c_off])


def select_obstacles(p0, edges: EdgeTable | None, circles, far: float, n_max: int):
    """The nearest pieces and circles closer than ``far`` [m] to p0, at most n_max.

    Returns the selection, ``support`` of all the pieces at p0 (or None) and the selected
    pieces' indices.
    """
    n_p = 0 if edges is None else edges.n_pieces
    at_p0 = support(p0[:1], p0[1:], edges) if n_p else None  # (1, P) each
    d_pieces = at_p0[3][0] if n_p else np.zeros(0)
    d_circ = np.hypot(p0[0] - circles[:, 0], p0[1] - circles[:, 1]) - circles[:, 2]
    dist = np.concatenate([d_pieces, d_circ])
    order = np.argsort(dist, kind="stable")
    order = order[dist[order] < far][:n_max]
    sel_p = order[order < n_p]
    pieces = None
    if len(sel_p):
        pieces = edges if len(sel_p) == n_p else select_edges(edges, sel_p)
    return ObstacleSelection(pieces, circles[order[order >= n_p] - n_p], len(order)), at_p0, sel_p
