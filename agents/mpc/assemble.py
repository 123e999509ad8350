"""One SQP iteration's QP: A's values and the bounds, linearized at the iterate x_bar, u_bar.

Dynamics, centred on x^0: x~^(k+1) - A_k x~^k - B_k u^k = c_k + (A_k - I) x^0 (fixed for a
linear model, relinearized for the unicycle, whose hard rows are then relaxed again to its
stopped trajectory); the obstacle rows at the iterate's supporting half-planes; the chance
rows at the iterate (`agents.mpc.humans`), relaxed where the inputs cannot reach them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agents.mpc.humans import ChanceRows, chance_rows
from agents.mpc.relax import (
    free_response,
    hard_row_bounds,
    reachable_chance_rhs,
    relaxed_obstacle_need,
)
from hmpcc.model.dynamics import condensed


@dataclass(frozen=True, slots=True)
class Assembly:
    """A's data (nnz,), the bounds l, u (m,) and the chance rows as linearized (or None)."""

    a: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    chance: ChanceRows | None


@dataclass(frozen=True, slots=True)
class _Linearization:
    """The model's free response (T, nx), the stopped trajectory (T, nx) (both centred) and
    g_of(): the input-to-state map (T, nx, T, nu), computed only where needed (~20 us)."""

    free: np.ndarray
    stop: np.ndarray
    g_of: object


def assemble(model, cfg, layout, values, ctx, x0, x_bar, u_bar) -> Assembly:
    """The QP of one SQP iteration, linearized at x_bar (T+1, nx), u_bar (T, nu)."""
    a, lo, hi = ctx.base_a.copy(), ctx.base_lo.copy(), ctx.base_hi.copy()
    lin = _dynamics_rows(model, layout, values, ctx, x0, x_bar, u_bar, a, lo, hi)
    if ctx.obstacles.count:
        _obstacle_rows(model, cfg, layout, ctx, x_bar, lin, a, lo)
    chance = None
    if ctx.humans is not None:
        chance = _chance_rows(model, layout, values, ctx, x_bar, lin, a, lo)
    return Assembly(a, lo, hi, chance)


def _dynamics_rows(model, layout, values, ctx, x0, x_bar, u_bar, a, lo, hi) -> _Linearization:
    """Write the dynamics' values (and, for the unicycle, the relaxed hard rows' bounds)."""
    if model.linear:
        g_lin = values.linear.g
        return _Linearization(ctx.free, ctx.stop, lambda: g_lin)
    a_k, b_k, c_k = model.dynamics.linearize(x_bar[:-1], u_bar, model.dt)
    a[layout.pos_dyn_a] = -a_k[1:]
    a[layout.pos_dyn_b] = -b_k
    e_k = c_k + a_k @ x0 - x0
    lo[layout.dyn] = hi[layout.dyn] = e_k
    free = free_response(a_k, e_k)
    condense = getattr(model.dynamics, "condensed", condensed)  # a closed form, if any

    def g_of():
        return condense(a_k, b_k, e_k)[0]

    u_stop = ctx.u_stop
    if u_stop is None:
        stop = free
    else:
        stop = free + g_of().reshape(model.horizon, model.nx, -1) @ u_stop
    hard_row_bounds(model, layout, x0, stop, lo, hi, ctx.bnd_offsets, ctx.neighbors)
    return _Linearization(free, stop, g_of)


def _obstacle_rows(model, cfg, layout, ctx, x_bar, lin: _Linearization, a, lo) -> None:
    """Write the obstacle rows: n' p~ >= off + D_s + margin - n' p_0 at the iterate's
    supporting half-planes (the stopped points' where relaxed)."""
    n_obs, p0, rows = ctx.obstacles.count, ctx.p0, ctx.obstacle_stop
    nx_, ny_, off = ctx.obstacles.halfplanes(x_bar[1:, 0], x_bar[1:, 1], p0)
    if rows is not None:
        nx_, ny_, off = (
            np.where(rows.relax, q, r)
            for q, r in ((rows.n_x, nx_), (rows.n_y, ny_), (rows.off, off))
        )
    vals = np.zeros((model.horizon, layout.n_obs, 2))
    vals[:, :n_obs, 0], vals[:, :n_obs, 1] = nx_, ny_
    a[layout.pos_obs] = vals
    need = off + (cfg.safety_distance + cfg.obstacle_margin) - nx_ * p0[0] - ny_ * p0[1]
    if rows is not None:
        need = relaxed_obstacle_need(need, rows, nx_, ny_, lin.stop, lin.free, lin.g_of(), model)
    lo[layout.obs[:, :n_obs]] = need


def _chance_rows(model, layout, values, ctx, x_bar, lin: _Linearization, a, lo) -> ChanceRows:
    """Write the chance rows linearized at the iterate; returns them (unrelaxed)."""
    ch = chance_rows(x_bar[1:, 0], x_bar[1:, 1], ctx.humans, ctx.p0)
    reach = reachable_chance_rhs(ch, x_bar, ctx.p0, lin.free, lin.g_of, model)
    h, active = ch.count, ch.active
    vals = np.zeros((model.horizon, layout.n_hum, 3))
    coef = values.zeta * np.maximum(ch.inv_gn, values.w_cap)  # zeta's coefficient (capped price)
    if active.all():  # (as mostly: the same values without the masks)
        vals[:, :h, 0], vals[:, :h, 1], vals[:, :h, 2] = ch.g_x, ch.g_y, coef
        lo[layout.hum[:, :h]] = reach
    else:
        vals[:, :h, 0] = np.where(active, ch.g_x, 0.0)
        vals[:, :h, 1] = np.where(active, ch.g_y, 0.0)
        vals[:, :h, 2] = np.where(active, coef, 0.0)
        lo[layout.hum[:, :h]] = np.where(active, reach, -np.inf)
    a[layout.pos_hum3] = vals
    return ch
