"""The fallback when no QP gives a plan: never NaN, never an exception.

The previous plan shifted by one step if its rollout from x^0 still meets the hard
constraints (to FEASIBILITY_TOL), else the stopped input.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from agents.mpc.constants import DIRECTION_EPS, FEASIBILITY_TOL
from agents.mpc.obstacles import edge_table, near_distances
from agents.mpc.plan import PreviousPlan

log = logging.getLogger("hmpcc.mpc")


def fallback(model, cfg, shift_perm, prev: PreviousPlan | None, prob, status: str):
    """The fallback's inputs (T, nu), their rollout (T+1, nx), which one it is, and what the
    next solve keeps (`PreviousPlan` or None)."""
    x0, pieces, circles, neighbors = prob.x0, prob.pieces, prob.circles, prob.neighbors
    finite = bool(np.all(np.isfinite(x0)))
    x_safe = x0 if finite else np.nan_to_num(x0, nan=0.0, posinf=0.0, neginf=0.0)
    plan_u = None
    data_ok = finite and all(np.all(np.isfinite(d)) for d in (circles, neighbors, *pieces))
    if prev is not None and data_ok:
        u = model.shifted(prev.u, prev.states)
        states = model.dynamics.rollout(x0, u, model.dt)
        if hard_constraints_ok(model, cfg, states, pieces, circles, neighbors):
            plan_u, plan_x, kind = u, states, "shifted previous plan"
    if plan_u is None:
        plan_x, plan_u = model.stopped_rollout(x_safe)
        kind = "stopped input"
        keep = None
    else:
        zeta = np.concatenate([prev.zeta[1:], prev.zeta[-1:]])
        keep = PreviousPlan(plan_u, plan_x, zeta, prev.y[shift_perm])
    log.warning("MPC fallback to the %s (%s)", kind, status)
    return plan_u, plan_x, kind, keep


def hard_constraints_ok(model, cfg, states, pieces, circles, neighbors) -> bool:
    """True if a rollout (T+1, nx) meets the hard constraints at steps 1..T (tolerance)."""
    edges = edge_table(pieces) if pieces else None
    return bool(hard_constraints_ok_batch(model, cfg, states[None], edges, circles, neighbors)[0])


@dataclass(frozen=True, slots=True)
class StopAllowance:
    """The hard rows as the escapes' and fallbacks' check applies them from one x^0: each row
    relaxed to what the stopped rollout keeps where stopping itself breaks it (`stop_allowance`).

    boundary (B,) [m]: the bound on n' p; speed (2,) [m/s] or None; pieces (P,) / circles (C,)
    [m]: the distance asked of each, at most D_s; cell: (normals (K, 2), bounds (K,) [m]) of the
    neighbours' buffered cell on (p - p_0), or None.
    """

    boundary: np.ndarray
    speed: np.ndarray | None
    pieces: np.ndarray | None
    circles: np.ndarray | None
    cell: tuple[np.ndarray, np.ndarray] | None


def _circle_gaps(points: np.ndarray, circles: np.ndarray) -> np.ndarray:
    """(M, C) [m] distances of points (M, 2) from the circles' rims."""
    d = np.hypot(points[:, None, 0] - circles[:, 0], points[:, None, 1] - circles[:, 1])
    return d - circles[:, 2]


def stop_allowance(model, cfg, x0, edges, circles, neighbors) -> StopAllowance:
    """The `StopAllowance` of x^0 (nx,). A row that stopping itself breaks (the robot already a
    few millimetres past the shrunk boundary, as the solver's tolerance leaves it, or a double
    integrator that cannot brake in time) is relaxed to the worst value the stopped rollout
    takes, as the QP relaxes it (`agents.mpc.relax`): otherwise no manoeuvre at all, stopping
    included, would pass, and a robot pinned there could not be moved out of a walker's way."""
    x0 = np.asarray(x0, dtype=float)
    stop = model.stopped_rollout(x0)[0] if np.isfinite(x0).all() else x0[None]
    sp = stop[:, :2]  # (T+1, 2) the stopped rollout's positions, x^0 included
    bn, boff = model.boundary_normals, model.boundary_offsets
    boundary = boff + np.maximum(np.max(sp @ bn.T - boff, axis=0), 0.0)
    speed = None
    if model.has_velocity:
        speed = np.maximum(np.max(np.abs(stop[:, 2:4]), axis=0), model.v_max)
    d_s = cfg.safety_distance
    pieces = None
    if edges is not None:  # the points farther than D_s from every piece change nothing
        pieces = np.minimum(d_s, near_distances(sp, edges, d_s)[1].min(axis=0, initial=np.inf))
    circ = np.minimum(d_s, _circle_gaps(sp, circles).min(axis=0)) if len(circles) else None
    cell = None
    if cfg.robot_avoidance == "bvc" and len(neighbors):
        d = neighbors - x0[:2]
        dist = np.hypot(d[:, 0], d[:, 1])
        keep = dist > DIRECTION_EPS
        nn = d[keep] / dist[keep, None]
        cell = nn, np.maximum(0.5 * dist[keep] - model.radius, np.max((sp - x0[:2]) @ nn.T, axis=0))
    return StopAllowance(boundary, speed, pieces, circ, cell)


def hard_constraints_ok_batch(model, cfg, states, edges, circles, neighbors,
                              allow: StopAllowance | None = None) -> np.ndarray:
    """(N,) bool: which of N rollouts (N, T'+1, nx) from the same x^0 meet the hard constraints
    at steps 1..T' to FEASIBILITY_TOL: boundary, speed, obstacles (``edges``, an `EdgeTable` or
    None) and circles at D_s, the buffered Voronoi cell of the neighbours; each relaxed where
    stopping breaks it (``allow``: `stop_allowance` of x^0, computed here if None)."""
    tol = FEASIBILITY_TOL
    states = np.asarray(states, dtype=float)
    n, t1 = states.shape[:2]
    if allow is None:
        allow = stop_allowance(model, cfg, states[0, 0], edges, circles, neighbors)
    p = states[:, 1:, :2]  # (N, T', 2)
    ok = np.isfinite(states).all(axis=(1, 2))
    ok &= ~np.any(p @ model.boundary_normals.T > allow.boundary + tol, axis=(1, 2))
    if allow.speed is not None:
        ok &= ~np.any(np.abs(states[:, 1:, 2:4]) > allow.speed + tol, axis=(1, 2))
    flat = p.reshape(-1, 2)
    if allow.pieces is not None:  # only points near some piece can come too near it
        near, dist = near_distances(flat, edges, allow.pieces.max())
        close = np.zeros(len(flat), dtype=bool)
        close[near] = np.any(dist < allow.pieces - tol, axis=1)
        ok &= ~close.reshape(n, t1 - 1).any(axis=1)
    if allow.circles is not None:
        gap = _circle_gaps(flat, circles).reshape(n, t1 - 1, -1)
        ok &= ~np.any(gap < allow.circles - tol, axis=(1, 2))
    if allow.cell is not None:
        nn, bound = allow.cell
        ok &= ~np.any((p - states[0, 0, :2]) @ nn.T > bound + tol, axis=(1, 2))
    return ok
