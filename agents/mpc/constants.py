"""The MPC's tolerances and tuning constants (why each value: docs/mpc-notes.md).

The safety stage's own constants (clearance, look-ahead, manoeuvres) are in `agents.mpc.safety`.
"""

from __future__ import annotations

from hmpcc.model.tolerances import DIRECTION_EPS  # noqa: F401  [m] the model's, re-exported
from hmpcc.model.tolerances import TINY as DIVISION_FLOOR  # noqa: F401  lengths np.where drops

HARD_ROW_TOL = 5e-3  # [m] an unconverged iterate must meet the hard rows to this (< margin)
FEASIBILITY_TOL = 1e-3  # [m] hard-constraint tolerance of the fallback check (solver tolerance)
KAPPA_MIN = 1e-3  # chance rows with kappa below this are vacuous (the ellipse is a point)
SLACK_QUADRATIC = 1.0  # weight of delta^2 (next to w_j <= Omega = 100), for conditioning
CHANCE_PRICE_CAP = 50.0  # [per m] largest price of a chance-row violation
REACH_MARGIN = 0.02  # [m] an unreachable chance row is relaxed to this short of the best reach
OBSTACLE_BACKOFF = 2e-3  # [m] a relaxed obstacle row asks this beyond stopping (> tolerance)
PRUNE_PAD = 0.05  # [m] margin on the reach beyond which rows are left out
MIN_QP_ITERATIONS = 50  # a refinement QP is not started with fewer ADMM iterations left
ANCHOR = 0.1  # value of the fixed variable w of the anchor row w = ANCHOR (see layout)


GRADIENT_FLOOR = 1e-12  # [1/m] floor of |grad d_M^2| before dividing by it
