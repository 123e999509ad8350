"""The fallback when no QP gives a plan: never NaN, never an exception.

The previous plan shifted by one step if its rollout from x^0 still meets the hard
constraints (to FEASIBILITY_TOL), else the stopped input.
"""

from __future__ import annotations

import logging

import numpy as np

from agents.mpc.constants import DIRECTION_EPS, FEASIBILITY_TOL
from agents.mpc.obstacles import edge_table, support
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


def hard_constraints_ok_batch(model, cfg, states, edges, circles, neighbors) -> np.ndarray:
    """(N,) bool: which of N rollouts (N, T+1, nx) from the same x^0 meet the hard constraints
    at steps 1..T to FEASIBILITY_TOL: boundary, speed, obstacles (``edges``, an `EdgeTable` or
    None) and circles at D_s, the buffered Voronoi cell of the neighbours."""
    tol = FEASIBILITY_TOL
    states = np.asarray(states, dtype=float)
    n, t1 = states.shape[:2]
    p = states[:, 1:, :2]  # (N, T, 2)
    ok = np.isfinite(states).all(axis=(1, 2))
    ok &= ~np.any(p @ model.boundary_normals.T > model.boundary_offsets + tol, axis=(1, 2))
    if model.has_velocity:
        ok &= ~np.any(np.abs(states[:, 1:, 2:4]) > model.v_max + tol, axis=(1, 2))
    flat = p.reshape(-1, 2)
    if edges is not None:
        dist = support(flat[:, 0], flat[:, 1], edges)[3].reshape(n, t1 - 1, -1)
        ok &= ~np.any(dist < cfg.safety_distance - tol, axis=(1, 2))
    if len(circles):
        dc = np.hypot(flat[:, None, 0] - circles[:, 0], flat[:, None, 1] - circles[:, 1])
        gap = (dc - circles[:, 2]).reshape(n, t1 - 1, -1)
        ok &= ~np.any(gap < cfg.safety_distance - tol, axis=(1, 2))
    if cfg.robot_avoidance == "bvc" and len(neighbors):
        p0 = states[0, 0, :2]
        d = neighbors - p0
        dist = np.hypot(d[:, 0], d[:, 1])
        keep = dist > DIRECTION_EPS
        nn = d[keep] / dist[keep, None]
        ok &= ~np.any((p - p0) @ nn.T > 0.5 * dist[keep] - model.radius + tol, axis=(1, 2))
    return ok
