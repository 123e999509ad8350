"""Distances from points to convex polygons, vectorized over points, pieces and edges."""

from __future__ import annotations

import numpy as np

from hmpcc.model.tolerances import TINY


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
        self._ab2 = np.maximum(np.einsum("pvj,pvj->pv", ab, ab), TINY)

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
