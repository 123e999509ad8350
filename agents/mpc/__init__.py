"""HMPCC: one robot's human-aware coverage MPC, solved with OSQP by successive linearization.

The problem (docs/design.md §4, the paper's eq. mpc_hr), for the steps j = 1..T of the horizon:

    min  sum_j s |p^j - C|^2 + r sum_k |u^k|^2 + sum_j w_j delta_j (+ delta_j^2, conditioning)
    s.t. x^(k+1) = A_k x^k + B_k u^k + c_k        (linearized at the previous iterate; x^0 fixed)
         u_min <= u^k <= u_max,  delta_j >= 0,  |v^j| <= v_max per axis (double integrator)
         a_i' p^j <= b_i - radius                (boundary half-planes, unit inward normals)
         n' (p^j - c) >= D_s + obstacle_margin   (supporting half-plane of each obstacle piece)
         n_l' p^j <= n_l' (p_0 + p_l) / 2 - radius   (buffered Voronoi cell, per neighbour l)
         humans' chance rows, linearized (``controller.chance``: the conservative half-plane
         a' (p^j - mu^j) >= D_s + z sqrt(a' Sigma^j a), or the paper's d_M^2 >= kappa_j)

with s = 1 (``coverage_scale = "mass"``) or s = M (``"none"``), r = ``input_weight``,
w_j = Omega (1 - (j - 1) / T) and kappa_j = -2 ln(sqrt(det(2 pi Sigma^j)) alpha / (pi D_s^2)).
Step j of the plan is paired with the human prediction j steps ahead (mu^j, Sigma^j).
Coordinates are centred on x^0 and every inequality row is in metres. Why each choice, and the
tuning history: docs/mpc-notes.md.

Modules, in the order a solve uses them: `problem` (the robot, one solve's data), `layout`
(the QP's fixed pattern and constant values), `osqp_adapter` (OSQP), `context` (rows fixed for
a solve: `obstacles`, `humans`, neighbours), `assemble` (one SQP iteration's QP, with `relax`),
`acceptance` (which results become plans), `sqp` (`HmpccMpc`: the SQP loop), `safety` (the
safety stage: people's predicted paths, the braking backup and escape seeds, one score, the
choice of the plan that flies), `fallback`, `plan`, `constants`.
"""

from agents.mpc.humans import chance_kappa
from agents.mpc.obstacles import convex_halfplanes
from agents.mpc.osqp_adapter import OSQP_DEFAULTS, OsqpAdapter, QpResult
from agents.mpc.plan import Plan
from agents.mpc.sqp import HmpccMpc

__all__ = [
    "OSQP_DEFAULTS",
    "HmpccMpc",
    "OsqpAdapter",
    "Plan",
    "QpResult",
    "chance_kappa",
    "convex_halfplanes",
]
