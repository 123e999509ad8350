"""Yielding: among plans as safe as each other, the robot does not close in on a person about
to be within D_s of it.

A contact counts against the robot when it moved toward the person over the half second
before (docs/design.md §7). In a conflict the stage's candidates often differ by a sidestep
across a person's path that also creeps toward them by a few centimetres. So `Score.key`
ranks a plan whose first step moves the robot toward such a person below every plan as deep
inside D_s that does not, and the escape manoeuvres include the directions that close in on
none of them (`yielding_directions`). A person is *about to be within D_s* when, over the
next WINDOW, their predicted mean comes within D_s + MARGIN of where the robot stands, or of
where the plan takes it. Yielding is not bought with safety: a plan deeper inside D_s never
wins by it (measured: docs/mpc-notes.md, "Yielding").
"""

from __future__ import annotations

import numpy as np

from agents.mpc.safety.paths import closest

WINDOW = 0.5  # [s] how far ahead a person counts as about to be near
MARGIN = 0.1  # [m] beyond D_s: the predicted mean is only a mean


def _ahead(means: np.ndarray, dt: float) -> np.ndarray:
    """The finite predicted means (H, T, 2) [m] over the first WINDOW: (H', K, 2)."""
    means = np.asarray(means, dtype=float).reshape(-1, *np.shape(means)[-2:])
    means = means[np.isfinite(means).all(axis=(1, 2))]
    k = max(1, min(int(round(WINDOW / dt)), means.shape[1]))
    return means[:, :k]


def _units(v: np.ndarray) -> np.ndarray:
    """The rows of v (K, 2) scaled to unit length."""
    return v / np.maximum(np.hypot(v[:, 0], v[:, 1]), 1e-12)[:, None]


def closing_in(rollouts: np.ndarray, means: np.ndarray, safety_distance: float,
               dt: float) -> np.ndarray:
    """(N,) [m]: how far each plan's first step (rollouts (N, T+1, nx) from one x^0) moves the
    robot toward the people about to be within D_s (``means`` (H, T, 2) [m], the predicted
    means at j = 1..T; toward where each is predicted next), the most over them; 0 for a plan
    that closes in on nobody."""
    rollouts = np.asarray(rollouts, dtype=float)
    ahead = _ahead(means, dt)
    if not len(ahead):
        return np.zeros(len(rollouts))
    p0 = rollouts[0, 0, :2]
    near = float(safety_distance) + MARGIN
    plan = rollouts[:, 1:ahead.shape[1] + 1, :2]  # (N, K', 2)
    gap = np.hypot(plan[:, None, :, 0] - ahead[None, :, :plan.shape[1], 0],
                   plan[:, None, :, 1] - ahead[None, :, :plan.shape[1], 1]).min(axis=2)
    about = (closest(ahead, p0) < near)[None] | (gap < near)  # (N, H)
    moved = (rollouts[:, 1, :2] - p0) @ _units(ahead[:, 0] - p0).T  # (N, H) [m]
    return np.where(about, np.maximum(moved, 0.0), 0.0).max(axis=1)


def about_to_reach(x0, means: np.ndarray, safety_distance: float, dt: float) -> np.ndarray:
    """Unit directions (K, 2) from the robot's position toward where each person is predicted
    next, of the people (``means`` (H, T, 2) [m]) about to be within D_s of where it stands."""
    ahead = _ahead(means, dt)
    p0 = np.asarray(x0, dtype=float)[:2]
    if not len(ahead):
        return np.zeros((0, 2))
    near = closest(ahead, p0) < float(safety_distance) + MARGIN
    return _units(ahead[near, 0] - p0)


def yielding_directions(toward: np.ndarray) -> np.ndarray:
    """Unit directions (D, 2) that close in on none of the people at the unit directions
    ``toward`` (K, 2): the edges of the cone they leave open (square to one of them, away
    from the rest), away from them all and the cone's axis (where these are in it); none when
    they surround the robot (only stopping yields)."""
    toward = np.asarray(toward, dtype=float).reshape(-1, 2)
    if not len(toward):
        return np.zeros((0, 2))
    edges = np.concatenate([toward @ np.array([[0.0, -1.0], [1.0, 0.0]]),
                            toward @ np.array([[0.0, 1.0], [-1.0, 0.0]])])
    edges = edges[(edges @ toward.T <= 1e-9).all(axis=1)]
    if not len(edges):
        return edges
    out = [edges]
    for middle in (-toward.sum(axis=0), edges.sum(axis=0)):  # away from all, the cone's axis
        norm = float(np.hypot(*middle))
        if norm > 1e-9 and (toward @ (middle / norm) <= 1e-9).all():
            out.append(middle[None] / norm)
    return np.concatenate(out)
