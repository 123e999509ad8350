"""`Plan`: the result of one `HmpccMpc.solve`."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True, kw_only=True)
class Plan:
    """The result of one ``HmpccMpc.solve``.

    ok:             True when the plan comes from this solve's QP (converged, or an iterate at
                    the iteration limit that meets the hard rows: status "... (accepted)");
                    False for a fallback and for an emergency manoeuvre
    u:              (T, nu) inputs u^0..u^(T-1), within the bounds, always finite
    states:         (T+1, nx) the inputs rolled through the true dynamics; states[0] = x^0
    iterations:     SQP iterations run
    qp_iterations:  OSQP iterations summed over the SQP iterations
    status:         OSQP status of the last QP (and, for a fallback, which one was used)
    fallback:       True when u is the shifted previous plan or the stopped input
    slack:          (T,) delta^1..delta^T [d_M^2]: the plan's shortfall on the paper's own
                    (nonlinear) chance rows, whatever the plan's origin (fallbacks included)
    timings:        [ms] "setup" (per-solve geometry), "linearize" (rows, values, bounds),
                    "update" (osqp.update), "solve" (osqp.solve), "total"
    source:         where u comes from (summary.json solver.command_sources): "solve" (an
                    OSQP solution of the MPC), "fallback" (the shifted previous plan or
                    braking), "manoeuvre" (an emergency manoeuvre no QP produced)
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
    source: str = "solve"

    @property
    def positions(self) -> np.ndarray:
        """(T, 2) [m] planned positions p^1..p^T."""
        return self.states[1:, :2]


@dataclass(frozen=True, slots=True)
class PreviousPlan:
    """What the next solve keeps of the last plan: its warm start and fallback.

    u (T, nu) inputs, states (T+1, nx) their rollout, zeta (T,) the QP's slack variables and
    y (m,) the QP's duals.
    """

    u: np.ndarray
    states: np.ndarray
    zeta: np.ndarray
    y: np.ndarray
