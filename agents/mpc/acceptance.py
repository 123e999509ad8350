"""Which QP results become plans, and how their inputs are cleaned.

A converged iterate is used. An iterate of the first SQP iteration at the iteration limit is
used if its rollout meets the hard rows (boundary, obstacles, neighbours, velocity) to
HARD_ROW_TOL: it is then a feasible, if suboptimal, plan (the chance rows are soft; the slack
is raised to what they need). A later SQP iteration (a refinement) that stops short is not.
Inputs are clipped into their bounds and, for the double integrator, into the velocity limits
along the rollout, so that the plan meets them exactly, not only to the QP's tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.mpc.constants import ANCHOR, HARD_ROW_TOL
from agents.mpc.osqp_adapter import QpResult


@dataclass(frozen=True, slots=True)
class Iterate:
    """A usable QP result: inputs u (T, nu), their rollout states (T+1, nx), zeta (T,)."""

    u: np.ndarray
    states: np.ndarray
    zeta: np.ndarray


def take(model, layout, res: QpResult, it: int, qp, x0) -> Iterate | None:
    """SQP iteration ``it``'s QP result as an `Iterate`, or None if it is not usable.

    qp: the `Assembly` that was solved (A's data and the bounds).
    """
    if not res.usable:
        return None
    if it > 1 and not res.solved:  # a refinement cut short: keep the solved iterate
        return None
    u = clean_inputs(model, x0, res.x[layout.iu])
    states = model.dynamics.rollout(x0, u, model.dt)
    zeta = np.maximum(res.x[layout.idl], 0.0)
    if not res.solved:  # an unconverged iterate is used if it meets the hard rows
        ok, zeta = iterate_ok(layout, qp, x0, states, u, zeta)
        if not ok:
            return None
    return Iterate(u, states, zeta)


def iterate_ok(layout, qp, x0, states, u, zeta):
    """Check an unconverged plan (its rollout and inputs) against the QP's rows.

    It is usable if it meets the hard rows to ``HARD_ROW_TOL``: the chance rows are soft, so
    the slack is raised to what they need. Returns (usable, zeta (T,)).
    """
    t = len(u)
    z = np.concatenate([(states[1:] - x0).ravel(), u.ravel(), np.zeros(t), [ANCHOR]])
    r = layout.a_matrix(qp.a) @ z
    viol = np.maximum(qp.lo - r, r - qp.hi)
    if np.max(viol[layout.hard_rows], initial=0.0) > HARD_ROW_TOL:
        return False, zeta
    if layout.n_hum:
        coef = qp.a[layout.pos_hum_d]  # (T, H) zeta's coefficient in each chance row
        short = np.where(coef > 0.0, viol[layout.hum] / np.where(coef > 0, coef, 1.0), 0.0)
        zeta = np.maximum(zeta, np.max(short, axis=1, initial=0.0))
    return True, zeta


def clean_inputs(model, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Inputs (T, nu), or a batch (N, T, nu), clipped into the bounds and, for a model with a
    velocity, into the velocity limits along the rollout (the QP meets them only to its
    tolerance)."""
    u = np.minimum(np.maximum(u, model.u_min), model.u_max)
    if not model.has_velocity:
        return u
    if u.ndim == 3:  # the limits are met step by step, one sequence at a time
        return np.stack([clean_inputs(model, x0, one) for one in u]) if len(u) else u
    vmax, dt = model.v_max, model.dt
    v = x0[2:4] + dt * np.cumsum(u, axis=0)
    if np.all(np.abs(v) <= vmax):
        return u
    vx, vy = float(x0[2]), float(x0[3])
    lo0, lo1 = float(model.u_min[0]), float(model.u_min[1])
    hi0, hi1 = float(model.u_max[0]), float(model.u_max[1])
    for k in range(len(u)):  # sequential: each limit depends on the velocity reached
        for i, vel, lo_i, hi_i in ((0, vx, lo0, hi0), (1, vy, lo1, hi1)):
            low, high = max(lo_i, (-vmax - vel) / dt), min(hi_i, (vmax - vel) / dt)
            if low > high:  # beyond the limit already: brake as hard as allowed
                low = high = min(max(-vel / dt, lo_i), hi_i)
            u[k, i] = min(max(u[k, i], low), high)
        vx, vy = vx + u[k, 0] * dt, vy + u[k, 1] * dt
    return u
