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


class Nearby:
    """The people about to be within D_s of a robot at x0 (2+,): their predicted means
    (H, T, 2) [m] over the first WINDOW and which come near where it stands, worked out once per
    step for every plan the stage scores."""

    __slots__ = ("ahead", "p0", "near", "standing", "_toward")

    def __init__(self, x0, means: np.ndarray, safety_distance: float, dt: float):
        self.ahead = _ahead(means, dt)
        self.p0 = np.asarray(x0, dtype=float)[:2]
        self.near = float(safety_distance) + MARGIN
        self.standing = closest(self.ahead, self.p0) < self.near  # (H',)
        self._toward = _units(self.ahead[:, 0] - self.p0)  # toward where each is next

    def closing(self, rollouts: np.ndarray) -> np.ndarray:
        """(N,) [m]: how far each plan's first step (rollouts (N, T+1, nx) from x0) moves the
        robot toward the people about to be within D_s of where it stands or of where the plan
        takes it, the most over them; 0 for a plan that closes in on nobody."""
        rollouts = np.asarray(rollouts, dtype=float)
        ahead = self.ahead
        if not len(ahead):
            return np.zeros(len(rollouts))
        plan = rollouts[:, 1:ahead.shape[1] + 1, :2]  # (N, K', 2)
        gap = np.hypot(plan[:, None, :, 0] - ahead[None, :, :plan.shape[1], 0],
                       plan[:, None, :, 1] - ahead[None, :, :plan.shape[1], 1]).min(axis=2)
        about = self.standing[None] | (gap < self.near)  # (N, H)
        moved = (rollouts[:, 1, :2] - self.p0) @ self._toward.T  # (N, H) [m]
        return np.where(about, np.maximum(moved, 0.0), 0.0).max(axis=1)

    def toward(self) -> np.ndarray:
        """Unit directions (K, 2) from the robot toward where each person about to be within
        D_s of where it stands is predicted next."""
        return self._toward[self.standing]


def closing_in(rollouts: np.ndarray, means: np.ndarray, safety_distance: float,
               dt: float) -> np.ndarray:
    """(N,) [m]: how far each plan's first step (rollouts (N, T+1, nx) from one x^0) moves the
    robot toward the people about to be within D_s (``means`` (H, T, 2) [m], the predicted
    means at j = 1..T; toward where each is predicted next), the most over them
    (`Nearby.closing`)."""
    rollouts = np.asarray(rollouts, dtype=float)
    return Nearby(rollouts[0, 0], means, safety_distance, dt).closing(rollouts)


def about_to_reach(x0, means: np.ndarray, safety_distance: float, dt: float) -> np.ndarray:
    """Unit directions (K, 2) from the robot's position toward where each person is predicted
    next, of the people (``means`` (H, T, 2) [m]) about to be within D_s of where it stands
    (`Nearby.toward`)."""
    return Nearby(x0, means, safety_distance, dt).toward()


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
