"""Turning seeds: a unicycle pinned by a conflict tries a few cold starts that turn.

A unicycle at rest cannot see turning in its linearization (heading moves a position only
through the speed), so when its plan needs slack, i.e. a human or a conflict pins it, the SQP
is started again from a few turning seeds (left or right at full rate, creeping forward or
back) and the plan with the lowest cost wins (coverage + input + the slack's price, on the
nonlinear rollout). Deterministic; it costs extra solves only in those conflicts.

The constants are read at call time (``benchmarks/bench_step.py --no-escape`` sets
ESCAPE_SLACK to infinity).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from agents.mpc.plan import Plan, PreviousPlan

ESCAPE_SLACK = 1e-3  # a unicycle plan needing more slack than this tries the turning seeds
ESCAPE_SPEED = 0.5  # [m/s] speed of the turning seeds (clipped into the bounds)
ESCAPE_BUDGET = 300  # ADMM iterations per turning seed
COST_TIE = 1e-9  # a seed's plan replaces the best only if it is cheaper by more than this

SeedSolve = Callable[[np.ndarray], tuple[Plan | None, PreviousPlan | None]]


def wanted(dynamics_name: str, plan: Plan) -> bool:
    """Whether a first plan calls for the turning seeds."""
    return (
        dynamics_name == "unicycle"
        and not plan.fallback
        and not float(np.sum(plan.slack)) < ESCAPE_SLACK
    )


def turning_seeds(u_min, u_max, t: int) -> list[np.ndarray]:
    """The seeds (T, 2): forward then back at ESCAPE_SPEED, each turning left then right."""
    seeds = [(v, w) for v in (ESCAPE_SPEED, -ESCAPE_SPEED) for w in (u_max[1], u_min[1])]
    return [np.tile([float(np.clip(v, u_min[0], u_max[0])), w], (t, 1)) for v, w in seeds]


def plan_cost(plan: Plan, centroid, scale: float, input_weight: float, slack_w) -> float:
    """Coverage + input cost + the slack's price of a plan, on its nonlinear rollout."""
    cover = scale * np.sum((plan.states[1:, :2] - centroid) ** 2)
    return float(cover + input_weight * np.sum(plan.u**2) + np.sum(slack_w * plan.slack))


def best_of_seeds(
    first: Plan,
    first_prev: PreviousPlan | None,
    seeds: list[np.ndarray],
    solve_seed: SeedSolve,
    cost: Callable[[Plan], float],
) -> tuple[Plan, PreviousPlan | None]:
    """The cheapest of ``first`` and the seeds' plans (stopping at one that needs no slack),
    and its `PreviousPlan`. The plan counts every seed's ADMM iterations; its timings are a
    copy of the winner's (without "total")."""
    best, best_cost, best_prev = first, cost(first), first_prev
    extra_iter = 0
    for seed in seeds:
        cand, cand_prev = solve_seed(seed)
        if cand is None:
            continue
        extra_iter += cand.qp_iterations
        c = cost(cand)
        if c < best_cost - COST_TIE:
            best, best_cost, best_prev = cand, c, cand_prev
        if float(np.sum(best.slack)) < ESCAPE_SLACK:
            break  # a plan that needs no slack: the conflict is solved
    plan = Plan(
        ok=best.ok,
        u=best.u,
        states=best.states,
        iterations=best.iterations,
        qp_iterations=first.qp_iterations + extra_iter,
        status=best.status if best is first else f"{best.status} (turning seed)",
        fallback=best.fallback,
        slack=best.slack,
        timings=dict(best.timings),
    )
    return plan, best_prev
