"""`HmpccMpc`: one robot's QP, set up once, and the SQP loop that solves it at each step.

Each solve: the `SolveContext` (rows fixed for the solve, cached for the same data), the
objective, a first linearization (the previous plan shifted by one step, warm-started primal
and dual, or a seed), then up to ``sqp_iterations`` QPs, each assembled at the last iterate
(`agents.mpc.assemble`), checked (`agents.mpc.acceptance`) and stopped when the plan moves
less than ``sqp_tolerance``. ``max_iter`` bounds the ADMM iterations of the whole solve: a
refinement gets what is left (none is started with fewer than MIN_QP_ITERATIONS); only a
first QP whose iterate at the limit fails the check goes on for another ``max_iter``. Without
a usable iterate the solve falls back (`agents.mpc.fallback`). The safety stage
(`agents.mpc.safety`) then decides which plan flies.
"""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import dataclass, replace

import numpy as np
import scipy.sparse as sp

from agents.mpc.acceptance import Iterate, take
from agents.mpc.assemble import Assembly, assemble
from agents.mpc.constants import ANCHOR, MIN_QP_ITERATIONS
from agents.mpc.context import SolveContext, build_context
from agents.mpc.fallback import fallback, hard_constraints_ok_batch, stop_allowance
from agents.mpc.humans import ChanceForm, everyone_rows, slack_used, true_slack
from agents.mpc.layout import build_layout, p_diagonal, qp_values
from agents.mpc.obstacles import EdgeCache, near_distances
from agents.mpc.osqp_adapter import OSQP_DEFAULTS, OsqpAdapter, QpResult
from agents.mpc.plan import Plan, PreviousPlan
from agents.mpc.problem import Problem, coverage_scale, parse_problem, robot_model
from agents.mpc.safety import SafetyStage, StageHooks
from hmpcc.contract.scenario import ControllerConfig

log = logging.getLogger("hmpcc.mpc")


@dataclass(frozen=True, slots=True)
class _Objective:
    """q (n,) and P's diagonal (n,) of one solve."""

    q: np.ndarray
    p_diag: np.ndarray


@dataclass(frozen=True, slots=True)
class _Start:
    """The first linearization: inputs u (T, nu), their rollout x (T+1, nx), and the first
    QP's warm start of the duals y (m,) (or None: OSQP's) and zeta (T,)."""

    u: np.ndarray
    x: np.ndarray
    y: np.ndarray | None
    zeta: np.ndarray


@dataclass(slots=True)
class _SqpRun:
    """The state of one solve's SQP loop."""

    timings: dict
    best: tuple | None = None  # (Iterate, its chance rows, duals (m,)) of the last usable QP
    last: QpResult | None = None  # the last QP result (warm start of a refinement)
    status: str = "unsolved"
    qp_iter: int = 0
    it: int = 0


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
    solver:         an `OsqpAdapter` (not set up yet) or a factory of one; default OsqpAdapter()
    clock:          [s] the timer of ``Plan.timings`` (a benchmark may use CPU time)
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
        solver=None,
        clock=time.perf_counter,
    ):
        self.model = m = robot_model(dynamics, config, dt, u_min, u_max, v_max, radius, boundary)
        self.dynamics, self.config, self.dt, self.T = dynamics, config, m.dt, m.horizon
        self.nx, self.nu, self.u_min, self.u_max = m.nx, m.nu, m.u_min, m.u_max
        self.v_max, self.radius = m.v_max, m.radius
        n_nbr = int(config.max_neighbors) if config.robot_avoidance == "bvc" else 0
        self.layout = L = build_layout(
            m.horizon, m.nx, m.nu, len(m.boundary_normals), int(config.max_obstacles),
            int(config.max_humans), n_nbr, m.has_velocity,
        )  # fmt: skip
        self.values = v = qp_values(L, m, config)
        self.chance = ChanceForm.of(config)  # the chance rows' form (and floor), fixed per robot
        self._p_unit = p_diagonal(L, 1.0, config.input_weight, v.zeta)
        settings = {**OSQP_DEFAULTS, **(osqp_settings or {})}
        if solver is None:
            solver = OsqpAdapter()
        elif isinstance(solver, type) or not hasattr(solver, "setup"):
            solver = solver()  # a factory
        self.solver = solver
        p = sp.csc_matrix((self._p_unit, L.p_ind, L.p_ptr), shape=(L.n, L.n))
        solver.setup(p, np.zeros(L.n), L.a_matrix(v.a_setup), v.l0.copy(), v.u0.copy(), settings)
        self.budget = int(settings["max_iter"])  # ADMM iterations per solve, SQP included
        self._clock = clock
        self._a_sent = v.a_setup  # the Ax OSQP holds (updates that change nothing skipped)
        self._p_sent = self._p_unit
        self._prev: PreviousPlan | None = None  # the last plan: shifted warm start, fallback
        self._ctx_key: tuple | None = None  # the data of the last solve's prepared rows
        self._ctx: SolveContext | None = None
        self._edges = EdgeCache()
        self.stage = SafetyStage(m, config, self.budget)

    # ------------------------------------------------------------------ public
    @property
    def nnz(self) -> tuple[int, int]:
        """(non-zeros of A, non-zeros of P) held by OSQP: fixed at construction."""
        return int(self._a_sent.size), int(self._p_sent.size)

    @property
    def shape(self) -> tuple[int, int]:
        """(variables n, rows m) of the QP."""
        return self.layout.n, self.layout.m

    def reset(self) -> None:
        """Forget the previous plan (call it when steps were skipped): cold start next time."""
        self._prev = None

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
        """Plan T steps from the sensed state.

        x0:           (nx,) sensed state
        centroid:     (2,) [m] C of the cell (frozen over the horizon)
        mass:         M of the cell (used by coverage_scale "none")
        obstacles:    tuple of (V, 2) [m] convex pieces (CCW)
        circles:      (C, 3) [m] rows [cx, cy, radius]
        neighbors:    (K, 2) [m] sensed neighbour positions
        human_means:  (H, T, 2) [m] predicted means for j = 1..T
        human_covs:   (H, T, 2, 2) [m^2] predicted covariances for j = 1..T

        Non-finite data gives a fallback plan (never an exception, never NaN); wrong shapes
        raise ValueError. The safety stage (`agents.mpc.safety`, ``controller.safety``) decides
        which plan flies; ``Plan.source`` says where it came from. ``Plan.slack`` is the
        shortfall on the unrelaxed chance rows (their floor included), whatever the plan's origin.
        """
        t_start = self._clock()
        prob = parse_problem(
            self.model, x0, centroid, mass, obstacles, circles, neighbors, human_means, human_covs
        )
        last = self._prev
        # the last plan shifted by one step: the first solve starts there, an escape solves it
        keep = None if last is None else self.model.shifted(last.u, last.states)
        plan, prev = self._solve_once(prob, last, shifted=keep)
        if prob.finite:
            slacks = _PlanSlack(prob, self.chance)  # the stage's costs and the flown plan's
            checker = functools.cache(lambda: self._feasible(prob))
            hooks = StageHooks(
                solve_seed=lambda seed, budget, gain, last_means, target=None: self._solve_once(
                    replace(prob, means=_with_last(prob.means, last_means),
                            centroid=prob.centroid if target is None else target),
                    None, seed, budget, gain),
                # the check is built once, when the stage first uses it
                feasible=lambda states: checker()(states),
                cost=lambda p: self._cost(p, prob, slacks(p)),
                keep=keep,
                empty_prev=lambda u, states: PreviousPlan(u, states, np.zeros(self.T),
                                                          np.zeros(self.layout.m)),
                free=lambda points: self._free(prob, points),
            )
            plan, prev = self.stage.select(plan, prev, prob.x0, prob.means, hooks)
            plan = replace(plan, slack=slacks(plan))
        else:
            plan = replace(plan, source="fallback")
        self._prev = prev
        plan.timings["total"] = 1e3 * (self._clock() - t_start)
        return plan

    def _free(self, prob: Problem, points: np.ndarray) -> np.ndarray:
        """(N,) bool: which points (N, 2) [m] are outside every wall: inside the boundary (not
        shrunk by the robot's radius), outside the sensed pieces and round obstacles."""
        m = self.model
        ok = np.all(points @ m.boundary_normals.T <= m.boundary_offsets + m.radius, axis=1)
        if prob.pieces:
            edges = self._edges(prob.pieces)
            near, dist = near_distances(points, edges, 0.0)  # the others are outside them
            ok[near] &= dist.min(axis=1) > 0
        if len(prob.circles):
            c = prob.circles
            gap = np.hypot(points[:, None, 0] - c[:, 0], points[:, None, 1] - c[:, 1]) - c[:, 2]
            ok &= (gap > 0.0).all(axis=1)
        return ok

    def _cost(self, plan: Plan, prob: Problem, slack: np.ndarray) -> float:
        """Coverage + input cost + the price of its true slack (T,) of a plan, on its nonlinear
        rollout."""
        scale = coverage_scale(self.config, prob.mass)
        cover = scale * np.sum((plan.states[1:, :2] - prob.centroid) ** 2)
        return float(cover + self.config.input_weight * np.sum(plan.u**2)
                     + np.sum(self.values.slack_w * slack))

    def _feasible(self, prob: Problem):
        """Which rollouts (N, T'+1, nx) from x^0 meet the hard constraints (obstacles,
        boundary, BVC), each relaxed where stopping breaks it (worked out once per solve)."""
        edges = self._edges(prob.pieces) if prob.pieces else None
        allow = stop_allowance(self.model, self.config, prob.x0, edges, prob.circles,
                               prob.neighbors)
        return lambda states: hard_constraints_ok_batch(
            self.model, self.config, states, edges, prob.circles, prob.neighbors, allow
        )

    # ------------------------------------------------------------------ one solve
    def _solve_once(self, prob: Problem, prev: PreviousPlan | None, seed=None, budget=None,
                    slack_gain: float = 1.0, shifted=None):
        """A plan and what the next solve keeps of it.

        prev: the previous plan (warm start and fallback). seed: (T, nu) inputs to linearize
        around first (a cold start) instead of the shifted previous plan; with a seed a failed
        solve returns (None, None) (no fallback). budget: ADMM iterations (default max_iter).
        slack_gain: the slack's linear price times this (the safety stage's escape solves hold
        to the chance rows linearized on the side the robot escapes to). shifted: prev's inputs
        shifted by one step (`RobotModel.shifted`), needed with prev and no seed.
        """
        t_start = self._clock()
        run = _SqpRun({"setup": 0.0, "linearize": 0.0, "update": 0.0, "solve": 0.0})
        if not prob.finite:
            return self._fallback(prob, prev, "non-finite input", run, t_start)
        ts = self._clock()
        ctx = self._context(prob)
        obj = self._objective(prob, slack_gain)
        if seed is None:
            u_bar, y0, zeta0 = self._start(prob.x0, prev, shifted)
        else:
            u_bar, y0, zeta0 = np.asarray(seed, float), None, np.zeros(self.T)
        start = _Start(u_bar, self.dynamics.rollout(prob.x0, u_bar, self.dt), y0, zeta0)
        run.timings["setup"] += 1e3 * (self._clock() - ts)
        self._sqp(run, ctx, obj, prob.x0, start, main=seed is None, budget=budget)
        if run.best is None:
            if seed is not None:
                return None, None
            return self._fallback(prob, prev, run.status, run, t_start)
        step, chance, y = run.best
        slack = slack_used(step.states, ctx.p0, chance, self.T)  # of the plan kept only
        run.timings["total"] = 1e3 * (self._clock() - t_start)
        plan = Plan(
            ok=True,
            u=step.u,
            states=step.states,
            iterations=run.it,
            qp_iterations=run.qp_iter,
            status=run.status,
            fallback=False,
            slack=slack,
            timings=run.timings,
        )
        return plan, PreviousPlan(step.u, step.states, step.zeta, y)

    def _context(self, prob: Problem) -> SolveContext:
        """The solve's `SolveContext`; the same data again (the escape solves) reuses it."""
        key = prob.key()
        if key != self._ctx_key:
            # the same data but the means (the escape solves): only the chance rows change
            like = (self._ctx if self._ctx_key is not None and key[1:] == self._ctx_key[1:]
                    else None)
            edges = self._edges(prob.pieces) if prob.pieces else None
            ctx = build_context(self.model, self.config, self.layout, self.values, prob, edges,
                                self.chance, like)
            self._ctx_key, self._ctx = key, ctx
        return self._ctx

    def _objective(self, prob: Problem, slack_gain: float = 1.0) -> _Objective:
        """min s |p^j - C|^2 + r |u^k|^2 + g w_j delta_j + delta_j^2 in centred coordinates
        (g = slack_gain, 1 but in the safety stage's escape solves)."""
        L, v = self.layout, self.values
        scale = coverage_scale(self.config, prob.mass)
        q = np.zeros(L.n)
        q[L.ix[:, 0:2]] = -2.0 * scale * (prob.centroid - prob.x0[:2])
        q[L.idl] = slack_gain * v.slack_w * v.zeta
        p_diag = self._p_unit
        if scale != 1.0:
            p_diag = p_diagonal(L, scale, self.config.input_weight, v.zeta)
        return _Objective(q, p_diag)

    def _start(self, x0: np.ndarray, prev: PreviousPlan | None, shifted):
        """First linearization inputs (T, nu), dual warm start (m,) or None, zeta (T,);
        shifted: prev's inputs shifted by one step (`RobotModel.shifted`; None without prev)."""
        if prev is None:
            _, us = self.model.stopped_rollout(x0)
            return us, None, np.zeros(self.T)
        zeta = np.concatenate([prev.zeta[1:], prev.zeta[-1:]])
        return shifted, prev.y[self.layout.shift_perm], zeta

    def _fallback(self, prob: Problem, prev, status: str, run: _SqpRun, t_start: float):
        u, states, kind, keep = fallback(
            self.model, self.config, self.layout.shift_perm, prev, prob, status
        )
        run.timings["total"] = 1e3 * (self._clock() - t_start)
        plan = Plan(
            ok=False,
            u=u,
            states=states,
            iterations=run.it,
            qp_iterations=run.qp_iter,
            status=f"{status}; fallback: {kind}",
            fallback=True,
            slack=np.zeros(self.T),
            timings=run.timings,
            source="fallback",
        )
        return plan, keep

    # ------------------------------------------------------------------ the SQP loop
    def _sqp(self, run: _SqpRun, ctx, obj, x0, start: _Start, *, main: bool, budget) -> None:
        """The SQP iterations from the linearization ``start``; results in ``run``.

        main: the first solve of a step (not a seed), whose first QP may go on past the limit.
        budget: ADMM iterations of the whole solve (None: max_iter).
        """
        # with a linear model and no obstacle or human rows nothing is relinearized: one QP
        sqp_max = self.config.sqp_iterations if ctx.relinearize else 1
        budget = self.budget if budget is None else budget
        clock = self._clock
        u_bar, x_bar = start.u, start.x
        for it in range(1, sqp_max + 1):
            run.it = it
            left = budget - run.qp_iter  # the ADMM iterations this solve has left
            if it > 1 and left < MIN_QP_ITERATIONS:
                break
            tl = clock()
            qp = assemble(self.model, self.config, self.layout, self.values, ctx, x0, x_bar, u_bar)
            tu = clock()
            self._send(it, qp, obj, x0, start, run.last)
            self.solver.set_max_iter(left)
            tv = clock()
            res, step = self._solve_qp(run, it, qp, x0, go_on=main and it == 1)
            tw = clock()
            run.timings["linearize"] += 1e3 * (tu - tl)
            run.timings["update"] += 1e3 * (tv - tu)
            run.timings["solve"] += 1e3 * (tw - tv)
            if step is None:
                run.status = res.status if run.best is None else f"solved; then {res.status}"
                log.debug("SQP iteration %d: %s", it, res.status)
                break
            run.status = res.status if res.solved else f"{res.status} (accepted)"
            run.best = (step, qp.chance, res.y)
            move = np.abs(step.states[1:, :2] - x_bar[1:, :2]).max()
            u_bar, x_bar = step.u, step.states
            if move < self.config.sqp_tolerance or not res.solved:
                break

    def _send(self, it: int, qp: Assembly, obj: _Objective, x0, start: _Start, last):
        """Update OSQP's q (first QP only), bounds and changed matrix values; warm start."""
        px = ax = None
        if it == 1:
            if obj.p_diag is not self._p_sent and not np.array_equal(obj.p_diag, self._p_sent):
                px = obj.p_diag
            self._p_sent = obj.p_diag
        if not np.array_equal(qp.a, self._a_sent):
            ax = self._a_sent = qp.a
        self.solver.update(obj.q if it == 1 else None, qp.lo, qp.hi, ax, px)
        if it == 1:
            z0 = np.concatenate([(start.x[1:] - x0).ravel(), start.u.ravel(), start.zeta, [ANCHOR]])
            self.solver.warm_start(z0, start.y)
        elif ax is not None and last is not None:
            # OSQP re-equilibrates A on every matrix update, but keeps its iterates in the
            # old scaling: restart from the last solution, rescaled.
            self.solver.warm_start(last.x, last.y)

    def _solve_qp(self, run: _SqpRun, it: int, qp: Assembly, x0, go_on: bool):
        """Solve the QP sent; its result and `Iterate` (None if not usable).

        A first QP (``go_on``) that stopped at the limit with an iterate off the hard rows (a
        hard conflict) goes on from where it stopped for another ``max_iter``, once.
        """
        res = run.last = self.solver.solve()
        run.qp_iter += res.iter
        step: Iterate | None = take(self.model, self.layout, res, it, qp, x0)
        if step is None and go_on and res.at_limit:
            self.solver.set_max_iter(self.budget)
            res = run.last = self.solver.solve()
            run.qp_iter += res.iter
            step = take(self.model, self.layout, res, it, qp, x0)
        return res, step


class _PlanSlack:
    """The true slack (`true_slack`) of the plans of one solve: each plan's once (keyed by its
    states array: the stage's candidates are alive together, and the memo holds the array, so
    no other can take its id), the people's rows built once for all of them (the flown plan's
    slack is always asked for)."""

    __slots__ = ("prob", "form", "_rows", "_done")

    def __init__(self, prob: Problem, form: ChanceForm):
        self.prob, self.form = prob, form
        self._rows = everyone_rows(prob.means, prob.covs, form)  # None: the paper's form
        self._done: dict = {}

    def __call__(self, plan: Plan) -> np.ndarray:
        key = id(plan.states)
        if key not in self._done:
            p = self.prob
            self._done[key] = (plan.states, true_slack(plan.positions, p.means, p.covs,
                                                       self.form, self._rows))
        return self._done[key][1]


def _with_last(means: np.ndarray, last: np.ndarray | None) -> np.ndarray:
    """The predicted means (H, T, 2) with step T's replaced by last (H, 2) (None: as they are)."""
    if last is None:
        return means
    out = means.copy()
    out[:, -1] = last
    return out
