"""Obstacle geometry: supporting half-planes of convex pieces and circles, and their selection.

An obstacle row reads n' p^j >= off + D_s + obstacle_margin, with n the unit normal of the
obstacle's supporting half-plane at the linearization point (pointing away from it). Pieces
are handled together through an edge table (vectorized over points and pieces).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.mpc.constants import DIRECTION_EPS, DIVISION_FLOOR
from hmpcc.model.convex_set import (  # noqa: F401
    EdgeTable,
    edge_table,
    near_distances,
    near_pieces,
    select_edges,
    support,
)
from hmpcc.model.geometry import convex_halfplanes  # noqa: F401


class EdgeCache:
    """``edge_table(pieces)``, cached on the pieces' values (they change only now and then)."""

    def __init__(self):
        self._key: tuple | None = None
        self._val: EdgeTable | None = None

    def __call__(self, pieces: tuple[np.ndarray, ...]) -> EdgeTable:
        """The edge table of `pieces`, rebuilt only when their values changed."""
        key = tuple(v.tobytes() for v in pieces)
        if key != self._key:
            self._key, self._val = key, edge_table(pieces)
        return self._val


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
