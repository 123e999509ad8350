"""A robot's brain: one `step(view) -> Command`, no I/O (the node does the transport).

HMPCC: cell and its integrals → human prediction → SQP MPC on OSQP.  Baseline: the same cell,
then the closed-form law of `agents.baseline`.  Both are built from the map (`RobotSpec`) alone,
and so is a user's own controller, named ``package.module:Name`` in `controller.kind` and built
as ``Name(robot, spec)`` (`make_controller`); a user's predictor, named in
`controller.predictor`, is built as ``Name(controller, dt)`` (`make_predictor`).  The interface
both must meet is in docs/api.md.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from agents.baseline import BaselineLaw
from agents.cell import CellModel
from agents.mpc import HmpccMpc
from agents.prediction import build_tracker
from hmpcc.contract.messages import Command, RobotSpec, SensedView, SolverStats
from hmpcc.contract.scenario import (
    CONTROLLER_KINDS,
    PREDICTORS,
    ControllerConfig,
    PluginError,
    check_dynamics,
    import_reference,
)
from hmpcc.model.dynamics import make_dynamics
from hmpcc.model.geometry import convex_halfplanes


def _nearest_first(points: np.ndarray, p: np.ndarray, limit: int) -> np.ndarray:
    """Indices of the `limit` rows of points (M, 2) nearest to p, nearest first."""
    if len(points) == 0:
        return np.zeros(0, dtype=int)
    order = np.argsort(np.hypot(*(points - p).T), kind="stable")
    return order[:limit]


class _Controller:
    def __init__(self, robot: int, spec: RobotSpec):
        self.robot = robot
        self.spec = spec
        self.cfg = spec.controller
        self.dynamics = make_dynamics(spec.dynamics)
        self.cells = CellModel(spec)
        self.log = logging.getLogger(f"hmpcc.robot.{robot}")


class HmpccController(_Controller):
    """The paper's HMPCC with our additions (BVC rows, progress relaxation, fallbacks, the
    safety stage of `agents.mpc.safety`).

    The sensed view goes through each stage once: the cell, the tracker (which predicts too,
    unless the scenario names a user's predictor), then the MPC with its safety stage, which
    knows people only through the predicted means and covariances.
    """

    def __init__(self, robot: int, spec: RobotSpec):
        super().__init__(robot, spec)
        cfg = self.cfg
        self.mpc = HmpccMpc(self.dynamics, cfg, spec.dt, spec.u_min, spec.u_max, spec.v_max,
                            spec.radius, convex_halfplanes(spec.boundary))
        # the tracker (the built-in predictor, `agents.prediction`) also picks the people
        # to predict; a user's predictor, if the scenario names one, predicts them
        self.tracker = build_tracker(cfg, spec.dt)
        self.predictor = make_predictor(cfg, spec.dt) or self.tracker

    def step(self, view: SensedView) -> Command:
        """One control step: the cell, the tracked people's prediction, the MPC with its
        safety stage; the command carries the input, the plan and the prediction."""
        t0 = time.perf_counter()
        cfg = self.cfg
        p = view.state[:2]
        cell = self.cells.compute(view)
        t1 = time.perf_counter()
        self.tracker.observe(view.step, view.human_ids, view.humans)
        tracked, where = self.tracker.current()  # the sensed humans, and the Kalman's coasting
        keep = _nearest_first(where, p, cfg.max_humans)
        ids = tracked[keep]
        if self.predictor is self.tracker:
            means, covs = self.predictor.predict(ids)
        else:
            self.predictor.observe(view.step, view.human_ids, view.humans)
            means, covs = _checked_prediction(self.predictor.predict(ids), len(ids), cfg.horizon)
        t2 = time.perf_counter()
        near_n = _nearest_first(view.neighbors, p, cfg.max_neighbors)
        plan = self.mpc.solve(view.state, cell.centroid, cell.mass, view.obstacles, view.circles,
                              view.neighbors[near_n], means, covs)
        t3 = time.perf_counter()
        if plan.fallback:
            self.log.warning("step %d: fallback (%s)", view.step, plan.status)
        timings = {"cell": 1e3 * (t1 - t0), "predict": 1e3 * (t2 - t1),
                   "mpc": 1e3 * (t3 - t2), **cell.timings, **plan.timings}
        stats = SolverStats(status=plan.status, iterations=plan.iterations,
                            qp_iterations=plan.qp_iterations, solve_ms=1e3 * (t3 - t0),
                            slack=float(np.sum(plan.slack)), fallback=plan.fallback,
                            timings=timings, source=plan.source)
        return Command(robot=self.robot, step=view.step, u=np.asarray(plan.u[0], float).copy(),
                       plan=plan.states[1:, :2].copy(), prediction_ids=np.asarray(ids, int),
                       prediction_means=means, prediction_covs=covs, stats=stats)


class BaselineController(_Controller):
    """Limited-range Lloyd + potential repulsion (docs/design.md §6)."""

    def __init__(self, robot: int, spec: RobotSpec):
        super().__init__(robot, spec)
        self.law = BaselineLaw(self.cfg, spec.dynamics, spec.u_min, spec.u_max, spec.v_max)

    def step(self, view: SensedView) -> Command:
        """One control step of the baseline: Lloyd's move to the cell's centroid plus the
        repulsion from obstacles and people, saturated (closed form, no plan)."""
        t0 = time.perf_counter()
        p = view.state[:2]
        cell = self.cells.compute(view)
        v = self.law.desired_velocity(p, cell.centroid, view.obstacles, view.circles, view.humans)
        u = self.law.input(view.state, v)
        if not np.all(np.isfinite(u)):  # never send garbage
            u = self.dynamics.stopped_input(view.state, self.spec.u_min, self.spec.u_max,
                                            self.spec.dt)
        ok = bool(np.all(np.isfinite(v)))
        stats = SolverStats(status="closed_form", solve_ms=1e3 * (time.perf_counter() - t0),
                            fallback=not ok, source="closed_form" if ok else "fallback")
        empty = np.zeros((0, self.cfg.horizon, 2))
        return Command(robot=self.robot, step=view.step, u=u, plan=np.zeros((0, 2)),
                       prediction_ids=np.zeros(0, int), prediction_means=empty,
                       prediction_covs=np.zeros((0, self.cfg.horizon, 2, 2)), stats=stats)


_BUILT_IN = {"hmpcc": HmpccController, "baseline": BaselineController}
assert set(_BUILT_IN) == set(CONTROLLER_KINDS)


def controller_factory(kind: str):
    """What builds the controller `kind` names: a built-in class, or the user's
    ``package.module:Name`` imported (`PluginError` naming controller.kind if it cannot be)."""
    if kind in _BUILT_IN:
        return _BUILT_IN[kind]
    return import_reference(kind, "controller.kind")


def make_controller(robot: int, spec: RobotSpec):
    """The controller named by the map's `controller.kind`: a built-in, or a user's
    ``package.module:Name`` called as ``Name(robot, spec)``; it must have ``step(view)``, and
    handle the spec's dynamics if it declares which it handles (`check_dynamics`)."""
    kind = spec.controller.kind
    factory = controller_factory(kind)
    check_dynamics(factory, kind, spec.dynamics)
    controller = factory(robot, spec)
    if not callable(getattr(controller, "step", None)):
        raise PluginError(f"controller.kind: {kind}(robot, spec) gave a "
                          f"{type(controller).__name__}, which has no step(view) method")
    return controller


ERROR_TEXT_MAX = 1000  # [characters] of an exception's text carried in a command


def error_command(view: SensedView, spec: RobotSpec, error: BaseException) -> Command:
    """The command of a robot whose controller raised `error` on `view`: the dynamics' stop
    input, and ``"Type: message"`` in ``stats.error``, so that the world records the failure
    and ends the run (docs/design.md §7) instead of waiting for a command that never comes."""
    u = make_dynamics(spec.dynamics).stopped_input(view.state, spec.u_min, spec.u_max, spec.dt)
    text = f"{type(error).__name__}: {error}"[:ERROR_TEXT_MAX]
    return Command(robot=view.robot, step=view.step, u=np.asarray(u, float),
                   plan=np.zeros((0, 2)), prediction_ids=np.zeros(0, int),
                   prediction_means=np.zeros((0, 0, 2)), prediction_covs=np.zeros((0, 0, 2, 2)),
                   stats=SolverStats(status="controller_error", error=text))


def make_predictor(cfg: ControllerConfig, dt: float):
    """A user's predictor, ``Name(controller, dt)`` for `controller.predictor` =
    ``package.module:Name`` (dt [s]); None for a built-in one (`agents.prediction.build_tracker`
    builds those)."""
    if cfg.predictor in PREDICTORS:
        return None
    predictor = import_reference(cfg.predictor, "controller.predictor")(cfg, dt)
    for method in ("observe", "predict"):
        if not callable(getattr(predictor, method, None)):
            raise PluginError(f"controller.predictor: {cfg.predictor}(controller, dt) gave a "
                              f"{type(predictor).__name__}, which has no {method} method")
    return predictor


def _checked_prediction(prediction, humans: int, horizon: int):
    """A user's predictor's (means (H, T, 2) [m], covs (H, T, 2, 2) [m^2]) as float arrays, or
    a `PluginError` saying which shape is wrong."""
    try:
        means, covs = (np.asarray(a, float) for a in prediction)
    except (TypeError, ValueError):
        raise PluginError("controller.predictor: predict(ids) must return (means, covs) "
                          "arrays") from None
    for name, a, shape in (("means", means, (humans, horizon, 2)),
                           ("covs", covs, (humans, horizon, 2, 2))):
        if a.shape != shape:
            raise PluginError(f"controller.predictor: predict(ids) gave {name} of shape "
                              f"{a.shape}, expected {shape} (humans, horizon, ...)")
    return means, covs
