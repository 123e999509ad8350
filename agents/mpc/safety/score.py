"""`Score`: the one typed score every candidate plan gets, and its one ordering key."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SCORE_EPS = 1e-3  # [m] an intrusion below this is clear
SCORE_TOL = 0.02  # [m] intrusions closer than this rank as equal (then cost decides)
INSIDE_HANDICAP = 0.05  # [m] inside D_s, a plan no QP produced must be this much shallower
FAR_WEIGHT = 0.2  # an intrusion predicted at the backup's last step counts this much of one
#                   at j <= T, for a robot that stops at once (it plans again every step, and
#                   the far guesses are the least sure); the weight falls linearly over the
#                   backup's steps. A robot with momentum weighs every step fully: it must act
#                   early
CLOSING_TOL = 1e-3  # [m] a first step that closes in by less than this yields (rounding)
EMERGENCY_MARGIN = 0.1  # [m] a plan no OSQP solve produced flies only when the solves are
#                         predicted inside D_s and it is shallower, or when it is shallower
#                         than every solve by more than this (an emergency)


@dataclass(frozen=True, slots=True)
class Score:
    """How safe and how good a candidate plan is.

    intrusion: [m] the deepest a person's predicted path comes inside the clearance of the plan
               followed by its best backup, braking or evasive (0: clear), over j = 1..T+L
               (`far_weights`)
    inside:    [m] how much of that is inside D_s itself (intrusion - (clearance - D_s))+
    turned:    [m] the same against the turned paths (0 when there are none)
    cost:      coverage + input + the price of the slack on the paper's chance rows, on the
               nonlinear rollout
    solved:    the plan is an OSQP solution of the MPC (with the stage's linearization)
    order:     the candidate's place (the first solve 0): ties go to the earlier
    trusted:   an OSQP solve, or the contingency (`SafetyStage`): clear, it ranks first
    closing:   [m] how far the plan's first step moves the robot toward a person about to be
               within D_s of it (`yielding.closing_in`; 0: it closes in on nobody)
    """

    intrusion: float
    inside: float
    turned: float
    cost: float
    solved: bool
    order: int
    trusted: bool = False
    closing: float = 0.0

    @property
    def clear(self) -> bool:
        """Whether the plan and its backup keep the stage's clearance from every path."""
        return self.intrusion < SCORE_EPS

    def key(self) -> tuple:
        """Lower is better: a clear plan that is trusted (an OSQP solve, or the last step's
        plan and backup: the contingency, which was clear when it flew) first; then the depth
        inside D_s in SCORE_TOL steps, whatever the plan's source
        (a predicted intrusion is never traded for a solve); then a plan that does not close
        in on a person about to be within D_s (`closing` below CLOSING_TOL: the robot
        yields); then the intrusion in SCORE_TOL
        steps, EMERGENCY_MARGIN deeper for a plan no QP produced; a solve before such a plan;
        the turned paths' intrusion likewise (they only break ties: a person turning into a
        corner may reach all of it); the cost; the order."""
        handicap = 0.0 if self.solved else EMERGENCY_MARGIN
        return (not (self.clear and self.trusted),
                int(np.floor((self.inside + INSIDE_HANDICAP * (not self.solved)) / SCORE_TOL)),
                self.closing > CLOSING_TOL,
                int(np.floor((self.intrusion + handicap) / SCORE_TOL)), not self.solved,
                int(np.floor(self.turned / SCORE_TOL)), float(self.cost), self.order)


def far_weights(horizon: int, look_ahead: int) -> np.ndarray:
    """(T + L,) the weight of an intrusion at j = 1..T+L: 1 over the horizon, then falling
    linearly to FAR_WEIGHT at the backup's last step.

    >>> far_weights(2, 2).tolist()
    [1.0, 1.0, 0.6, 0.2]
    """
    return np.concatenate([np.ones(horizon), np.linspace(1.0, FAR_WEIGHT, look_ahead + 1)[1:]])


def intrusion(positions: np.ndarray, centres: np.ndarray, clearance: float,
              reach: np.ndarray | None = None, weights: np.ndarray | None = None) -> np.ndarray:
    """[m] max over people and steps of (clearance + reach - distance)+ for N plans' positions
    (N, S, 2) against centres (K, S, 2) at the same steps, each person possibly ``reach``
    (K, S) [m] off its centre (None: 0), each step's times its weight (S,) (None: 1);
    (N,), zeros when K = 0."""
    pos = np.asarray(positions, dtype=float)
    if len(centres) == 0:
        return np.zeros(len(pos))
    d = np.hypot(pos[:, None, :, 0] - centres[None, :, :, 0],
                 pos[:, None, :, 1] - centres[None, :, :, 1])  # (N, K, S)
    if reach is not None:
        d = d - reach[None]
    deficit = np.maximum(clearance - d, 0.0)
    if weights is not None:
        deficit = deficit * weights
    return deficit.max(axis=(1, 2))
