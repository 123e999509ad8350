"""The data a robot and the world exchange, as plain typed values (no transport here).

`hmpcc.contract.protocol` turns these into msgpack maps and back; the pure code (sensing,
controller) only ever sees these dataclasses.  Arrays are float64, one row per agent.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hmpcc.contract.scenario import ControllerConfig


@dataclass(frozen=True, slots=True)
class SensedView:
    """What robot `robot` senses at `step` (only what lies within its range R).

    state:          (nx,) own state [m, m/s, rad]
    neighbor_ids:   (K,) int
    neighbors:      (K, 2) [m] positions of robots within R
    human_ids:      (H,) int
    humans:         (H, 2) [m] positions of humans within R
    obstacle_ids:   (P,) int, ids of the convex obstacle pieces within R (stable over the run)
    obstacles:      tuple of (V_p, 2) [m] arrays, the vertices (CCW) of those convex pieces
    circles:        (C, 3) [m] rows [cx, cy, radius] of round obstacles within R
    """

    robot: int
    step: int
    t: float  # [s]
    state: np.ndarray
    neighbor_ids: np.ndarray
    neighbors: np.ndarray
    human_ids: np.ndarray
    humans: np.ndarray
    obstacle_ids: np.ndarray
    obstacles: tuple[np.ndarray, ...]
    circles: np.ndarray


@dataclass(frozen=True, slots=True)
class SolverStats:
    status: str = "solved"  # OSQP status of the last solve, or the baseline's "closed_form"
    iterations: int = 0  # SQP iterations (HMPCC), 0 for the baseline
    qp_iterations: int = 0  # OSQP iterations summed over the SQP iterations
    solve_ms: float = 0.0  # [ms] wall time of the whole controller step
    slack: float = 0.0  # sum of slack used
    fallback: bool = False  # True when the plan is a fallback (failed solve)
    timings: dict = field(default_factory=dict)  # [ms] per phase: cell, integrals, ...


@dataclass(frozen=True, slots=True)
class Command:
    """A robot's answer to the view of `step`.

    u:                 (nu,) control input (meaning follows the dynamics)
    plan:              (T, 2) [m] planned positions p^1..p^T (empty for none)
    prediction_ids:    (H,) int, humans predicted
    prediction_means:  (H, T, 2) [m]
    prediction_covs:   (H, T, 2, 2) [m^2]
    """

    robot: int
    step: int
    u: np.ndarray
    plan: np.ndarray
    prediction_ids: np.ndarray
    prediction_means: np.ndarray
    prediction_covs: np.ndarray
    stats: SolverStats


@dataclass(frozen=True, slots=True)
class RobotSpec:
    """What a robot may know before it senses anything (the world's map, DESIGN §2).

    Built from a resolved scenario by the world; the robot's controller is built from this alone.
    """

    dt: float  # [s]
    boundary: np.ndarray  # (V, 2) [m], CCW
    density_weights: np.ndarray  # (K,)
    density_means: np.ndarray  # (K, 2) [m]
    density_covs: np.ndarray  # (K, 2, 2) [m^2]
    dynamics: str
    sensing_range: float  # R [m]
    radius: float  # [m]
    u_min: np.ndarray  # (nu,)
    u_max: np.ndarray  # (nu,)
    v_max: float  # [m/s]
    controller: ControllerConfig  # the scenario's [controller] table, every field resolved
    realtime: bool = False  # the world ticks on the wall clock (robots then watch for silence)


@dataclass(frozen=True, slots=True)
class Failure:
    """A contact that began at ``step``: kind obstacle | human | robot | boundary."""

    step: int
    robot: int
    kind: str
    other: int = -1  # the human's or robot's id, -1 for obstacles and the boundary
