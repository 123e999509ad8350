"""HMPCC: one robot's human-aware coverage MPC, solved with OSQP by successive linearization.

The problem (DESIGN §4, the paper's eq. mpc_hr), for the steps j = 1..T of the horizon:

    min  sum_j s |p^j - C|^2 + r sum_k |u^k|^2 + sum_j w_j delta_j (+ delta_j^2, conditioning)
    s.t. x^(k+1) = A_k x^k + B_k u^k + c_k        (linearized at the previous iterate; x^0 fixed)
         u_min <= u^k <= u_max,  delta_j >= 0,  |v^j| <= v_max per axis (double integrator)
         a_i' p^j <= b_i - radius                (boundary half-planes, unit inward normals)
         n' (p^j - c) >= D_s + obstacle_margin   (supporting half-plane of each obstacle piece)
         n_l' p^j <= n_l' (p_0 + p_l) / 2 - radius   (buffered Voronoi cell, per neighbour l)
         d^2 + grad d_M^2' (p^j - p) + delta_j >= kappa_j   (each human's linearized chance row)

with s = 1 (``coverage_scale = "mass"``: M |p - C|^2 divided by the mass M, so a robot whose cell
holds little mass still moves) or s = M (``"none"``), r = ``input_weight``,
w_j = Omega (1 - (j - 1) / T) and kappa_j = -2 ln(sqrt(det(2 pi Sigma^j)) alpha / (pi D_s^2)).
Step j of the plan is paired with the human prediction j steps ahead (mu^j, Sigma^j).

Decisions of our own, beyond the paper:

- Coordinates are centred on the sensed state x^0 (the QP solves for x^j - x^0) and every
  inequality row is in metres (unit normals; the chance row divided by |grad d_M^2|), so OSQP's
  tolerances (1e-3) mean about a millimetre, inside ``obstacle_margin``. The slack variable is
  zeta = Omega delta, so that its cost gradient is O(1) like the rest of the objective (a
  gradient of 100 makes OSQP's cost scaling squash P, and ADMM then crawls).
- The chance row is linearized at the previous iterate p if p is outside the ellipse
  d_M^2 = kappa, else at p's radial projection onto it. d_M^2 is convex, so any linearization
  point gives a lower bound (a conservative row); inside, the projection is the least
  conservative choice and stays well conditioned when p nears the mean. Rows with
  kappa <= ``KAPPA_MIN`` are vacuous (infinite bounds).
- The price of violating a chance row is w_j |grad d_M^2| per metre in the paper's problem,
  ~900 at j = 1. It is capped at ``CHANCE_PRICE_CAP`` = 50 per metre (the slack's coefficient in
  the metric row is raised accordingly). The slack stays exactly 0 wherever the row's multiplier
  is below the cap, which covers every case where the row can be met (coverage gradients are
  2 |p - C| <~ 10); only conflicts (two humans closing in, a human pushing the robot against a
  wall or a neighbour) trade differently. Multipliers of ~900 made ADMM stall for thousands of
  iterations in exactly those situations, which is when a plan is needed most.
- A chance row that no input sequence within the bounds can meet (a human walking into the robot
  faster than it can leave; the step-1 position of a double integrator is not even steerable) is
  relaxed to ``REACH_MARGIN`` short of the best value the inputs can reach, computed in closed
  form from the linearized model. ``Plan.slack`` reports the shortfall on the unrelaxed rows.
- Feasibility of the hard rows: the boundary, neighbour and velocity rows that the *stopped*
  trajectory (the dynamics' stopped input rolled through the linearized model from x^0) violates
  at step j are relaxed to that trajectory's value at j; an obstacle row is relaxed only where
  the true stopped trajectory is closer than D_s + margin, and then becomes the stopped point's
  own supporting half-plane at the distance stopping keeps, plus ``OBSTACLE_BACKOFF`` (2 mm)
  where the inputs can reach that: asking for exactly what stopping keeps would let the QP's
  tolerance (~1 mm a solve) ratchet a robot that its centroid presses against a wall further
  in at every step. A robot pushed inside D_s, or closer to a neighbour than the buffer allows,
  must do no worse than stopping at every step (and its cost drives it out); a double
  integrator that cannot brake in time gets the best row it can reach. Every row that stopping
  meets is kept exactly.
- Every solve's status is checked. An iterate of the first SQP iteration at the iteration limit
  (OSQP's "maximum iterations reached" or "solved inaccurate") is used, and the SQP loop stops,
  if its rollout meets the hard rows to ``HARD_ROW_TOL``: it is then a feasible, if suboptimal,
  plan (the chance rows are soft; the slack is raised to what they need). If it does not, ADMM
  goes on from where it stopped for up to ``max_iter`` more iterations, once, and the result is
  checked again. A later SQP iteration (a refinement) that stops short keeps the last solved
  iterate. Otherwise, and for infeasible or non-finite results, the last solved SQP iterate is
  kept, and without one the fallback (``fallback=True``, never NaN) is the previous plan
  shifted by one step if its rollout from x^0 still meets the hard constraints (to
  ``FEASIBILITY_TOL``), else the stopped input.
- Inputs are clipped into their bounds and, for the double integrator, into the velocity limits
  along the rollout, so that the plan meets them exactly, not only to the QP's tolerance.

One ``osqp.OSQP`` per instance is set up once with a fixed sparsity pattern: rows are reserved
for ``max_obstacles`` pieces + circles (nearest first), ``max_humans`` and ``max_neighbors`` per
step; an unused row keeps its explicit zero entries and gets infinite bounds. Each SQP iteration
writes the values straight into A's CSC data array through precomputed index maps and updates
q, l, u and A's values (A only when it changed) through OSQP's compiled solver object (the
Python wrapper's bookkeeping cost ~0.1 ms per iteration); each solve is warm-started from the
previous plan shifted by one step (primal and dual). Speed, all without changing the problem:

- ``max_iter`` bounds the ADMM iterations of a whole solve, over all its SQP iterations (the
  first QP may use all of them; a refinement gets what is left, and none is started with fewer
  than ``MIN_QP_ITERATIONS``); only a first QP whose iterate fails the check above gets a
  second ``max_iter`` (rare: a fallback is worse than a slow step). The slow solves are
  conflicts (a human's chance row against a wall, a neighbour or another human: multipliers
  near ``CHANCE_PRICE_CAP``), which take ADMM ~300-1000 iterations whatever the settings (rho,
  sigma, alpha, the adaptation's interval and tolerance, scaling: all tried); with a limit per
  QP three of them made 3000.
- A fixed variable w = ``ANCHOR`` in a row of its own: OSQP's rho adaptation divides the primal
  residual by max(|Az|, |z|), which in centred coordinates is ~0 when the best plan is to stay
  put (a robot pressed against a wall by its centroid). rho then ran to its upper limit and
  ADMM to the iteration limit; the anchor keeps that norm >= ANCHOR (and adds only
  eps_rel ANCHOR = 0.1 mm to the primal tolerance).
- OSQP re-equilibrates A at every update of its values but keeps its iterates scaled the old
  way: it is warm-started again from the last solution before every refinement. 4 Ruiz passes
  instead of 10 halve the update's cost (the iterations do not change). rho is carried over
  from one solve to the next: restarting it at 0.1 saves ~15 % of the iterations on average
  but costs the conflicts, which come in runs of steps, the rho they had adapted to.

The iteration counts are bounded and no setting depends on the wall clock, so results are
deterministic.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from hmpcc.contract.scenario import ControllerConfig
from hmpcc.model.dynamics import condensed

log = logging.getLogger("hmpcc.mpc")
_clock = time.perf_counter  # [s] the timer of Plan.timings (a benchmark may use CPU time)

FEASIBILITY_TOL = 1e-3  # [m] hard-constraint tolerance of the fallback check (solver tolerance)
HARD_ROW_TOL = 5e-3  # [m] an unconverged iterate must meet the hard rows to this (< margin)
KAPPA_MIN = 1e-3  # chance rows with kappa below this are vacuous (the ellipse is a point)
SLACK_QUADRATIC = 1.0  # weight of delta^2 (next to w_j <= Omega = 100), for conditioning
CHANCE_PRICE_CAP = 50.0  # [per m] largest price of a chance-row violation (see above)
REACH_MARGIN = 0.02  # [m] an unreachable chance row is relaxed to this short of the best reach
OBSTACLE_BACKOFF = 2e-3  # [m] a relaxed obstacle row asks this beyond stopping (> tolerance)
ESCAPE_SLACK = 1e-3  # a unicycle plan needing more slack than this tries the turning seeds
ESCAPE_SPEED = 0.5  # [m/s] speed of the turning seeds (clipped into the bounds)
ESCAPE_BUDGET = 300  # ADMM iterations per turning seed (1000: p99 23 ms; 300: 11 ms, no less safe)
PRUNE_PAD = 0.05  # [m] margin on the reach beyond which rows are left out
DIRECTION_EPS = 1e-9  # [m] below this length a direction is undefined
MIN_QP_ITERATIONS = 50  # a refinement QP is not started with fewer ADMM iterations left
ANCHOR = 0.1  # value of the fixed variable w of the anchor row w = ANCHOR (see _build_pattern)
OSQP_DEFAULTS = {
    "eps_abs": 1e-3,  # rows are in metres: ~1 mm, inside obstacle_margin
    "eps_rel": 1e-3,
    "check_dualgap": False,  # the classic residual criterion (fewer iterations here)
    "max_iter": 1000,  # per solve, all SQP iterations together (see solve)
    "polishing": False,
    "adaptive_rho": 1,  # iteration-based rho adaptation: nothing depends on the wall clock
    "adaptive_rho_interval": 25,
    "check_termination": 5,
    "scaling": 4,  # Ruiz passes, redone at every update of A: 10 double the update's cost
}

_SOLVED = int(osqp.SolverStatus.OSQP_SOLVED)
_AT_LIMIT = (  # statuses of a solve stopped by max_iter
    int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE),
    int(osqp.SolverStatus.OSQP_MAX_ITER_REACHED),
)
_USABLE = (_SOLVED, *_AT_LIMIT)  # statuses whose iterate may be checked and used


@dataclass(frozen=True, slots=True)
class Plan:
    """The result of one ``HmpccMpc.solve``.

    ok:             True when the plan comes from this solve's QP (converged, or an iterate at
                    the iteration limit that meets the hard rows: status "... (accepted)")
    u:              (T, nu) inputs u^0..u^(T-1), within the bounds, always finite
    states:         (T+1, nx) the inputs rolled through the true dynamics; states[0] = x^0
    iterations:     SQP iterations run
    qp_iterations:  OSQP iterations summed over the SQP iterations
    status:         OSQP status of the last QP (and, for a fallback, which one was used)
    fallback:       True when u is the shifted previous plan or the stopped input
    slack:          (T,) delta^1..delta^T [d_M^2] used by the chance rows (0 for a fallback)
    timings:        [ms] "setup" (per-solve geometry), "linearize" (rows, values, bounds),
                    "update" (osqp.update), "solve" (osqp.solve), "total"
    """

    ok: bool
    u: np.ndarray
    states: np.ndarray
    iterations: int
    qp_iterations: int
    status: str
    fallback: bool
    slack: np.ndarray
    timings: dict

    @property
    def positions(self) -> np.ndarray:
        """(T, 2) [m] planned positions p^1..p^T."""
        return self.states[1:, :2]


@dataclass(frozen=True, slots=True)
class _QpResult:
    """One OSQP solve: iterate x (n,), duals y (m,), ADMM iterations and status."""

    x: np.ndarray
    y: np.ndarray
    iter: int
    status: str
    status_val: int


def convex_halfplanes(polygon) -> tuple[np.ndarray, np.ndarray]:
    """Inward half-planes ``A p <= b`` of the convex hull of a polygon (V, 2) [m].

    Returns ``A (K, 2)`` with unit rows and ``b (K,)`` [m].

    >>> a, b = convex_halfplanes([[0, 0], [2, 0], [2, 1], [0, 1]])
    >>> bool(np.all(a @ [1.0, 0.5] <= b)), bool(np.all(a @ [3.0, 0.5] <= b))
    (True, False)
    """
    import shapely

    hull = shapely.convex_hull(shapely.Polygon(np.asarray(polygon, dtype=float)))
    v = np.asarray(shapely.get_coordinates(shapely.orient_polygons(hull)))[:-1]  # CCW
    e = np.roll(v, -1, axis=0) - v
    length = np.hypot(e[:, 0], e[:, 1])
    keep = length > DIRECTION_EPS
    n = np.stack([e[keep, 1], -e[keep, 0]], axis=1) / length[keep, None]  # outward normals
    return n, np.einsum("ij,ij->i", n, v[keep])


def chance_kappa(covs, alpha: float, safety_distance: float) -> np.ndarray:
    """kappa = -2 ln(sqrt(det(2 pi Sigma)) alpha / (pi D_s^2)) for covs (..., 2, 2) [m^2].

    >>> float(chance_kappa(0.2 * np.eye(2), 0.1, 0.5)).__round__(4)
    3.6652
    """
    covs = np.asarray(covs, dtype=float)
    det = covs[..., 0, 0] * covs[..., 1, 1] - covs[..., 0, 1] * covs[..., 1, 0]
    return -np.log((2.0 * np.pi) ** 2 * det) - 2.0 * np.log(alpha / (np.pi * safety_distance**2))


def _edges(pieces: tuple[np.ndarray, ...]) -> tuple[np.ndarray, int, int]:
    """Edge table of convex pieces, each padded to V_max vertices by repeating its last one.

    Returns ``(table (10, P V_max), P, V_max)``; the rows are: edge start ax, ay; edge vector
    bx, by; 1/|b|^2 and 1/|b| (0 on the padding's zero-length edges); the outward unit normal
    nx, ny; its offset n'a; a mask (+inf on padding edges, which are never "nearest" from
    inside).
    """
    n_p, vm = len(pieces), max(len(v) for v in pieces)
    v = np.empty((n_p, vm, 2))
    for k, piece in enumerate(pieces):
        v[k, : len(piece)] = piece
        v[k, len(piece) :] = piece[-1]
    nxt = np.concatenate([v[:, 1:], v[:, :1]], axis=1)
    area2 = np.sum(v[..., 0] * nxt[..., 1] - nxt[..., 0] * v[..., 1], axis=1)
    for k in np.flatnonzero(area2 < 0.0):  # clockwise: reverse to CCW (rare)
        m = len(pieces[k])
        v[k, :m] = pieces[k][::-1]
        v[k, m:] = pieces[k][0]
        nxt[k] = np.concatenate([v[k, 1:], v[k, :1]])
    tab = np.empty((10, n_p * vm))
    tab[0:2] = v.reshape(-1, 2).T
    tab[2:4] = (nxt - v).reshape(-1, 2).T
    length = np.hypot(tab[2], tab[3])
    real = length > DIRECTION_EPS
    il = np.where(real, 1.0 / np.where(real, length, 1.0), 0.0)
    tab[4], tab[5] = il * il, il
    tab[6], tab[7] = tab[3] * il, -tab[2] * il
    tab[8] = tab[6] * tab[0] + tab[7] * tab[1]
    tab[9] = np.where(real, 0.0, np.inf)
    return tab, n_p, vm


def _select_edges(edges: tuple, sel: np.ndarray) -> tuple:
    """The edge table of the pieces ``sel`` (indices) only."""
    tab, n_p, vm = edges
    return tab.reshape(10, n_p, vm)[:, sel].reshape(10, -1), len(sel), vm


def _support(px: np.ndarray, py: np.ndarray, edges: tuple):
    """Supporting half-planes of convex pieces at points px, py (N,) [m].

    Returns n_x, n_y (N, P) unit normals away from each piece, off (N, P) with n' p >= off on
    the point's side, and the distance (N, P) [m] (0 inside). Outside a piece the normal points
    from its nearest point to p; inside (or on it), it is the outward normal of the nearest edge.
    """
    tab, n_p, vm = edges
    ax, ay, bx, by, il2, il, onx, ony, ooff, mask = tab
    n = len(px)
    apx = px[:, None] - ax  # (N, E) from each edge's start to p
    apy = py[:, None] - ay
    s = apx * bx
    s += apy * by
    s *= il2
    np.maximum(s, 0.0, out=s)
    np.minimum(s, 1.0, out=s)  # the nearest point's fraction along each edge
    dx = apx - s * bx  # from each edge's nearest point to p
    dy = apy - s * by
    d2 = dx * dx
    d2 += dy * dy
    sd = bx * apy
    sd -= by * apx
    sd *= il
    sd += mask  # signed distance to each edge line (+ inside; padding edges +inf)
    start = np.arange(n)[:, None] * (n_p * vm) + np.arange(n_p) * vm  # (N, P) flat offsets
    j = start + np.argmin(d2.reshape(n, n_p, vm), axis=2)  # nearest edge (flat index)
    e = start + np.argmin(sd.reshape(n, n_p, vm), axis=2)  # nearest edge line from inside
    dist = np.sqrt(d2.ravel()[j])
    inside = (sd.ravel()[e] >= 0.0) | (dist < DIRECTION_EPS)
    inv = 1.0 / np.maximum(dist, DIRECTION_EPS)
    nox = dx.ravel()[j] * inv
    noy = dy.ravel()[j] * inv
    off = nox * px[:, None]
    off += noy * py[:, None]
    off -= dist  # n' f = n' p - |p - f| at the nearest point f
    e %= n_p * vm  # the edge's column in the table
    n_x = np.where(inside, onx[e], nox)
    n_y = np.where(inside, ony[e], noy)
    return n_x, n_y, np.where(inside, ooff[e], off), np.where(inside, 0.0, dist)


class HmpccMpc:
    """The HMPCC controller of one robot: a fixed-pattern OSQP problem and its SQP loop.

    dynamics:       a `hmpcc.model.dynamics` model (nx, nu, linearize, rollout, ...)
    config:         ``ControllerConfig`` (horizon, alpha, safety_distance, weights, reserves, ...)
    dt:             [s] step length
    u_min, u_max:   (nu,) input bounds (u_min <= u_max, else ValueError)
    v_max:          [m/s] per-axis speed limit (double integrator only)
    radius:         [m] robot radius (shrinks the boundary and the buffered Voronoi cell)
    boundary:       (A (K, 2), b (K,)) inward half-planes, A p <= b inside; for a non-convex
                    boundary the convex hull's, with the outside pieces passed as obstacles
    osqp_settings:  overrides of ``OSQP_DEFAULTS``
    """

    def __init__(
        self,
        dynamics,
        config: ControllerConfig,
        dt: float,
        u_min,
        u_max,
        v_max: float,
        radius: float,
        boundary,
        *,
        osqp_settings: dict | None = None,
    ):
        self.dynamics = dynamics
        self.config = cfg = config
        self.dt = float(dt)
        self.T = t = int(cfg.horizon)
        self.nx, self.nu = int(dynamics.nx), int(dynamics.nu)
        self.u_min = np.asarray(u_min, dtype=float).reshape(-1)
        self.u_max = np.asarray(u_max, dtype=float).reshape(-1)
        self.v_max = float(v_max)
        self.radius = float(radius)
        self._validate()
        a, b = boundary
        a = np.asarray(a, dtype=float).reshape(-1, 2)
        b = np.asarray(b, dtype=float).reshape(-1)
        if len(a) != len(b) or len(a) == 0:
            raise ValueError(f"boundary needs K >= 1 half-planes, got A {a.shape}, b {b.shape}")
        norm = np.hypot(a[:, 0], a[:, 1])
        if np.any(norm < DIRECTION_EPS) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise ValueError("boundary half-planes must be finite with non-zero normals")
        self._bnd_n = a / norm[:, None]
        self._bnd_b = b / norm - self.radius  # [m] shrunk by the robot radius
        self._linear = dynamics.name != "unicycle"
        self._condense = getattr(dynamics, "condensed", condensed)  # a closed form, if any
        self._has_vel = dynamics.name == "double_integrator"
        self._n_obs = int(cfg.max_obstacles)
        self._n_hum = int(cfg.max_humans)
        self._n_nbr = int(cfg.max_neighbors) if cfg.robot_avoidance == "bvc" else 0
        self._slack_w = cfg.slack_weight * (1.0 - np.arange(t) / t)  # w_j, j = 1..T
        self._zeta = 1.0 / cfg.slack_weight  # delta per unit of the QP's slack variable zeta
        self._w_cap = (self._slack_w / CHANCE_PRICE_CAP)[:, None]  # (T, 1) [m per d_M^2]
        self._log_term = 2.0 * np.log(cfg.alpha / (np.pi * cfg.safety_distance**2))
        self._build_pattern()
        settings = {**OSQP_DEFAULTS, **(osqp_settings or {})}
        self._osqp = osqp.OSQP()
        self._osqp.setup(
            sp.csc_matrix((self._p_data, self._p_ind, self._p_ptr), shape=(self._n, self._n)),
            np.zeros(self._n),
            sp.csc_matrix((self._a_setup, self._a_ind, self._a_ptr), shape=(self._m, self._n)),
            self._l0.copy(),
            self._u0.copy(),
            warm_starting=True,
            verbose=False,
            **settings,
        )
        # The compiled solver object, called directly: the Python wrapper's update and solve
        # spend ~0.1 ms per SQP iteration on bookkeeping we do not use (derivative caches,
        # constant look-ups, copying every info field). Its public API is the fallback.
        raw = getattr(self._osqp, "_solver", None)
        needed = ("update_data_vec", "update_data_mat", "warm_start", "solve", "info", "solution")
        self._raw = raw if raw is not None and all(hasattr(raw, k) for k in needed) else None
        self._infty = float(self._osqp.constant("OSQP_INFTY"))  # OSQP's infinite bound
        self._budget = int(settings["max_iter"])  # ADMM iterations per solve, SQP included
        self._max_iter = self._budget  # the limit OSQP holds now
        self._a_sent = self._a_setup  # the Ax OSQP holds (updates that change nothing skipped)
        self._p_sent = self._p_data
        self._prev: dict | None = None  # the last plan: shifted warm start and fallback
        self._ctx_key: tuple | None = None  # the data of the last solve's prepared rows
        self._ctx: dict | None = None
        self._edges_key: tuple | None = None  # the pieces whose edge table is cached
        self._edges_val: tuple | None = None

    # ------------------------------------------------------------------ construction
    def _validate(self) -> None:
        cfg, nu = self.config, self.nu
        if not self.dt > 0.0:
            raise ValueError(f"dt must be > 0, got {self.dt}")
        if self.T < 1:
            raise ValueError(f"controller.horizon must be >= 1, got {self.T}")
        if self.u_min.shape != (nu,) or self.u_max.shape != (nu,):
            raise ValueError(f"u_min and u_max need {nu} values, got {self.u_min}, {self.u_max}")
        if not (np.all(np.isfinite(self.u_min)) and np.all(np.isfinite(self.u_max))):
            raise ValueError("input bounds must be finite")
        if np.any(self.u_min > self.u_max):
            raise ValueError(f"inconsistent input bounds: u_min {self.u_min} > u_max {self.u_max}")
        if not self.v_max > 0.0:
            raise ValueError(f"v_max must be > 0, got {self.v_max}")
        if not self.radius >= 0.0:
            raise ValueError(f"radius must be >= 0, got {self.radius}")
        if not 0.0 < cfg.alpha < 1.0:
            raise ValueError(f"controller.alpha must be in (0, 1), got {cfg.alpha}")
        if not cfg.safety_distance > 0.0:
            raise ValueError(f"controller.safety_distance must be > 0, got {cfg.safety_distance}")
        if cfg.coverage_scale not in ("mass", "none"):
            raise ValueError(f"controller.coverage_scale must be mass | none: {cfg.coverage_scale}")
        if cfg.robot_avoidance not in ("bvc", "none"):
            raise ValueError(
                f"controller.robot_avoidance must be bvc | none: {cfg.robot_avoidance}"
            )
        if cfg.sqp_iterations < 1:
            raise ValueError(f"controller.sqp_iterations must be >= 1, got {cfg.sqp_iterations}")
        if min(cfg.max_obstacles, cfg.max_humans, cfg.max_neighbors) < 0:
            raise ValueError("controller.max_obstacles, max_humans, max_neighbors must be >= 0")
        if cfg.input_weight < 0.0 or not cfg.slack_weight > 0.0:
            raise ValueError("controller.input_weight must be >= 0 and slack_weight > 0")

    def _build_pattern(self) -> None:
        """Rows, columns, the CSC pattern of A and P, and index maps into their data arrays."""
        t, nx, nu = self.T, self.nx, self.nu
        # Decision vector, in this order: z = [x^1..x^T, u^0..u^(T-1), zeta^1..zeta^T, w],
        # the states centred on x^0 (z holds x^j - x^0), zeta = Omega delta and w = ANCHOR.
        n_x, n_u = t * nx, t * nu
        self._n = n = n_x + n_u + t + 1
        ix = np.arange(n_x).reshape(t, nx)  # column of component i of x^j at [j - 1, i]
        iu = n_x + np.arange(n_u).reshape(t, nu)  # column of component i of u^k at [k, i]
        idl = n_x + n_u + np.arange(t)  # column of zeta^j at [j - 1]
        self._ix, self._iu, self._idl = ix, iu, idl

        nrows = [0]
        blocks: dict[str, np.ndarray] = {}

        def rows(name: str, width: int) -> np.ndarray:
            r = nrows[0] + np.arange(t * width).reshape(t, width)
            nrows[0] += t * width
            blocks[name] = r
            return r

        ent_r: list[np.ndarray] = []
        ent_c: list[np.ndarray] = []
        count = [0]

        def entries(r, c) -> np.ndarray:
            r, c = np.broadcast_arrays(r, c)
            ids = count[0] + np.arange(r.size).reshape(r.shape)
            count[0] += r.size
            ent_r.append(r.ravel())
            ent_c.append(c.ravel())
            return ids

        r_dyn = rows("dyn", nx)  # x~^(k+1) - A_k x~^k - B_k u^k = c_k + (A_k - I) x^0
        e_dyn_i = entries(r_dyn, ix)
        e_dyn_a = entries(r_dyn[1:, :, None], ix[:-1, None, :])
        e_dyn_b = entries(r_dyn[:, :, None], iu[:, None, :])
        r_inp = rows("inp", nu)  # u_min <= u^k <= u_max
        e_inp = entries(r_inp, iu)
        r_slk = rows("slk", 1)  # delta^j >= 0
        e_slk = entries(r_slk, idl[:, None])
        if self._has_vel:
            r_vel = rows("vel", 2)  # |v^j| <= v_max
            e_vel = entries(r_vel, ix[:, 2:4])
        k = len(self._bnd_n)
        r_bnd = rows("bnd", k)
        e_bnd = entries(r_bnd[:, :, None], ix[:, None, 0:2])
        r_obs = rows("obs", self._n_obs)
        e_obs = entries(r_obs[:, :, None], ix[:, None, 0:2])
        r_hum = rows("hum", self._n_hum)
        e_hum = entries(r_hum[:, :, None], ix[:, None, 0:2])
        e_hum_d = entries(r_hum, idl[:, None])
        r_nbr = rows("nbr", self._n_nbr)
        e_nbr = entries(r_nbr[:, :, None], ix[:, None, 0:2])
        # The anchor row w = ANCHOR, decoupled from the rest. OSQP's rho adaptation divides the
        # primal residual by max(|Az|, |z|), which in centred coordinates is ~0 when the best
        # plan is to stay put (a robot pressed against a wall by its centroid): rho then runs
        # to its maximum and ADMM stalls for thousands of iterations. The anchor keeps that
        # norm >= ANCHOR; it only adds eps_rel * ANCHOR = 1e-4 m to the primal tolerance.
        self._row_anchor = r_anc = nrows[0]
        nrows[0] += 1
        e_anc = entries(np.array([r_anc]), np.array([n - 1]))
        self._m = m = nrows[0]
        self._rows = blocks
        hard = [blocks[k].ravel() for k in ("bnd", "obs", "nbr", "vel") if k in blocks]
        self._hard_rows_idx = np.concatenate(hard)  # rows an accepted iterate must meet

        r_all, c_all = np.concatenate(ent_r), np.concatenate(ent_c)
        nnz = count[0]
        probe = sp.csc_matrix((np.arange(1, nnz + 1, dtype=float), (r_all, c_all)), shape=(m, n))
        probe.sort_indices()
        if probe.nnz != nnz:
            raise RuntimeError("duplicate entries in the QP pattern")  # a bug, not bad input
        pos = np.empty(nnz, dtype=np.int64)
        pos[probe.data.astype(np.int64) - 1] = np.arange(nnz)
        self._a_ind, self._a_ptr = probe.indices.copy(), probe.indptr.copy()
        self._pos_dyn_a, self._pos_dyn_b = pos[e_dyn_a], pos[e_dyn_b]
        self._pos_obs, self._pos_nbr = pos[e_obs], pos[e_nbr]
        self._pos_hum, self._pos_hum_d = pos[e_hum], pos[e_hum_d]
        self._pos_hum3 = np.concatenate([pos[e_hum], pos[e_hum_d][..., None]], axis=2)

        # Values: the constant entries, and the model's when it is linear; the other variable
        # entries are zero in the template that every SQP iteration starts from.
        a = np.zeros(nnz)
        a[pos[e_dyn_i]] = 1.0
        a[pos[e_inp]] = 1.0
        a[pos[e_slk]] = self._zeta  # the row reads delta >= 0 (O(1) values, for eps_rel)
        a[pos[e_anc]] = 1.0
        if self._has_vel:
            a[pos[e_vel]] = 1.0
        a[pos[e_bnd]] = np.broadcast_to(self._bnd_n, (t, k, 2))
        if self._linear:
            a_lin, b_lin, _ = self.dynamics.linearize(np.zeros((t, nx)), np.zeros((t, nu)), self.dt)
            a[self._pos_dyn_a] = -a_lin[1:]
            a[self._pos_dyn_b] = -b_lin
            self._a_lin, self._b_lin = a_lin, b_lin
            self._g_lin = condensed(a_lin, b_lin, np.zeros((t, nx)))[0]
        self._a_template = a
        # OSQP's equilibration is computed once, at setup: show it rows of representative size.
        setup = a.copy()
        x_typ = np.zeros((t, nx))
        u_typ = np.broadcast_to(0.5 * (self.u_max + np.maximum(self.u_max, 0.0)), (t, nu))
        a_typ, b_typ, _ = self.dynamics.linearize(x_typ, u_typ, self.dt)
        setup[self._pos_dyn_a] = -a_typ[1:]
        setup[self._pos_dyn_b] = -b_typ
        unit = np.sqrt(0.5)
        setup[self._pos_obs] = setup[self._pos_hum] = setup[self._pos_nbr] = unit
        setup[self._pos_hum_d] = 0.1 * self._zeta  # ~ 1 / |grad d_M^2| per unit of zeta
        self._a_setup = setup

        inf = np.inf
        l0 = np.full(m, -inf)
        u0 = np.full(m, inf)
        l0[r_inp] = self.u_min
        u0[r_inp] = self.u_max
        l0[r_slk] = 0.0
        l0[r_dyn] = u0[r_dyn] = 0.0
        l0[r_anc] = u0[r_anc] = ANCHOR
        self._l0, self._u0 = l0, u0

        # P: one explicit diagonal entry per variable (its upper triangle).
        self._p_ind = np.arange(n, dtype=np.int32)
        self._p_ptr = np.arange(n + 1, dtype=np.int32)
        self._p_data = self._p_diag(1.0)

        # Dual warm start: row (step k, slot s) starts from row (k + 1, s) of the last solve,
        # except delta >= 0, whose multiplier is mostly its own weight (which does not shift).
        perm = np.arange(m)
        for name, r in blocks.items():
            if r.size and name != "slk":
                perm[r[:-1]] = r[1:]
        self._shift_perm = perm

    def _p_diag(self, scale: float) -> np.ndarray:
        """Diagonal of P (OSQP minimizes 1/2 z'Pz + q'z) for a coverage scale s."""
        d = np.zeros(self._n)
        d[self._ix[:, 0:2]] = 2.0 * scale
        d[self._iu] = 2.0 * self.config.input_weight
        d[self._idl] = 2.0 * SLACK_QUADRATIC * self._zeta**2
        return d

    # ------------------------------------------------------------------ public
    @property
    def nnz(self) -> tuple[int, int]:
        """(non-zeros of A, non-zeros of P) held by OSQP: fixed at construction."""
        return int(self._a_sent.size), int(self._p_sent.size)

    @property
    def shape(self) -> tuple[int, int]:
        """(variables n, rows m) of the QP."""
        return self._n, self._m

    def reset(self) -> None:
        """Forget the previous plan (call it when steps were skipped): cold start next time."""
        self._prev = None

    # ------------------------------------------------------------------ OSQP calls
    def _qp_update(self, q, lo, hi, ax, px) -> None:
        """Send q (n,) (or None), the bounds l, u (m,) and the values of A and P (or None)."""
        inf = self._infty
        lo, hi = np.maximum(lo, -inf), np.minimum(hi, inf)  # OSQP's infinity, as the wrapper
        if self._raw is None:
            kwargs = {"l": lo, "u": hi}
            for key, value in (("q", q), ("Ax", ax), ("Px", px)):
                if value is not None:
                    kwargs[key] = value
            self._osqp.update(**kwargs)
            return
        self._raw.update_data_vec(q=q, l=lo, u=hi)
        if ax is not None or px is not None:
            self._raw.update_data_mat(P_x=px, P_i=None, A_x=ax, A_i=None)

    def _qp_max_iter(self, k: int) -> None:
        """Let the next solve run at most k ADMM iterations."""
        if k == self._max_iter:
            return
        self._max_iter = k
        if self._raw is None:
            self._osqp.update_settings(max_iter=k)
        else:
            settings = self._osqp.settings
            settings.max_iter = k
            self._raw.update_settings(settings)

    def _qp_warm_start(self, x, y) -> None:
        """Primal (n,) and dual (m,) (or None: keep OSQP's) starting point of the next solve."""
        if self._raw is None:
            self._osqp.warm_start(x=x, y=y)
        else:
            self._raw.warm_start(x, y)

    def _qp_solve(self) -> _QpResult:
        """One OSQP solve; its iterate, iterations and status (raises nothing)."""
        if self._raw is None:
            res = self._osqp.solve(raise_error=False)
            info = res.info
            return _QpResult(
                np.array(res.x), np.array(res.y), int(info.iter), info.status, info.status_val
            )
        self._raw.solve()
        info, sol = self._raw.info, self._raw.solution
        return _QpResult(
            np.array(sol.x), np.array(sol.y), int(info.iter), info.status, int(info.status_val)
        )

    def solve(
        self,
        x0,
        centroid,
        mass: float,
        obstacles=(),
        circles=None,
        neighbors=None,
        human_means=None,
        human_covs=None,
    ) -> Plan:
        """Plan T steps from the sensed state (arguments as `_solve_once`).

        A unicycle at rest cannot see turning in its linearization (heading moves a position
        only through the speed), so when its plan needs slack, i.e. a human or a conflict
        pins it, the SQP is started again from a few turning seeds (left or right at full
        rate, creeping forward or back) and the plan with the lowest cost wins (coverage +
        input + the slack's price, on the nonlinear rollout).  Deterministic; it costs extra
        solves only in those conflicts.
        """
        t_start = _clock()
        args = (x0, centroid, mass, obstacles, circles, neighbors, human_means, human_covs)
        plan = self._solve_once(*args)
        if (
            self.dynamics.name != "unicycle"
            or plan.fallback
            or float(np.sum(plan.slack)) < ESCAPE_SLACK
        ):
            return plan
        centroid = np.asarray(centroid, dtype=float).reshape(2)
        scale = 1.0 if self.config.coverage_scale == "mass" else max(float(mass), 0.0)

        def cost(p: Plan) -> float:
            cover = scale * np.sum((p.states[1:, :2] - centroid) ** 2)
            return float(
                cover + self.config.input_weight * np.sum(p.u**2) + np.sum(self._slack_w * p.slack)
            )

        best, best_cost, best_prev = plan, cost(plan), self._prev
        extra_iter = 0
        seeds = [
            (v, w) for v in (ESCAPE_SPEED, -ESCAPE_SPEED) for w in (self.u_max[1], self.u_min[1])
        ]
        for v, omega in seeds:
            seed = np.tile([float(np.clip(v, self.u_min[0], self.u_max[0])), omega], (self.T, 1))
            self._prev = None
            cand = self._solve_once(*args, guess=seed)
            if cand is None:
                continue
            extra_iter += cand.qp_iterations
            c = cost(cand)
            if c < best_cost - 1e-9:
                best, best_cost, best_prev = cand, c, self._prev
            if float(np.sum(best.slack)) < ESCAPE_SLACK:
                break  # a plan that needs no slack: the conflict is solved
        self._prev = best_prev
        timings = {**best.timings, "total": 1e3 * (_clock() - t_start)}
        return Plan(
            best.ok,
            best.u,
            best.states,
            best.iterations,
            plan.qp_iterations + extra_iter,
            best.status if best is plan else f"{best.status} (turning seed)",
            best.fallback,
            best.slack,
            timings,
        )

    def _solve_once(
        self,
        x0,
        centroid,
        mass: float,
        obstacles=(),
        circles=None,
        neighbors=None,
        human_means=None,
        human_covs=None,
        guess=None,
    ) -> Plan | None:
        """Plan T steps from the sensed state.

        x0:           (nx,) sensed state
        centroid:     (2,) [m] C of the cell (frozen over the horizon)
        mass:         M of the cell (used by coverage_scale "none")
        obstacles:    tuple of (V, 2) [m] convex pieces (CCW)
        circles:      (C, 3) [m] rows [cx, cy, radius]
        neighbors:    (K, 2) [m] sensed neighbour positions
        human_means:  (H, T, 2) [m] predicted means for j = 1..T
        human_covs:   (H, T, 2, 2) [m^2] predicted covariances for j = 1..T

        guess:        (T, nu) inputs to linearize around first (a cold start), instead of the
                      shifted previous plan; with a guess a failed solve returns None (no
                      fallback)

        Non-finite data gives a fallback plan (never an exception, never NaN); wrong shapes
        raise ValueError.
        """
        t_start = _clock()
        timings = {"setup": 0.0, "linearize": 0.0, "update": 0.0, "solve": 0.0}
        t = self.T
        x0 = np.asarray(x0, dtype=float).reshape(-1)
        if x0.shape != (self.nx,):
            raise ValueError(f"x0 needs {self.nx} values, got {x0.shape}")
        centroid = np.asarray(centroid, dtype=float).reshape(-1)
        if centroid.shape != (2,):
            raise ValueError(f"centroid needs 2 values, got {centroid.shape}")
        pieces = tuple(np.asarray(v, dtype=float).reshape(-1, 2) for v in obstacles)
        circles = np.zeros((0, 3)) if circles is None else np.asarray(circles, float).reshape(-1, 3)
        neighbors = (
            np.zeros((0, 2)) if neighbors is None else np.asarray(neighbors, float).reshape(-1, 2)
        )
        means = np.zeros((0, t, 2)) if human_means is None else np.asarray(human_means, float)
        covs = np.zeros((0, t, 2, 2)) if human_covs is None else np.asarray(human_covs, float)
        if means.shape[1:] != (t, 2) or covs.shape != (len(means), t, 2, 2):
            raise ValueError(
                f"human predictions must be (H, {t}, 2) and (H, {t}, 2, 2), "
                f"got {means.shape} and {covs.shape}"
            )
        data = (x0, centroid, circles, neighbors, means, covs, *pieces)
        if not all(np.isfinite(d).all() for d in data) or not np.isfinite(mass):
            return self._fallback(
                x0, pieces, circles, neighbors, "non-finite input", 0, 0, timings, t_start
            )

        ts = _clock()
        # the same data again (the turning seeds): everything fixed for a solve is reused
        key = tuple(v.tobytes() for v in (x0, circles, neighbors, means, covs, *pieces))
        key += tuple(len(v) for v in pieces)
        if key == self._ctx_key:
            ctx = self._ctx
        else:
            ctx = self._prepare(x0, pieces, circles, neighbors, means, covs)
            self._ctx_key, self._ctx = key, ctx
        scale = 1.0 if self.config.coverage_scale == "mass" else max(float(mass), 0.0)
        q = np.zeros(self._n)
        q[self._ix[:, 0:2]] = -2.0 * scale * (centroid - x0[:2])
        q[self._idl] = self._slack_w * self._zeta
        p_diag = self._p_diag(scale) if scale != 1.0 else self._p_data
        if guess is None:
            u_bar, y0, zeta0 = self._guess(x0)
        else:
            u_bar, y0, zeta0 = np.asarray(guess, float), None, np.zeros(t)
        x_bar = self.dynamics.rollout(x0, u_bar, self.dt)
        # with a linear model and no obstacle or human rows nothing is relinearized: one QP
        sqp_max = self.config.sqp_iterations if ctx["relinearize"] else 1
        timings["setup"] += 1e3 * (_clock() - ts)

        best = last = None
        status = "unsolved"
        qp_iter = 0
        budget = self._budget if guess is None else min(self._budget, ESCAPE_BUDGET)
        it = 0
        for it in range(1, sqp_max + 1):
            left = budget - qp_iter  # the ADMM iterations this solve has left
            if it > 1 and left < MIN_QP_ITERATIONS:
                break
            tl = _clock()
            a_data, lo, hi, chance = self._assemble(x0, x_bar, u_bar, ctx)
            tu = _clock()
            px = ax = None
            if it == 1:
                if p_diag is not self._p_sent and not np.array_equal(p_diag, self._p_sent):
                    px = p_diag
                self._p_sent = p_diag
            if not np.array_equal(a_data, self._a_sent):
                ax = self._a_sent = a_data
            self._qp_update(q if it == 1 else None, lo, hi, ax, px)
            if it == 1:
                z0 = np.concatenate([(x_bar[1:] - x0).ravel(), u_bar.ravel(), zeta0, [ANCHOR]])
                self._qp_warm_start(z0, y0)
            elif ax is not None and last is not None:
                # OSQP re-equilibrates A on every matrix update, but keeps its iterates in the
                # old scaling: restart from the last solution, rescaled.
                self._qp_warm_start(last.x, last.y)
            self._qp_max_iter(left)
            tv = _clock()
            res = last = self._qp_solve()
            qp_iter += res.iter
            ok, u_new, x_new, zeta = self._take(res, it, a_data, lo, hi, x0)
            if not ok and it == 1 and guess is None and res.status_val in _AT_LIMIT:
                # The first QP stopped at the limit with an iterate off the hard rows (a hard
                # conflict): before falling back, ADMM goes on from where it stopped.
                self._qp_max_iter(self._budget)
                res = last = self._qp_solve()
                qp_iter += res.iter
                ok, u_new, x_new, zeta = self._take(res, it, a_data, lo, hi, x0)
            tw = _clock()
            timings["linearize"] += 1e3 * (tu - tl)
            timings["update"] += 1e3 * (tv - tu)
            timings["solve"] += 1e3 * (tw - tv)
            code = res.status_val
            if not ok:
                status = res.status if best is None else f"solved; then {res.status}"
                log.debug("SQP iteration %d: %s", it, res.status)
                break
            status = res.status if code == _SOLVED else f"{res.status} (accepted)"
            slack = self._slack_used(x_new, ctx["p0"], chance)
            best = (u_new, x_new, zeta, slack, res.y)
            move = np.abs(x_new[1:, :2] - x_bar[1:, :2]).max()
            u_bar, x_bar = u_new, x_new
            if move < self.config.sqp_tolerance or code != _SOLVED:
                break

        if best is None:
            if guess is not None:
                return None
            return self._fallback(
                x0, pieces, circles, neighbors, status, it, qp_iter, timings, t_start
            )
        u_plan, x_plan, zeta, slack, y = best
        self._prev = {"u": u_plan, "states": x_plan, "zeta": zeta, "y": y}
        timings["total"] = 1e3 * (_clock() - t_start)
        return Plan(True, u_plan, x_plan, it, qp_iter, status, False, slack, timings)

    def _take(self, res: _QpResult, it: int, a_data, lo, hi, x0):
        """Whether SQP iteration ``it``'s QP result is usable; its inputs (T, nu), their
        rollout (T+1, nx) and zeta (T,) (None when not usable)."""
        code = res.status_val
        if code not in _USABLE or not np.isfinite(res.x).all():
            return False, None, None, None
        if it > 1 and code != _SOLVED:  # a refinement cut short: keep the solved iterate
            return False, None, None, None
        u = self._clean_inputs(x0, res.x[self._iu])
        states = self.dynamics.rollout(x0, u, self.dt)
        zeta = np.maximum(res.x[self._idl], 0.0)
        if code != _SOLVED:  # an unconverged iterate is used if it meets the hard rows
            ok, zeta = self._iterate_ok(a_data, lo, hi, x0, states, u, zeta)
            if not ok:
                return False, None, None, None
        return True, u, states, zeta

    def _slack_used(self, states, p0, chance) -> np.ndarray:
        """delta^j (T,) [d_M^2]: the largest shortfall of a plan on step j's chance rows (as
        linearized, before any relaxation), i.e. the slack the paper's problem would need."""
        if chance is None:
            return np.zeros(self.T)
        ghx, ghy, inv_gn, rhs, active = chance
        have = ghx * (states[1:, 0:1] - p0[0]) + ghy * (states[1:, 1:2] - p0[1])
        short = np.where(active, np.maximum(rhs - have, 0.0) / inv_gn, 0.0)
        return short.max(axis=1)

    def _clean_inputs(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Inputs (T, nu) clipped into the bounds and, for the double integrator, into the
        velocity limits along the rollout (the QP meets them only to its tolerance)."""
        u = np.minimum(np.maximum(u, self.u_min), self.u_max)
        if not self._has_vel:
            return u
        vmax, dt = self.v_max, self.dt
        v = x0[2:4] + dt * np.cumsum(u, axis=0)
        if np.all(np.abs(v) <= vmax):
            return u
        vx, vy = float(x0[2]), float(x0[3])
        lo0, lo1 = float(self.u_min[0]), float(self.u_min[1])
        hi0, hi1 = float(self.u_max[0]), float(self.u_max[1])
        for k in range(len(u)):  # sequential: each limit depends on the velocity reached
            for i, vel, lo_i, hi_i in ((0, vx, lo0, hi0), (1, vy, lo1, hi1)):
                low, high = max(lo_i, (-vmax - vel) / dt), min(hi_i, (vmax - vel) / dt)
                if low > high:  # beyond the limit already: brake as hard as allowed
                    low = high = min(max(-vel / dt, lo_i), hi_i)
                u[k, i] = min(max(u[k, i], low), high)
            vx, vy = vx + u[k, 0] * dt, vy + u[k, 1] * dt
        return u

    def _iterate_ok(self, a_data, lo, hi, x0, states, u, zeta):
        """Check an unconverged plan (its rollout and inputs) against the QP's rows.

        It is usable if it meets the hard rows (boundary, obstacles, neighbours, velocity) to
        ``HARD_ROW_TOL``: the chance rows are soft, so the slack is raised to what they need.
        Returns (usable, zeta (T,)).
        """
        z = np.concatenate([(states[1:] - x0).ravel(), u.ravel(), np.zeros(self.T), [ANCHOR]])
        a = sp.csc_matrix((a_data, self._a_ind, self._a_ptr), shape=(self._m, self._n))
        r = a @ z
        viol = np.maximum(lo - r, r - hi)
        rows = self._rows
        if np.max(viol[self._hard_rows_idx], initial=0.0) > HARD_ROW_TOL:
            return False, zeta
        if self._n_hum:
            coef = a_data[self._pos_hum_d]  # (T, H) zeta's coefficient in each chance row
            short = np.where(coef > 0.0, viol[rows["hum"]] / np.where(coef > 0, coef, 1.0), 0.0)
            zeta = np.maximum(zeta, np.max(short, axis=1, initial=0.0))
        return True, zeta

    # ------------------------------------------------------------------ per solve
    def _guess(self, x0: np.ndarray):
        """First linearization inputs (T, nu), dual warm start (m,) or None, zeta (T,)."""
        prev = self._prev
        if prev is None:
            _, us = self.dynamics.stopped_rollout(x0, self.T, self.dt, self.u_min, self.u_max)
            return us, None, np.zeros(self.T)
        zeta = np.concatenate([prev["zeta"][1:], prev["zeta"][-1:]])
        return self._shifted(prev["u"], prev["states"]), prev["y"][self._shift_perm], zeta

    def _shifted(self, u: np.ndarray, states: np.ndarray) -> np.ndarray:
        """The inputs u^1..u^(T-1) followed by the stopped input at the plan's end."""
        last = self.dynamics.stopped_input(states[-1], self.u_min, self.u_max, self.dt)
        return np.vstack([u[1:], last[None]])

    def _prepare(self, x0, pieces, circles, neighbors, means, covs) -> dict:
        """Everything fixed during one solve: selected obstacles, neighbour rows, humans."""
        cfg, t = self.config, self.T
        p0 = x0[:2]
        ctx: dict = {"p0": p0}

        # Rows that no plan can make active are left out: obstacles, humans and neighbours
        # farther than the robot can travel in the horizon (plus D_s); the true constraint
        # then holds along any plan, and its linearized row would only add conservatism.
        reach = t * self.dt * self._speed_bound(x0)  # [m]
        far = reach + cfg.safety_distance + cfg.obstacle_margin + PRUNE_PAD

        # obstacles: the nearest pieces and circles first
        n_p = len(pieces)
        edges = self._edges_of(pieces) if n_p else None
        at_p0 = _support(p0[:1], p0[1:], edges) if n_p else None  # (1, P) each
        d_pieces = at_p0[3][0] if n_p else np.zeros(0)
        d_circ = np.hypot(p0[0] - circles[:, 0], p0[1] - circles[:, 1]) - circles[:, 2]
        dist = np.concatenate([d_pieces, d_circ])
        order = np.argsort(dist, kind="stable")
        order = order[dist[order] < far][: self._n_obs]
        sel_p = order[order < n_p]
        ctx["circles"] = circles[order[order >= n_p] - n_p]
        ctx["n_obs"] = len(order)
        if len(sel_p):
            ctx["pieces"] = edges if len(sel_p) == n_p else _select_edges(edges, sel_p)

        # buffered Voronoi cell: n' p~ <= |p_l - p_0| / 2 - radius (centred on p_0)
        if self._n_nbr and len(neighbors):
            d = neighbors - p0
            dist = np.hypot(d[:, 0], d[:, 1])
            keep = np.argsort(dist, kind="stable")
            near = (dist[keep] > DIRECTION_EPS) & (0.5 * dist[keep] - self.radius < far)
            keep = keep[near][: self._n_nbr]
            if len(keep):
                nn = np.zeros((self._n_nbr, 2))
                hb = np.full(self._n_nbr, np.inf)
                nn[: len(keep)] = d[keep] / dist[keep, None]
                hb[: len(keep)] = 0.5 * dist[keep] - self.radius
                ctx["nbr"] = (nn, hb)

        # humans: the nearest (by their first predicted mean) first
        if self._n_hum and len(means):
            dm = np.hypot(means[..., 0] - p0[0], means[..., 1] - p0[1])  # (H, T)
            s00, s11 = covs[..., 0, 0], covs[..., 1, 1]
            s01 = 0.5 * (covs[..., 0, 1] + covs[..., 1, 0])
            det = s00 * s11 - s01 * s01
            kappa = -np.log((2.0 * np.pi) ** 2 * det) - self._log_term  # chance_kappa
            lam = 0.5 * (s00 + s11) + np.sqrt(0.25 * (s00 - s11) ** 2 + s01**2)  # largest
            r_kappa = np.sqrt(np.maximum(kappa, 0.0) * lam)  # [m] the ellipse's far extent
            reach_j = reach * np.arange(1, t + 1) / t
            relevant = (dm - reach_j < r_kappa + PRUNE_PAD).any(axis=1)
            keep = np.argsort(dm[:, 0], kind="stable")
            keep = keep[relevant[keep]][: self._n_hum]
            if len(keep):
                mu = means[keep].transpose(1, 0, 2)  # (T, H, 2)
                s00, s01, s11, det, kappa = (v[keep].T for v in (s00, s01, s11, det, kappa))
                fb = p0 - mu  # linearization direction when an iterate sits on a mean
                fbn = np.hypot(fb[..., 0], fb[..., 1])
                fbx = np.where(fbn > DIRECTION_EPS, fb[..., 0], 1.0)
                fby = np.where(fbn > DIRECTION_EPS, fb[..., 1], 0.0)
                ctx["humans"] = (
                    mu[..., 0],
                    mu[..., 1],
                    s11 / det,
                    -s01 / det,
                    s00 / det,
                    kappa,
                    kappa > KAPPA_MIN,
                    fbx,
                    fby,
                    len(keep),
                )

        ctx["relinearize"] = not self._linear or ctx["n_obs"] > 0 or "humans" in ctx
        if ctx["n_obs"] or self._linear:  # the true stopped trajectory (T+1, nx)
            xs, _ = self.dynamics.stopped_rollout(x0, t, self.dt, self.u_min, self.u_max)
        if ctx["n_obs"]:
            # Rows to relax: those where the true stopped trajectory is closer than
            # D_s + margin (only a truly violated distance counts; a linearized half-plane that
            # stopping merely lies behind, the plan rounding a corner, stays exact). A relaxed
            # row is the stopped point's own supporting half-plane, asking for no less distance
            # than stopping keeps.
            if (xs[1:, :2] == p0).all():  # stopping stays at p_0: its half-planes, T times
                snx, sny, soff = self._obstacle_halfplanes(p0[:1], p0[1:], ctx, at_p0, sel_p)
                snx, sny, soff = (np.broadcast_to(v, (t, v.shape[1])) for v in (snx, sny, soff))
            else:
                snx, sny, soff = self._obstacle_halfplanes(xs[1:, 0], xs[1:, 1], ctx)
            gap = snx * xs[1:, 0:1] + sny * xs[1:, 1:2] - soff  # (T, O') signed distance [m]
            relax = gap < cfg.safety_distance + cfg.obstacle_margin
            ctx["obs_stop"] = (relax, snx, sny, soff) if relax.any() else None
        ctx["hb"] = self._bnd_b - self._bnd_n @ p0  # centred boundary offsets (K,)
        a = self._a_template.copy()
        if "nbr" in ctx:
            a[self._pos_nbr] = ctx["nbr"][0]
        lo, hi = self._l0.copy(), self._u0.copy()
        if self._linear:  # the model, and so every hard row, is fixed for the whole solve
            e_k = self._a_lin @ x0 - x0  # affine terms of the centred model
            lo[self._rows["dyn"]] = hi[self._rows["dyn"]] = e_k
            ctx["stop"] = xs[1:] - x0  # (T, nx) centred stopped trajectory
            self._hard_rows(x0, ctx["stop"], lo, hi, ctx)
            needed = "humans" in ctx or ctx.get("obs_stop") is not None
            ctx["free"] = self._free_response(self._a_lin, e_k) if needed else None
        else:  # the stopped input of a model without velocity state is constant
            u_s = self.dynamics.stopped_input(x0, self.u_min, self.u_max, self.dt)
            ctx["u_stop"] = None if not u_s.any() else np.tile(u_s, t)  # (T nu,), None: 0
        ctx["base"] = (a, lo, hi)
        return ctx

    def _speed_bound(self, x0) -> float:
        """[m/s] an upper bound of the robot's planar speed over the horizon."""
        lo, hi = np.abs(self.u_min), np.abs(self.u_max)
        if self.dynamics.name == "unicycle":
            return float(max(lo[0], hi[0]))
        if self._has_vel:
            return float(np.hypot(*np.maximum(self.v_max, np.abs(x0[2:4]))))
        return float(np.hypot(*np.maximum(lo, hi)))

    def _hard_rows(self, x0, stop, lo, hi, ctx) -> None:
        """Bounds of the boundary, neighbour and velocity rows, relaxed to the stopped
        trajectory ``stop`` (T, nx) (centred) where it violates them."""
        rows = self._rows
        px, py = stop[:, 0:1], stop[:, 1:2]
        bn = self._bnd_n
        hi[rows["bnd"]] = np.maximum(ctx["hb"], px * bn[:, 0] + py * bn[:, 1])
        if "nbr" in ctx:
            nn, hbv = ctx["nbr"]
            hi[rows["nbr"]] = np.maximum(hbv, px * nn[:, 0] + py * nn[:, 1])
        if self._has_vel:  # |v| <= v_max per axis, relaxed to what braking reaches
            v_stop = stop[:, 2:4]
            lo[rows["vel"]] = np.minimum(-self.v_max - x0[2:4], v_stop)
            hi[rows["vel"]] = np.maximum(self.v_max - x0[2:4], v_stop)

    # ------------------------------------------------------------------ per SQP iteration
    def _assemble(self, x0, x_bar, u_bar, ctx):
        """A's data, l, u and the chance rows (or None) for the linearization at x_bar, u_bar."""
        t = self.T
        cfg = self.config
        rows = self._rows
        a, lo, hi = (v.copy() for v in ctx["base"])
        p0 = ctx["p0"]

        # dynamics, centred: x~^(k+1) - A_k x~^k - B_k u^k = c_k + (A_k - I) x^0
        if self._linear:
            free, stop = ctx["free"], ctx["stop"]

            def g_of():
                return self._g_lin

        else:
            a_k, b_k, c_k = self.dynamics.linearize(x_bar[:-1], u_bar, self.dt)
            a[self._pos_dyn_a] = -a_k[1:]
            a[self._pos_dyn_b] = -b_k
            e_k = c_k + a_k @ x0 - x0
            lo[rows["dyn"]] = hi[rows["dyn"]] = e_k
            free = self._free_response(a_k, e_k)

            def g_of():  # the input-to-state map, only where needed (it costs ~20 us)
                return self._condense(a_k, b_k, e_k)[0]

            u_stop = ctx["u_stop"]
            stop = free if u_stop is None else free + g_of().reshape(t, self.nx, -1) @ u_stop
            self._hard_rows(x0, stop, lo, hi, ctx)

        n_obs = ctx["n_obs"]
        if n_obs:
            nx_, ny_, off = self._obstacle_halfplanes(x_bar[1:, 0], x_bar[1:, 1], ctx)
            if ctx["obs_stop"] is not None:
                relax, snx, sny, soff = ctx["obs_stop"]
                nx_, ny_, off = (
                    np.where(relax, q, r) for q, r in ((snx, nx_), (sny, ny_), (soff, off))
                )
            vals = np.zeros((t, self._n_obs, 2))
            vals[:, :n_obs, 0], vals[:, :n_obs, 1] = nx_, ny_
            a[self._pos_obs] = vals
            need = off + (cfg.safety_distance + cfg.obstacle_margin) - nx_ * p0[0] - ny_ * p0[1]
            if ctx["obs_stop"] is not None:
                # A relaxed row asks for OBSTACLE_BACKOFF more than stopping keeps, where the
                # inputs can reach it: asking for exactly what stopping keeps would let the
                # solver's tolerance ratchet a robot pressed against a wall in, ~1 mm a step.
                have = nx_ * stop[:, 0:1] + ny_ * stop[:, 1:2]
                best = self._best_reach(nx_, ny_, free, g_of())
                ask = np.maximum(have, np.minimum(have + OBSTACLE_BACKOFF, best - OBSTACLE_BACKOFF))
                need = np.where(relax, np.minimum(need, ask), need)
            lo[rows["obs"][:, :n_obs]] = need

        chance = None
        if "humans" in ctx:
            ghx, ghy, inv_gn, rhs, active, h = self._chance_rows(x_bar[1:, 0], x_bar[1:, 1], ctx)
            # The iterate itself is a trajectory of the linearized model within the bounds:
            # a row it meets with REACH_MARGIN to spare is reachable, nothing to check.
            here = ghx * (x_bar[1:, 0:1] - p0[0]) + ghy * (x_bar[1:, 1:2] - p0[1])
            if (active & (here < rhs + REACH_MARGIN)).any():
                reach = np.minimum(rhs, self._best_reach(ghx, ghy, free, g_of()) - REACH_MARGIN)
            else:
                reach = rhs
            vals = np.zeros((t, self._n_hum, 3))
            vals[:, :h, 0] = np.where(active, ghx, 0.0)
            vals[:, :h, 1] = np.where(active, ghy, 0.0)
            vals[:, :h, 2] = np.where(active, self._zeta * np.maximum(inv_gn, self._w_cap), 0.0)
            a[self._pos_hum3] = vals
            lo[rows["hum"][:, :h]] = np.where(active, reach, -np.inf)
            chance = (ghx, ghy, inv_gn, rhs, active)
        return a, lo, hi, chance

    def _best_reach(self, gx, gy, free, g_map) -> np.ndarray:
        """(T, K) the largest g' p~^j of rows (T, K) (gx, gy) that inputs within their box can
        reach in the linear model p~^j = free_j + G_j u (free (T, nx), g_map (T, nx, T, nu))."""
        cu = gx[:, :, None, None] * g_map[:, None, 0] + gy[:, :, None, None] * g_map[:, None, 1]
        best = gx * free[:, None, 0] + gy * free[:, None, 1]
        best += np.sum(np.maximum(cu * self.u_min, cu * self.u_max), axis=(2, 3))
        return best

    def _free_response(self, a_k, e_k) -> np.ndarray:
        """(T, nx) free response of x^(j+1) = A_j x^j + e_j from 0 (see ``condensed``)."""
        free = np.empty((self.T, self.nx))
        x = np.zeros(self.nx)
        for j in range(self.T):
            x = a_k[j] @ x + e_k[j]
            free[j] = x
        return free

    def _edges_of(self, pieces: tuple[np.ndarray, ...]) -> tuple:
        """``_edges(pieces)``, cached on the pieces' values (they change only now and then)."""
        key = tuple(v.tobytes() for v in pieces)
        if key != self._edges_key:
            self._edges_key, self._edges_val = key, _edges(pieces)
        return self._edges_val

    def _obstacle_halfplanes(self, px, py, ctx: dict, support=None, sel=None):
        """Supporting half-planes n' p >= off of the selected pieces and circles.

        px, py: (T,) [m] the linearization points. Returns n_x, n_y (T, O') (unit normals,
        pointing away from the obstacle) and off (T, O') [m]. For a point inside a piece (or on
        it) the outward normal of the piece's nearest edge. ``support``: ``_support`` of all the
        pieces at these points already, of which the columns ``sel`` are the selected ones.
        """
        circ = ctx["circles"]
        if "pieces" in ctx:
            if support is None:
                n_x, n_y, off, _ = _support(px, py, ctx["pieces"])
            else:
                n_x, n_y, off = (v[:, sel] for v in support[:3])
            if not len(circ):
                return n_x, n_y, off
        if len(circ):
            cx, cy, cr = circ[:, 0], circ[:, 1], circ[:, 2]
            dx, dy = px[:, None] - cx, py[:, None] - cy  # (T, C)
            r = np.hypot(dx, dy)
            fb = ctx["p0"] - circ[:, :2]  # fallback direction: from the centre to p_0
            fr = np.hypot(fb[:, 0], fb[:, 1])
            fb = np.where(
                (fr > DIRECTION_EPS)[:, None],
                fb / np.maximum(fr, 1e-300)[:, None],
                np.array([1.0, 0.0]),
            )
            ok = r > DIRECTION_EPS
            r = np.maximum(r, DIRECTION_EPS)
            c_x = np.where(ok, dx / r, fb[:, 0])
            c_y = np.where(ok, dy / r, fb[:, 1])
            c_off = c_x * cx + c_y * cy + cr
            if "pieces" not in ctx:
                return c_x, c_y, c_off
        return np.hstack([n_x, c_x]), np.hstack([n_y, c_y]), np.hstack([off, c_off])

    def _chance_rows(self, px, py, ctx: dict):
        """Linearized chance rows at the points px, py (T,) [m], in metres (over |grad|).

        Row: g_hat' p~ + delta / |g| >= rhs (centred on p_0). Returns g_hat_x, g_hat_y,
        1/|g| and rhs (T, H), the active mask (T, H) (kappa > KAPPA_MIN) and H.
        """
        mux, muy, i00, i01, i11, kappa, active, fbx, fby, h = ctx["humans"]
        dx, dy = px[:, None] - mux, py[:, None] - muy
        on_mean = dx * dx + dy * dy < DIRECTION_EPS**2
        dx, dy = np.where(on_mean, fbx, dx), np.where(on_mean, fby, dy)
        sd = i00 * dx * dx + 2.0 * i01 * dx * dy + i11 * dy * dy  # d_M^2 at the iterate
        inside = sd < kappa
        grow = np.where(inside, np.sqrt(np.maximum(kappa, 0.0) / sd), 1.0)
        dx, dy = dx * grow, dy * grow  # radial projection onto the ellipse when inside
        sd = np.where(inside, kappa, sd)
        gx, gy = 2.0 * (i00 * dx + i01 * dy), 2.0 * (i01 * dx + i11 * dy)  # grad d_M^2
        gn = np.maximum(np.hypot(gx, gy), 1e-12)
        ghx, ghy = gx / gn, gy / gn
        p0 = ctx["p0"]
        rhs = (kappa - sd) / gn + ghx * (mux + dx - p0[0]) + ghy * (muy + dy - p0[1])
        return ghx, ghy, 1.0 / gn, rhs, active, h

    # ------------------------------------------------------------------ fallback
    def _fallback(self, x0, pieces, circles, neighbors, status, it, qp_iter, timings, t_start):
        """The shifted previous plan if it still meets the hard constraints, else stopping."""
        finite = bool(np.all(np.isfinite(x0)))
        x_safe = x0 if finite else np.nan_to_num(x0, nan=0.0, posinf=0.0, neginf=0.0)
        plan_u = None
        data_ok = finite and all(np.all(np.isfinite(d)) for d in (circles, neighbors, *pieces))
        if self._prev is not None and data_ok:
            u = self._shifted(self._prev["u"], self._prev["states"])
            states = self.dynamics.rollout(x0, u, self.dt)
            if self._hard_ok(states, pieces, circles, neighbors):
                plan_u, plan_x, kind = u, states, "shifted previous plan"
        if plan_u is None:
            plan_x, plan_u = self.dynamics.stopped_rollout(
                x_safe, self.T, self.dt, self.u_min, self.u_max
            )
            kind = "stopped input"
            self._prev = None
        else:
            zeta = np.concatenate([self._prev["zeta"][1:], self._prev["zeta"][-1:]])
            y = self._prev["y"][self._shift_perm]
            self._prev = {"u": plan_u, "states": plan_x, "zeta": zeta, "y": y}
        log.warning("MPC fallback to the %s (%s)", kind, status)
        timings["total"] = 1e3 * (_clock() - t_start)
        return Plan(
            False,
            plan_u,
            plan_x,
            it,
            qp_iter,
            f"{status}; fallback: {kind}",
            True,
            np.zeros(self.T),
            timings,
        )

    def _hard_ok(self, states, pieces, circles, neighbors) -> bool:
        """True if a rollout (T+1, nx) meets the hard constraints at steps 1..T (tolerance)."""
        cfg, tol = self.config, FEASIBILITY_TOL
        p = states[1:, :2]
        if not np.all(np.isfinite(states)):
            return False
        if np.any(p @ self._bnd_n.T > self._bnd_b + tol):
            return False
        if self._has_vel and np.any(np.abs(states[1:, 2:4]) > self.v_max + tol):
            return False
        if pieces and np.any(
            _support(p[:, 0], p[:, 1], _edges(pieces))[3] < cfg.safety_distance - tol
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
            if np.any((p - p0) @ n.T > 0.5 * dist[ok] - self.radius + tol):
                return False
        return True
