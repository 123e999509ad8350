"""Planar geometry shared by the world and the robots: environment, convex pieces, distances."""

from __future__ import annotations

import numpy as np


def nearest_on_convex(points: np.ndarray, pieces: tuple[np.ndarray, ...]):
    """Nearest points of convex polygons to query points, vectorized.

    points: (N, 2) [m]; pieces: tuple of (V_p, 2) [m] convex polygons (CCW, not closed).
    Returns ``dist (N, P)`` [m] (0 for a point inside a piece) and ``nearest (N, P, 2)`` [m].
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    n, p = len(points), len(pieces)
    if p == 0:
        return np.zeros((n, 0)), np.zeros((n, 0, 2))
    counts = np.array([len(v) for v in pieces])
    a = np.concatenate(pieces)  # (E, 2) edge starts
    b = np.concatenate([np.roll(v, -1, axis=0) for v in pieces])  # (E, 2) edge ends
    ab = b - a
    ab2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    ap = points[:, None, :] - a[None, :, :]  # (N, E, 2)
    s = np.clip(np.einsum("nej,ej->ne", ap, ab) / ab2, 0.0, 1.0)
    foot = a[None] + s[..., None] * ab[None]  # (N, E, 2)
    d2 = np.einsum("nej,nej->ne", points[:, None] - foot, points[:, None] - foot)
    # inside test: left of (or on) every edge of a CCW piece
    cross = ab[None, :, 0] * ap[..., 1] - ab[None, :, 1] * ap[..., 0]  # (N, E)
    dist = np.empty((n, p))
    nearest = np.empty((n, p, 2))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    for k in range(p):  # loop over pieces (few), never over points
        sl = slice(starts[k], starts[k] + counts[k])
        j = np.argmin(d2[:, sl], axis=1)
        rows = np.arange(n)
        dist[:, k] = np.sqrt(d2[:, sl][rows, j])
        nearest[:, k] = foot[:, sl][rows, j]
        inside = np.all(cross[:, sl] >= 0.0, axis=1)
        dist[inside, k] = 0.0
    return dist, nearest
