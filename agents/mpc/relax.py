"""Feasibility relaxation: rows no input sequence can meet are relaxed to what can be met.

- Hard rows (boundary, neighbour, velocity) that the stopped trajectory (the stopped input
  rolled through the linearized model from x^0) violates at step j are relaxed to that
  trajectory's value at j; every row that stopping meets is kept exactly.
- An obstacle row is relaxed only where the true stopped trajectory is closer than
  D_s + margin: it becomes the stopped point's own supporting half-plane, asking for
  OBSTACLE_BACKOFF beyond what stopping keeps where the inputs can reach that.
- A chance row the inputs cannot reach is relaxed to what the iterate keeps, at most
  REACH_MARGIN short of the best reach: the plan may not come closer to that human, and is
  not pushed away either (asking for the best reach flew robots from every unreachable ellipse
  at once into the boundary; docs/mpc-notes.md, "Safety in crowds").

The best reach of a row g' p~^j is computed in closed form from the linear model
p~^j = free_j + G_j u and the input box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.mpc.constants import OBSTACLE_BACKOFF, REACH_MARGIN


def free_response(a_k, e_k) -> np.ndarray:
    """(T, nx) free response of x^(j+1) = A_j x^j + e_j from x^0 = 0.

    The same operations as the free part of ``hmpcc.model.dynamics.condensed``, without its
    input-to-state map (calling ``condensed`` with no inputs costs ~2.5x this loop, once per
    SQP iteration): the one implementation to move there (as ``condensed``'s free part).
    """
    free = np.empty(e_k.shape)
    free[0] = e_k[0]
    for j in range(1, len(e_k)):
        free[j] = a_k[j] @ free[j - 1] + e_k[j]
    return free


def best_reach(gx, gy, free, g_map, u_min, u_max) -> np.ndarray:
    """(T, K) the largest g' p~^j of rows (T, K) (gx, gy) that inputs within [u_min, u_max]
    can reach in the linear model p~^j = free_j + G_j u (free (T, nx), g_map (T, nx, T, nu))."""
    cu = gx[:, :, None, None] * g_map[:, None, 0] + gy[:, :, None, None] * g_map[:, None, 1]
    best = gx * free[:, None, 0] + gy * free[:, None, 1]
    best += np.sum(np.maximum(cu * u_min, cu * u_max), axis=(2, 3))
    return best


def hard_row_bounds(model, layout, x0, stop, lo, hi, bnd_offsets, neighbors) -> None:
    """Set the upper (and velocity lower) bounds of the boundary, neighbour and velocity rows,
    relaxed to the stopped trajectory ``stop`` (T, nx) (centred) where it violates them.

    bnd_offsets (K,) [m] centred boundary offsets; neighbors: `NeighborRows` or None.
    """
    px, py = stop[:, 0:1], stop[:, 1:2]
    bn = model.boundary_normals
    hi[layout.bnd] = np.maximum(bnd_offsets, px * bn[:, 0] + py * bn[:, 1])
    if neighbors is not None:
        nn, off = neighbors.normals, neighbors.offsets
        hi[layout.nbr] = np.maximum(off, px * nn[:, 0] + py * nn[:, 1])
    if model.has_velocity:  # |v| <= v_max per axis, relaxed to what braking reaches
        v_stop = stop[:, 2:4]
        lo[layout.vel] = np.minimum(-model.v_max - x0[2:4], v_stop)
        hi[layout.vel] = np.maximum(model.v_max - x0[2:4], v_stop)


@dataclass(frozen=True, slots=True)
class ObstacleStop:
    """Obstacle rows (T, O') to relax (``relax``) and the stopped points' half-planes
    n_x, n_y, off that replace them."""

    relax: np.ndarray
    n_x: np.ndarray
    n_y: np.ndarray
    off: np.ndarray


def obstacle_stop(selection, xs, p0, at_p0, sel_p, min_distance: float) -> ObstacleStop | None:
    """The obstacle rows where the true stopped trajectory xs (T+1, nx) is closer than
    ``min_distance`` (D_s + margin) [m], or None.

    Only a truly violated distance counts; a linearized half-plane that stopping merely lies
    behind (the plan rounding a corner) stays exact. A relaxed row is the stopped point's own
    supporting half-plane, asking for no less distance than stopping keeps.
    """
    t = len(xs) - 1
    if (xs[1:, :2] == p0).all():  # stopping stays at p_0: its half-planes, T times
        snx, sny, soff = selection.halfplanes(p0[:1], p0[1:], p0, at_p0, sel_p)
        snx, sny, soff = (np.broadcast_to(v, (t, v.shape[1])) for v in (snx, sny, soff))
    else:
        snx, sny, soff = selection.halfplanes(xs[1:, 0], xs[1:, 1], p0)
    gap = snx * xs[1:, 0:1] + sny * xs[1:, 1:2] - soff  # (T, O') signed distance [m]
    relax = gap < min_distance
    return ObstacleStop(relax, snx, sny, soff) if relax.any() else None


def relaxed_obstacle_need(need, rows, nx_, ny_, stop, free, g_map, model):
    """The obstacle rows' lower bounds ``need`` (T, O') with the relaxed rows ``rows``
    (`ObstacleStop`) asking OBSTACLE_BACKOFF more than stopping keeps, where the inputs can
    reach it: asking for exactly what stopping keeps would let the solver's tolerance
    ratchet a robot pressed against a wall in, ~1 mm a step."""
    have = nx_ * stop[:, 0:1] + ny_ * stop[:, 1:2]
    best = best_reach(nx_, ny_, free, g_map, model.u_min, model.u_max)
    ask = np.maximum(have, np.minimum(have + OBSTACLE_BACKOFF, best - OBSTACLE_BACKOFF))
    return np.where(rows.relax, np.minimum(need, ask), need)


def reachable_chance_rhs(chance, x_bar, p0, free, g_of, model) -> np.ndarray:
    """The chance rows' right-hand sides (T, H); a row that no input sequence within the
    bounds can meet is relaxed to the iterate's value, or to REACH_MARGIN short of the best
    value the inputs reach (g_of(): the map G) if that is less; every reachable row is kept."""
    rhs = chance.rhs
    # The iterate itself is a trajectory of the linearized model within the bounds: a row it
    # meets is reachable, nothing to check. Only rows no input sequence meets are relaxed.
    here = chance.g_x * (x_bar[1:, 0:1] - p0[0]) + chance.g_y * (x_bar[1:, 1:2] - p0[1])
    if (chance.active & (here < rhs)).any():
        best = best_reach(chance.g_x, chance.g_y, free, g_of(), model.u_min, model.u_max)
        return np.where(best < rhs, np.minimum(best - REACH_MARGIN, here), rhs)
    return rhs
