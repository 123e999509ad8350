"""The walkers' paths of the safety score: exactly the step-by-step billiard of the first
implementation (kept here as the reference), whatever the shortcuts of `safety.walker_paths`."""

from __future__ import annotations

import numpy as np
import pytest

from agents.mpc import safety
from hmpcc.model.geometry import convex_halfplanes

BOX = convex_halfplanes([[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]])
WALLS = (
    np.array([[-1.65, -5.0], [-1.35, -5.0], [-1.35, 1.0], [-1.65, 1.0]]),
    np.array([[1.35, -1.0], [1.65, -1.0], [1.65, 5.0], [1.35, 5.0]]),
    np.array([[2.5, 2.5], [3.5, 2.5], [3.0, 3.4]]),
)


def _reference(starts, velocities, steps, dt, halfplanes, pieces, radius=safety.WALKER_RADIUS):
    """Every walker stepped and reflected, wall set by wall set, at every step."""
    p = np.array(starts, dtype=float).reshape(-1, 2)
    v = np.array(velocities, dtype=float).reshape(-1, 2)
    walls = [] if halfplanes is None else [safety._inward(*halfplanes, radius)]
    walls += [safety._outward(piece, radius) for piece in pieces]
    if not walls:  # no wall: the closed form
        return p[:, None, :] + v[:, None, :] * dt * np.arange(1, steps + 1)[None, :, None]
    out = np.empty((len(p), steps, 2))
    for j in range(steps):
        p = p + v * dt
        for n, off, inside_is_free in walls:
            s = p @ n.T - off
            hit = (s > 0.0).any(axis=1) if inside_is_free else (s < 0.0).all(axis=1)
            for i in np.flatnonzero(hit).tolist():
                e = int(np.argmax(s[i]))
                depth = s[i, e] if inside_is_free else -s[i, e]
                sign = -1.0 if inside_is_free else 1.0
                p[i] += sign * 2.0 * depth * n[e]
                v[i] -= 2.0 * float(n[e] @ v[i]) * n[e]
        out[:, j] = p
    return out


@pytest.mark.parametrize("walkers", [1, 2, 3, 12, 40])
@pytest.mark.parametrize("pieces", [(), WALLS[:1], WALLS])
def test_walker_paths_are_the_step_by_step_billiard_bit_for_bit(walkers, pieces):
    rng = np.random.default_rng(walkers + 7 * len(pieces))
    for trial in range(30):
        starts = rng.uniform(-4.7, 4.7, size=(walkers, 2))
        speed = rng.uniform(0.0, 2.5 if trial % 3 else 8.0)  # fast ones hit several walls
        heading = rng.uniform(-np.pi, np.pi, size=walkers)
        vel = speed * np.column_stack([np.cos(heading), np.sin(heading)])
        for halfplanes in (BOX, None):
            want = _reference(starts, vel, 25, 0.1, halfplanes, pieces)
            got = safety.walker_paths(starts, vel, 25, 0.1, halfplanes, pieces)
            assert np.array_equal(got, want)
            walls = safety.walls_of(halfplanes, pieces)
            assert np.array_equal(safety.walker_paths(starts, vel, 25, 0.1, walls=walls), want)


def test_a_walker_into_a_corner_comes_back_out():
    start, vel = np.array([[4.0, 4.0]]), np.array([[1.0, 1.0]])
    path = safety.walker_paths(start, vel, 20, 0.1, BOX)
    assert path[:, :, 0].max() <= 5.0 - safety.WALKER_RADIUS + 1e-12
    wall = 5.0 - safety.WALKER_RADIUS  # 0.75 m to it, then 1.25 m back: 2 m in 2 s
    assert np.allclose(path[0, -1], [2 * wall - 6.0, 2 * wall - 6.0], atol=1e-9)
