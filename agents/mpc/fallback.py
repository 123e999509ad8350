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
    tol = FEASIBILITY_TOL
    p = states[1:, :2]
    if not np.all(np.isfinite(states)):
        return False
    if np.any(p @ model.boundary_normals.T > model.boundary_offsets + tol):
        return False
    if model.has_velocity and np.any(np.abs(states[1:, 2:4]) > model.v_max + tol):
        return False
    if pieces and np.any(
        support(p[:, 0], p[:, 1], edge_table(pieces))[3] < cfg.safety_distance - tol
    ):
        return False
    if len(circles):
        dc = np.hypot(p[:, None, 0] - circles[:, 0], p[:, None, 1] - circles[:, 1])
        if np.any(dc - circles[:, 2] < cfg.safety_distance - tol):
            return False
    if cfg.robot_avoidance == "bvc" and len(neighbors):
        p0 = states[0, :2]
        d = neighbors - p0
        dist = np.hypot(d[:, 0], d[:, 1])
        ok = dist > DIRECTION_EPS
        n = d[ok] / dist[ok, None]
        if np.any((p - p0) @ n.T > 0.5 * dist[ok] - model.radius + tol):
            return False
    return True
