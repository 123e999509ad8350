"""The QP's fixed layout: decision vector, rows, the CSC pattern of A and P, index maps.

Decision vector, in this order: z = [x^1..x^T, u^0..u^(T-1), zeta^1..zeta^T, w], the states
centred on x^0 (z holds x^j - x^0), zeta = Omega delta and w = ANCHOR (the anchor row).

Rows, T per slot, in this order: dyn (nx), inp (nu), slk (1), vel (2, double integrator only),
bnd (K), obs (max_obstacles), hum (max_humans), nbr (max_neighbors), then the anchor row. An
unused row keeps its explicit zero entries and gets infinite bounds, so the pattern never
changes and every SQP iteration writes A's values straight into its CSC data array.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from agents.mpc.constants import ANCHOR, CHANCE_PRICE_CAP, SLACK_QUADRATIC
from hmpcc.model.dynamics import condensed


@dataclass(frozen=True, slots=True)
class QpLayout:
    """Sizes, columns, row blocks and where each entry sits in A's CSC data array.

    ix (T, nx), iu (T, nu), idl (T,): columns of x^j - x^0, u^k and zeta^j. Row blocks (T, w):
    dyn, inp, slk, vel (None without velocity state), bnd, obs, hum, nbr. pos_*: positions
    in A's data array of the entries of a block (pos_hum3 (T, H, 3): x, y and zeta's entry).
    shift_perm (m,): row of the last solve each row's dual warm start comes from.
    """

    n: int
    m: int
    ix: np.ndarray
    iu: np.ndarray
    idl: np.ndarray
    dyn: np.ndarray
    inp: np.ndarray
    slk: np.ndarray
    vel: np.ndarray | None
    bnd: np.ndarray
    obs: np.ndarray
    hum: np.ndarray
    nbr: np.ndarray
    anchor: int
    hard_rows: np.ndarray  # rows an accepted iterate must meet (bnd, obs, nbr, vel)
    a_ind: np.ndarray
    a_ptr: np.ndarray
    pos_dyn_i: np.ndarray
    pos_dyn_a: np.ndarray
    pos_dyn_b: np.ndarray
    pos_inp: np.ndarray
    pos_slk: np.ndarray
    pos_vel: np.ndarray | None
    pos_bnd: np.ndarray
    pos_obs: np.ndarray
    pos_hum: np.ndarray
    pos_hum_d: np.ndarray
    pos_hum3: np.ndarray
    pos_nbr: np.ndarray
    pos_anchor: np.ndarray
    p_ind: np.ndarray
    p_ptr: np.ndarray
    shift_perm: np.ndarray

    @property
    def n_obs(self) -> int:
        """Number of obstacle half-plane rows per horizon step."""
        return self.obs.shape[1]

    @property
    def n_hum(self) -> int:
        """Number of human chance-constraint rows per horizon step."""
        return self.hum.shape[1]

    @property
    def n_nbr(self) -> int:
        """Number of neighbour (robot-robot) rows per horizon step."""
        return self.nbr.shape[1]

    @property
    def nnz(self) -> int:
        """Number of stored nonzeros of the constraint matrix A."""
        return len(self.a_ind)

    def a_matrix(self, data: np.ndarray) -> sp.csc_matrix:
        """A (m, n) with the values ``data`` in the fixed pattern."""
        return sp.csc_matrix((data, self.a_ind, self.a_ptr), shape=(self.m, self.n))


class _Builder:
    """Row blocks and (row, column) entries, numbered in the order they are added."""

    def __init__(self, t: int):
        self.t, self.m, self.blocks = t, 0, {}
        self.ent_r: list[np.ndarray] = []
        self.ent_c: list[np.ndarray] = []
        self.count = 0

    def rows(self, name: str, width: int) -> np.ndarray:
        r = self.m + np.arange(self.t * width).reshape(self.t, width)
        self.m += self.t * width
        self.blocks[name] = r
        return r

    def entries(self, r, c) -> np.ndarray:
        r, c = np.broadcast_arrays(r, c)
        ids = self.count + np.arange(r.size).reshape(r.shape)
        self.count += r.size
        self.ent_r.append(r.ravel())
        self.ent_c.append(c.ravel())
        return ids


def build_layout(
    t: int, nx: int, nu: int, n_bnd: int, n_obs: int, n_hum: int, n_nbr: int, has_vel: bool
) -> QpLayout:
    """The layout of a horizon t, nx states, nu inputs and the reserved rows per step."""
    n_x, n_u = t * nx, t * nu
    n = n_x + n_u + t + 1
    ix = np.arange(n_x).reshape(t, nx)  # column of component i of x^j at [j - 1, i]
    iu = n_x + np.arange(n_u).reshape(t, nu)  # column of component i of u^k at [k, i]
    idl = n_x + n_u + np.arange(t)  # column of zeta^j at [j - 1]
    b = _Builder(t)
    r_dyn = b.rows("dyn", nx)  # x~^(k+1) - A_k x~^k - B_k u^k = c_k + (A_k - I) x^0
    e = {"dyn_i": b.entries(r_dyn, ix)}
    e["dyn_a"] = b.entries(r_dyn[1:, :, None], ix[:-1, None, :])
    e["dyn_b"] = b.entries(r_dyn[:, :, None], iu[:, None, :])
    e["inp"] = b.entries(b.rows("inp", nu), iu)  # u_min <= u^k <= u_max
    e["slk"] = b.entries(b.rows("slk", 1), idl[:, None])  # delta^j >= 0
    if has_vel:
        e["vel"] = b.entries(b.rows("vel", 2), ix[:, 2:4])  # |v^j| <= v_max
    for name, width in (("bnd", n_bnd), ("obs", n_obs), ("hum", n_hum)):
        e[name] = b.entries(b.rows(name, width)[:, :, None], ix[:, None, 0:2])
    e["hum_d"] = b.entries(b.blocks["hum"], idl[:, None])
    e["nbr"] = b.entries(b.rows("nbr", n_nbr)[:, :, None], ix[:, None, 0:2])
    # The anchor row w = ANCHOR, decoupled from the rest: it keeps OSQP's primal residual
    # normalization max(|Az|, |z|) >= ANCHOR (docs/mpc-notes.md).
    r_anc = b.m
    b.m += 1
    e["anc"] = b.entries(np.array([r_anc]), np.array([n - 1]))
    m, blocks = b.m, b.blocks
    hard = [blocks[k].ravel() for k in ("bnd", "obs", "nbr", "vel") if k in blocks]

    r_all, c_all = np.concatenate(b.ent_r), np.concatenate(b.ent_c)
    nnz = b.count
    probe = sp.csc_matrix((np.arange(1, nnz + 1, dtype=float), (r_all, c_all)), shape=(m, n))
    probe.sort_indices()
    if probe.nnz != nnz:
        raise RuntimeError("duplicate entries in the QP pattern")  # a bug, not bad input
    pos = np.empty(nnz, dtype=np.int64)
    pos[probe.data.astype(np.int64) - 1] = np.arange(nnz)

    # Dual warm start: row (step k, slot s) starts from row (k + 1, s) of the last solve,
    # except delta >= 0, whose multiplier is mostly its own weight (which does not shift).
    perm = np.arange(m)
    for name, r in blocks.items():
        if r.size and name != "slk":
            perm[r[:-1]] = r[1:]
    p = {k: pos[v] for k, v in e.items()}
    return QpLayout(
        n=n, m=m, ix=ix, iu=iu, idl=idl,
        dyn=blocks["dyn"], inp=blocks["inp"], slk=blocks["slk"], vel=blocks.get("vel"),
        bnd=blocks["bnd"], obs=blocks["obs"], hum=blocks["hum"], nbr=blocks["nbr"],
        anchor=r_anc, hard_rows=np.concatenate(hard),
        a_ind=probe.indices.copy(), a_ptr=probe.indptr.copy(),
        pos_dyn_i=p["dyn_i"], pos_dyn_a=p["dyn_a"], pos_dyn_b=p["dyn_b"], pos_inp=p["inp"],
        pos_slk=p["slk"], pos_vel=p.get("vel"), pos_bnd=p["bnd"], pos_obs=p["obs"],
        pos_hum=p["hum"], pos_hum_d=p["hum_d"],
        pos_hum3=np.concatenate([p["hum"], p["hum_d"][..., None]], axis=2),
        pos_nbr=p["nbr"], pos_anchor=p["anc"],
        p_ind=np.arange(n, dtype=np.int32), p_ptr=np.arange(n + 1, dtype=np.int32),
        shift_perm=perm,
    )  # fmt: skip


@dataclass(frozen=True, slots=True)
class LinearModel:
    """The fixed linearization of a linear model: a (T, nx, nx), b (T, nx, nu) and the
    input-to-state map g (T, nx, T, nu) (see ``hmpcc.model.dynamics.condensed``)."""

    a: np.ndarray
    b: np.ndarray
    g: np.ndarray


@dataclass(frozen=True, slots=True)
class QpValues:
    """The constant numbers of the QP.

    a_template: A's data with the constant entries (and a linear model's); every SQP iteration
    starts from it. a_setup: what OSQP's equilibration is computed from, once (rows of
    representative size). l0, u0 (m,): bounds of the constant rows, infinite elsewhere.
    slack_w (T,): w_j; zeta: delta per unit of the QP's slack variable; w_cap (T, 1)
    [m per d_M^2]: the capped price's floor of the slack's coefficient in a chance row.
    linear: the fixed linearization, for a linear model.
    """

    a_template: np.ndarray
    a_setup: np.ndarray
    l0: np.ndarray
    u0: np.ndarray
    slack_w: np.ndarray
    zeta: float
    w_cap: np.ndarray
    linear: LinearModel | None


def qp_values(layout: QpLayout, model, config) -> QpValues:
    """The constant values of A and the bounds for a `RobotModel` and a ``ControllerConfig``."""
    L, t, nx, nu = layout, model.horizon, model.nx, model.nu
    dyn, dt = model.dynamics, model.dt
    slack_w = config.slack_weight * (1.0 - np.arange(t) / t)  # w_j, j = 1..T
    zeta = 1.0 / config.slack_weight
    a = np.zeros(L.nnz)
    a[L.pos_dyn_i] = 1.0
    a[L.pos_inp] = 1.0
    a[L.pos_slk] = zeta  # the row reads delta >= 0 (O(1) values, for eps_rel)
    a[L.pos_anchor] = 1.0
    if L.pos_vel is not None:
        a[L.pos_vel] = 1.0
    a[L.pos_bnd] = np.broadcast_to(model.boundary_normals, (t, len(model.boundary_normals), 2))
    linear = None
    if model.linear:
        a_lin, b_lin, _ = dyn.linearize(np.zeros((t, nx)), np.zeros((t, nu)), dt)
        a[L.pos_dyn_a] = -a_lin[1:]
        a[L.pos_dyn_b] = -b_lin
        linear = LinearModel(a_lin, b_lin, condensed(a_lin, b_lin, np.zeros((t, nx)))[0])
    setup = a.copy()
    u_typ = np.broadcast_to(0.5 * (model.u_max + np.maximum(model.u_max, 0.0)), (t, nu))
    a_typ, b_typ, _ = dyn.linearize(np.zeros((t, nx)), u_typ, dt)
    setup[L.pos_dyn_a] = -a_typ[1:]
    setup[L.pos_dyn_b] = -b_typ
    unit = np.sqrt(0.5)
    setup[L.pos_obs] = setup[L.pos_hum] = setup[L.pos_nbr] = unit
    setup[L.pos_hum_d] = 0.1 * zeta  # ~ 1 / |grad d_M^2| per unit of zeta

    l0, u0 = np.full(L.m, -np.inf), np.full(L.m, np.inf)
    l0[L.inp] = model.u_min
    u0[L.inp] = model.u_max
    l0[L.slk] = 0.0
    l0[L.dyn] = u0[L.dyn] = 0.0
    l0[L.anchor] = u0[L.anchor] = ANCHOR
    w_cap = (slack_w / CHANCE_PRICE_CAP)[:, None]
    return QpValues(a, setup, l0, u0, slack_w, zeta, w_cap, linear)


def p_diagonal(layout: QpLayout, scale: float, input_weight: float, zeta: float) -> np.ndarray:
    """Diagonal of P (OSQP minimizes 1/2 z'Pz + q'z) for a coverage scale s."""
    d = np.zeros(layout.n)
    d[layout.ix[:, 0:2]] = 2.0 * scale
    d[layout.iu] = 2.0 * input_weight
    d[layout.idl] = 2.0 * SLACK_QUADRATIC * zeta**2
    return d
