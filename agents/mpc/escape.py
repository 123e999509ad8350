"""Escapes: when a plan is not clear of the walkers, safety ranks first, then cost.

The first plan of a step is kept when it is clear (its safety score, `safety.intrusion`, is
below SCORE_EPS against every hypothesis), needs no slack and is not a fallback. Otherwise
escape manoeuvres along a few directions, at full and half speed, are rolled out
(`safety.escape_inputs`; those breaking a hard row are dropped, or for a robot with momentum
cut short where they would break it, `cut_short`; stopping and the last plan carried on one
step are among them, the latter first among equally safe ones), the SQP is started again
from the ESCAPE_SEEDS best of them, and the plan kept is the one with the lowest safety score
in steps of SCORE_TOL (the robot held where its plan ends, or, with momentum, where braking
from there stops it: `safety.brake_tail`), then (a double integrator) the lowest score with
the robot carrying on past its plan's end, then the lowest score against the walkers turned
(`safety.fan`, at a risk level below the paper's), then the lowest cost (coverage + input +
the price of the slack on the paper's own chance rows, all on the nonlinear rollout)
(`rank`). The best manoeuvre itself competes too: when no solve is as safe, the robot flies
it (``ok`` False: its inputs come from no QP). Every plan chosen here says "escape" in its
status (summary.json counts them). Deterministic; extra solves happen only in conflicts.

The constants are read at call time (``--no-escape`` of ``benchmarks/bench_step.py`` and
``benchmarks/bench_safety.py`` sets ENABLED to False: the rest timed, or measured, alone).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from agents.mpc import safety
from agents.mpc.acceptance import clean_inputs
from agents.mpc.plan import Plan, PreviousPlan

ENABLED = True  # look for escapes at all
ESCAPE_SLACK = 1e-3  # [d_M^2] a plan needing more slack than this looks for an escape
SCORE_EPS = 1e-3  # [m] a plan scoring below this is clear of every walker
SCORE_TOL = 0.02  # [m] safety scores closer than this rank as equal (then cost decides)
ESCAPE_SEEDS = 2  # SQP restarts from the best manoeuvres
ESCAPE_BUDGET = 300  # ADMM iterations per restart
ESCAPE_THREATS = 3  # walkers (nearest first) whose directions seed the manoeuvres
THREAT_RANGE = 1.0  # [m] walkers whose path comes this near (beyond the clearance) count

SeedSolve = Callable[[np.ndarray], tuple[Plan | None, PreviousPlan | None]]


def plan_cost(plan: Plan, centroid, scale: float, input_weight: float, slack_w) -> float:
    """Coverage + input cost + the slack's price of a plan, on its nonlinear rollout."""
    cover = scale * np.sum((plan.states[1:, :2] - centroid) ** 2)
    return float(cover + input_weight * np.sum(plan.u**2) + np.sum(slack_w * plan.slack))


def wanted(plan: Plan, score: float) -> bool:
    """Whether a first plan calls for an escape: not clear, in a conflict, or a fallback."""
    if not ENABLED:
        return False
    return score > SCORE_EPS or plan.fallback or not float(np.sum(plan.slack)) < ESCAPE_SLACK


def rank(score: float, turned: float, cost: float, *, carried: float = 0.0) -> tuple:
    """The lexicographic key of a plan: its safety score's SCORE_TOL step against the walkers'
    paths; then, for a robot with momentum (a double integrator), against the same paths with
    the robot carrying on past the plan's end (``carried``, `safety.carry_on`; 0 for the
    others); then against the walkers' turned paths (`safety.fan`; 0 when there are none); then
    its cost. The score holds the robot where it stops (a robot with momentum braking from its
    plan's end); held there, plans along a wall that a walker follows can score alike, and
    cost would pick the one that brakes. Carried on, the plan that outruns the walker is
    clear, and one that runs into a corner is not. The turned
    paths only break ties: they may leave no plan clear (a walker turning into a corner reaches
    all of it), and must not outrank the paths walkers most likely take."""
    return (int(np.floor(score / SCORE_TOL)), int(np.floor(carried / SCORE_TOL)),
            int(np.floor(turned / SCORE_TOL)), float(cost))


def manoeuvres(model, clearance: float, x0, threats, feasible: Callable,
               turned=None, keep=None, *, held: Callable | None = None) -> list:
    """Escape manoeuvres (inputs (T, nu), rollout (T+1, nx)) that meet the hard rows, with
    stopping among them, safest first (by `rank`, then the last plan carried on, then the one
    ending farthest from the walkers). ``feasible``: (N, T+1, nx) rollouts -> (N,) bool;
    ``turned``: the walkers' turned paths (K', T + L, 2) or None; ``keep``: the inputs
    (T, nu) of the last plan carried on one step (or None). Carrying on wins ties: a robot
    that turns left at one step and right at the next, as the walkers' sensed headings
    wobble, loses the second it had to get away. ``held``: rollouts (N, T+1, nx) -> the
    positions (N, T', 2) their scores hold the robot at (`HmpccMpc._held`; None: their own)."""
    if not len(threats):
        return []
    near = np.argsort(np.hypot(threats[:, 0, 0] - x0[0], threats[:, 0, 1] - x0[1]))
    dirs = safety.escape_directions(x0[:2], threats[near[:ESCAPE_THREATS]])
    inputs = safety.escape_inputs(model.dynamics.name, x0, dirs, model.horizon, model.dt,
                                  model.u_min, model.u_max, model.v_max, safety.SPEEDS)
    if len(inputs):  # a manoeuvre already lined up is its own turn-first variant: once
        _, first = np.unique(inputs.reshape(len(inputs), -1), axis=0, return_index=True)
        inputs = inputs[np.sort(first)]
    xs, us = model.stopped_rollout(x0)
    moves = [(us, xs)]
    if keep is not None:
        keep = clean_inputs(model, x0, np.array(keep, dtype=float))
        moves.append((keep, model.dynamics.rollout(x0, keep, model.dt)))
    if model.has_velocity:  # the velocity limits are met step by step, one sequence at a time
        for u in inputs:
            u = clean_inputs(model, x0, u)
            moves.append((u, model.dynamics.rollout(x0, u, model.dt)))
    elif len(inputs):  # clipped and rolled out all at once (the same numbers)
        u = clean_inputs(model, x0, inputs)
        moves.extend(zip(u, model.dynamics.rollout(x0, u, model.dt), strict=True))
    ok = feasible(np.stack([x for _, x in moves]))
    carried = np.zeros(len(moves), dtype=bool)
    if keep is not None:
        carried[1] = True  # moves[1]: the last plan carried on
    found = [m for m, good in zip(moves, ok, strict=True) if good]
    carried = carried[ok]
    if model.has_velocity:  # (measured for the others: set C's unicycles were less safe)
        short = cut_short(model, x0, [m for m, good in zip(moves, ok, strict=True) if not good],
                          feasible)
        found += short
        carried = np.concatenate([carried, np.zeros(len(short), dtype=bool)])
    if not found:
        return []
    rolls = np.stack([s for _, s in found])
    pos = rolls[:, 1:, :2] if held is None else held(rolls)
    score = safety.intrusion(pos, threats, clearance)
    second = np.zeros(len(pos)) if turned is None else safety.intrusion(pos, turned, clearance)
    end = pos[:, -1]
    room = np.min(np.hypot(end[:, None, 0] - threats[None, :, -1, 0],
                           end[:, None, 1] - threats[None, :, -1, 1]), axis=1)
    order = np.lexsort((-room, ~carried, np.floor(second / SCORE_TOL),
                        np.floor(score / SCORE_TOL)))
    return [found[i] for i in order]


def cut_short(model, x0, moves, feasible: Callable) -> list:
    """Manoeuvres (inputs (T, nu), rollout (T+1, nx)) that break a hard row, cut short: flown
    until the step before the first point off the rows, then stopped (a robot with momentum
    braking as hard as it may, so cut earlier until its braking stays on them over the
    horizon: the latest such cut; none when nothing is left to keep). Next to a wall or a
    neighbour's cell a full manoeuvre breaks the rows; the part of it that does not still
    takes the robot some way out of a walker's path."""
    if not moves:
        return []
    us = np.stack([u for u, _ in moves])
    xs = np.stack([x for _, x in moves])
    m, t = us.shape[:2]
    ok = safety.points_ok(x0, xs[:, 1:].reshape(m * t, -1), feasible).reshape(m, t)
    first = np.where(ok.all(axis=1), t, np.argmin(ok, axis=1))  # inputs kept at most
    rows, cuts = [], []
    for i, f in enumerate(first.tolist()):
        for k in range(f, 0, -1):  # latest first (a robot that stops at once needs only f)
            rows.append(i)
            cuts.append(k)
    if not rows:
        return []
    rows, cuts = np.array(rows), np.array(cuts)
    dyn, dt = model.dynamics, model.dt
    x = np.broadcast_to(np.asarray(x0, dtype=float), (len(rows), xs.shape[2])).copy()
    u = np.empty((len(rows), t, us.shape[2]))
    for j in range(t):  # the stopping input depends on the state reached
        stop = dyn.stopped_input(x, model.u_min, model.u_max, dt)
        u[:, j] = np.where((j < cuts)[:, None], us[rows, j], stop)
        x = dyn.step(x, u[:, j], dt)
    roll = dyn.rollout(x0, u, dt)
    good = feasible(roll)
    out, taken = [], set()
    for r, g in enumerate(good.tolist()):  # per manoeuvre, its latest cut that meets the rows
        if g and rows[r] not in taken:
            taken.add(int(rows[r]))
            out.append((u[r], roll[r]))
    return out


def best_escape(first: Plan, first_prev, moves, solve_seed: SeedSolve, key: Callable,
                empty_prev: Callable) -> tuple[Plan, PreviousPlan | None]:
    """The safest, then cheapest, of the first plan, the SQP restarted from the best
    manoeuvres and the best manoeuvre itself; and its `PreviousPlan`."""
    options = [(key(first), 0, first, first_prev)]
    extra_iter = 0
    for i, (u, _) in enumerate(moves[:ESCAPE_SEEDS]):
        cand, cand_prev = solve_seed(u)
        if cand is not None and not cand.fallback:
            extra_iter += cand.qp_iterations
            options.append((key(cand), 1 + i, cand, cand_prev))
    if moves:
        u, states = moves[0]
        raw = Plan(ok=False, u=u, states=states, iterations=0, qp_iterations=0,
                   status="escape manoeuvre", fallback=False, slack=first.slack,
                   timings=dict(first.timings))
        options.append((key(raw), 1 + ESCAPE_SEEDS, raw, empty_prev(u, states)))
    _, _, best, best_prev = min(options, key=lambda o: (o[0], o[1]))
    status = best.status if best is first else f"{best.status} (escape)"
    return replace(best, status=status, qp_iterations=first.qp_iterations + extra_iter,
                   timings=dict(best.timings)), best_prev
