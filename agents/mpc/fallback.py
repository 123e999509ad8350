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
    """(N,) bool: which of N rollouts (N, T'+1, nx) from the same x^0 meet the hard constraints
    at steps 1..T' to FEASIBILITY_TOL: boundary, speed, obstacles (``edges``, an `EdgeTable` or
    None) and circles at D_s, the buffered Voronoi cell of the neighbours.

    A row that stopping itself breaks (the robot already a few millimetres past the shrunk
    boundary, as the solver's tolerance leaves it, or a double integrator that cannot brake in
    time) is relaxed to the worst value the stopped rollout takes, as the QP relaxes it
    (`agents.mpc.relax`): otherwise no manoeuvre at all, stopping included, would pass, and a
    robot pinned there could not be moved out of a walker's way."""
    tol = FEASIBILITY_TOL
    states = np.asarray(states, dtype=float)
    n, t1 = states.shape[:2]
    p = states[:, 1:, :2]  # (N, T', 2)
    ok = np.isfinite(states).all(axis=(1, 2))
    x0 = states[0, 0]
    stop = model.stopped_rollout(x0)[0] if np.isfinite(x0).all() else x0[None]
    sp = stop[:, :2]  # (T+1, 2) the stopped rollout's positions, x^0 included
    bn, boff = model.boundary_normals, model.boundary_offsets
    b_allow = np.maximum(np.max(sp @ bn.T - boff, axis=0), 0.0)
    ok &= ~np.any(p @ bn.T > boff + b_allow + tol, axis=(1, 2))
    if model.has_velocity:
        v_allow = np.maximum(np.max(np.abs(stop[:, 2:4]), axis=0), model.v_max)
        ok &= ~np.any(np.abs(states[:, 1:, 2:4]) > v_allow + tol, axis=(1, 2))
    flat = p.reshape(-1, 2)
    d_s = cfg.safety_distance
    if edges is not None:
        dist = support(flat[:, 0], flat[:, 1], edges)[3].reshape(n, t1 - 1, -1)
        need = np.minimum(d_s, support(sp[:, 0], sp[:, 1], edges)[3].min(axis=0))
        ok &= ~np.any(dist < need - tol, axis=(1, 2))
    if len(circles):
        def gaps(q):
            d = np.hypot(q[:, None, 0] - circles[:, 0], q[:, None, 1] - circles[:, 1])
            return d - circles[:, 2]
        need = np.minimum(d_s, gaps(sp).min(axis=0))
        ok &= ~np.any(gaps(flat).reshape(n, t1 - 1, -1) < need - tol, axis=(1, 2))
    if cfg.robot_avoidance == "bvc" and len(neighbors):
        p0 = x0[:2]
        d = neighbors - p0
        dist = np.hypot(d[:, 0], d[:, 1])
        keep = dist > DIRECTION_EPS
        nn = d[keep] / dist[keep, None]
        off = 0.5 * dist[keep] - model.radius
        allow = np.maximum(off, np.max((sp - p0) @ nn.T, axis=0))
        ok &= ~np.any((p - p0) @ nn.T > allow + tol, axis=(1, 2))
    return ok
