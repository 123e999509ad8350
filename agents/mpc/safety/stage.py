"""`SafetyStage`: which plan the robot flies, with the guarantee written in docs/design.md.

The MPC's first solve is flown when it is clear: its positions followed by its braking backup
(`backup.held_positions`) keep the clearance from every person's predicted path over
j = 1..T+L (`paths.predicted_paths`), it needs no slack, is no fallback and closes in on
nobody about to be near (`yielding`). Otherwise the stage
rolls out escape manoeuvres (`backup.manoeuvres`), solves the MPC again from the
ESCAPE_SEEDS safest of them (the chance rows then linearize on the side the robot escapes to),
and flies the candidate with the lowest `Score.key`: safety first, then a plan that does not
close in on a person about to be near (`yielding`), an OSQP solution before anything no QP
produced unless that is a whole EMERGENCY_MARGIN safer (then it is an emergency manoeuvre),
then cost. ``controller.safety = "contingency"`` also scores plans with evasive
backups (`backup.evasive_tails`: away from and across the nearest people's paths) and keeps
the flown plan's remaining inputs and best backup as the next step's *contingency*, a candidate
that, still clear, outranks every plan that is not. ``controller.safety = "none"`` is the
paper's controller: the first solve flies as it is. Deterministic; extra solves happen only in
conflicts.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from agents.mpc.plan import Plan, PreviousPlan
from agents.mpc.safety import backup, paths
from agents.mpc.safety.score import CLOSING_TOL, SCORE_EPS, SCORE_TOL, Score, far_weights, intrusion
from agents.mpc.safety.yielding import Nearby, yielding_directions

ESCAPE_SLACK = 1e-3  # [d_M^2] a first plan needing more slack than this looks for an escape
ESCAPE_SEEDS = 2  # MPC solves started again from the safest manoeuvres
ESCAPE_BUDGET = 300  # ADMM iterations per such solve
ESCAPE_SLACK_GAIN = 10.0  # the slack's price in those solves, times the paper's: they keep to
#                           the chance rows linearized on the escape's side

SOLVE, FALLBACK, MANOEUVRE = "solve", "fallback", "manoeuvre"  # solver.command_sources


@dataclass(frozen=True, slots=True)
class StageHooks:
    """What the stage asks of the MPC during one solve.

    solve_seed: (inputs (T, nu), ADMM budget, slack gain, step T's means (H, 2) [m] or None,
                the point (2,) [m] the coverage cost pulls to instead of the cell's centroid,
                or None) -> (Plan, PreviousPlan) of the MPC solved from those inputs, or
                (None, None)
    feasible:   the hard rows' check of rollouts from x^0 (`backup.Feasible`; the MPC builds
                it on its first use)
    cost:       Plan -> its cost (coverage + input + slack on the paper's rows)
    keep:       the last plan's inputs (T, nu) shifted by one step, or None
    empty_prev: (u, states) -> the `PreviousPlan` of a plan no QP produced
    free:       points (N, 2) [m] -> (N,) bool, outside every wall (the map's boundary, the
                sensed obstacles), or None
    """

    solve_seed: Callable
    feasible: backup.Feasible
    cost: Callable[[Plan], float]
    keep: np.ndarray | None
    empty_prev: Callable[[np.ndarray, np.ndarray], PreviousPlan]
    free: Callable[[np.ndarray], np.ndarray] | None = None


class Contingency(NamedTuple):
    """What the robot counts on after the plan it flew: the plan's inputs after the first
    (T-1, nu), then its backup's (L, nu; None: braking from ``end``, the plan's last state),
    and how many of those inputs came from an OSQP solve (``left``)."""

    head: np.ndarray
    tail: np.ndarray | None
    end: np.ndarray
    left: int


class SafetyStage:
    """The safety stage of one robot's MPC (``mode``: ``controller.safety``)."""

    def __init__(self, model, config, budget: int):
        self.model = model
        self.mode = config.safety
        self.safety_distance = float(config.safety_distance)
        self.clearance = paths.clearance(config.safety_distance, config.alpha)
        self.look_ahead = paths.look_ahead(config.alpha)
        self.fan = paths.fan(config.alpha)
        self.reach = self.clearance + paths.THREAT_RANGE
        self.weights = (None if model.dynamics.has_velocity
                        else far_weights(model.horizon, self.look_ahead))
        self.budget = min(int(budget), ESCAPE_BUDGET)
        # "contingency": evasive backups, and the flown plan's rest and backup kept (`_commit`)
        self.contingent = self.mode == "contingency"
        # "away": the solve from the safest manoeuvre steers to where that manoeuvre ends;
        # its cost still ranks by the cell's centroid (`StageHooks.cost`)
        self.away = config.escape == "away"
        self._committed: Contingency | None = None

    def select(self, first: Plan, first_prev, x0, means, hooks: StageHooks):
        """The plan to fly and what the next solve keeps of it, from the first solve (``first``,
        ``first_prev``), the sensed state x0 and the predicted means (H, T, 2) [m]."""
        first = replace(first, source=FALLBACK if first.fallback else SOLVE)
        if self.mode == "none":
            return first, first_prev
        people = paths.predicted_paths(means, self.look_ahead, self.fan, x0, self.reach,
                                       hooks.free, self.model.dt)
        calm = not first.fallback and float(np.sum(first.slack)) < ESCAPE_SLACK
        if calm and not len(people):
            self._committed = None
            return first, first_prev  # nobody near: every plan is clear
        feasible = hooks.feasible  # built on first use: braking that cannot move never asks
        nearby = Nearby(x0, means, self.safety_distance, self.model.dt)
        if calm:
            into, tails = self._intrusions([first.states], people, feasible,
                                           evasive=self.contingent)
            if into.max() < SCORE_EPS and nearby.closing(first.states[None])[0] <= CLOSING_TOL:
                self._commit(first, tails[0], self.model.horizon - 1)
                return first, first_prev
        return self._escape(first, first_prev, x0, means, nearby, people, feasible, hooks)

    def _intrusions(self, rollouts, people: paths.Paths, feasible,
                    evasive: bool = False) -> tuple[np.ndarray, list]:
        """(N, 2) [m]: each rollout's intrusion (`score.intrusion`, the plan then its braking
        backup) against the predicted and against the turned paths; with ``evasive``, the
        plan then the best of its braking and its evasive backups (`backup.evasive_tails`).
        And per rollout the inputs (L, nu) of the evasive backup that scored so, or None
        (braking)."""
        rollouts = np.stack(rollouts)
        held = backup.held_positions(self.model, rollouts, self.look_ahead, feasible)
        c, r, t = people.centres, people.reach, people.turned
        w = self.weights
        out = np.column_stack([intrusion(held, c[~t], self.clearance, r[~t], w),
                               intrusion(held, c[t], self.clearance, r[t], w)])
        chosen: list = [None] * len(rollouts)  # the evasive backup's inputs, None: braking
        if not evasive:
            return out, chosen
        for n, states in enumerate(rollouts):
            if out[n, 0] < SCORE_EPS:
                continue
            tails, inputs = backup.evasive_tails(self.model, states[-1], c[~t],
                                                 self.look_ahead, states[0], feasible)
            if not len(tails):
                continue
            plan = np.broadcast_to(states[1:, :2], (len(tails), len(states) - 1, 2))
            pos = np.concatenate([plan, tails], axis=1)
            ahead = intrusion(pos, c[~t], self.clearance, r[~t], w)
            best = int(np.argmin(ahead))
            if ahead[best] < out[n, 0]:
                out[n] = ahead[best], intrusion(pos[best:best + 1], c[t], self.clearance,
                                                r[t], w)[0]
                chosen[n] = inputs[best]
        return out, chosen

    def _commit(self, plan: Plan, tail, left: int) -> None:
        """Keep what follows the flown plan's first input, then its best backup (``tail``:
        inputs, None: braking, worked out when needed), as the next step's contingency;
        ``left``: how many of those inputs came from an OSQP solve."""
        if not self.contingent:
            return
        self._committed = Contingency(plan.u[1:], tail, plan.states[-1], max(int(left), 0))

    def _contingency(self, x0, feasible, first: Plan):
        """The plan of the last step's contingency from x0 (its next T inputs), or None when
        there is none or it breaks a hard row."""
        if self._committed is None:
            return None
        head, tail, end, left = self._committed
        model = self.model
        if tail is None:  # braking from the plan's end, as the dynamics stop
            tail = model.dynamics.stopped_rollout(end, self.look_ahead, model.dt, model.u_min,
                                                  model.u_max)[1]
        u = np.vstack([head, tail])[:model.horizon]  # T - 1 + L >= T inputs (L >= LOOK_AHEAD)
        states = model.dynamics.rollout(x0, u, model.dt)
        if not feasible(states[None])[0]:
            return None
        source = FALLBACK if left > 0 else MANOEUVRE
        return Plan(ok=False, u=u, states=states, iterations=0, qp_iterations=0,
                    status="contingency", fallback=source == FALLBACK, slack=first.slack,
                    timings=dict(first.timings), source=source)

    def _while_held(self, means, end) -> np.ndarray | None:
        """(H, 2) [m]: per person, the point of its predicted path from step T on (carried on
        over the backup's L steps) nearest to a plan's end (2,) [m]: where it passes the robot
        held there. The escape solves put step T's chance rows there (the stage's terminal
        rows), so that a solve keeps clear of a person walking into where it stops."""
        if not len(means):
            return None
        ahead = paths.extrapolate(means, self.look_ahead)[:, means.shape[1] - 1:]
        k = np.argmin(np.hypot(ahead[..., 0] - end[0], ahead[..., 1] - end[1]), axis=1)
        return ahead[np.arange(len(ahead)), k]

    def _ranked_manoeuvres(self, x0, nearby: Nearby, people: paths.Paths, feasible) -> list:
        """The escape manoeuvres, safest first (intrusion, then the turned paths' in SCORE_TOL
        steps, then the one ending farthest from where the people end)."""
        ahead = people.centres[~people.turned]
        moves = backup.manoeuvres(self.model, x0, ahead, feasible,
                                  yielding_directions(nearby.toward()))
        if not moves:
            return []
        into, _ = self._intrusions([x for _, x in moves], people, feasible)
        end = np.stack([x[-1, :2] for _, x in moves])
        room = np.min(np.hypot(end[:, None, 0] - ahead[None, :, -1, 0],
                               end[:, None, 1] - ahead[None, :, -1, 1]), axis=1)
        order = np.lexsort((-room, np.floor(into[:, 1] / SCORE_TOL),
                            np.floor(into[:, 0] / SCORE_TOL)))
        return [moves[i] for i in order]

    def _raw_moves(self, moves: list, nearby: Nearby) -> list:
        """The manoeuvres that fly as candidates themselves: the safest, and when it closes
        in on a person about to be within D_s (`yielding`), the safest that does not."""
        if not moves:
            return []
        closing = nearby.closing(np.stack([x for _, x in moves]))
        if closing[0] <= CLOSING_TOL:
            return moves[:1]
        yielding = np.flatnonzero(closing <= CLOSING_TOL)
        return [moves[0], moves[int(yielding[0])]] if len(yielding) else moves[:1]

    def _escape(self, first, first_prev, x0, means, nearby: Nearby, people, feasible,
                hooks: StageHooks):
        """The best of the first solve, the escape solves (from the safest manoeuvres and from
        the last plan shifted) and the safest manoeuvre itself, by `Score.key`."""
        model = self.model
        moves = self._ranked_manoeuvres(x0, nearby, people, feasible)
        seeds = [u for u, _ in moves[:ESCAPE_SEEDS]]
        if hooks.keep is not None:  # the last plan, shifted: solved again from a cold start
            seeds.append(hooks.keep)
        options = [(first, first_prev)]  # (plan, what the next solve keeps of it)
        extra_iter = 0
        for u in seeds:
            end = model.dynamics.rollout(x0, u, model.dt)[-1, :2]
            target = end if self.away and moves and u is seeds[0] else None
            cand, cand_prev = hooks.solve_seed(u, self.budget, ESCAPE_SLACK_GAIN,
                                               self._while_held(means, end), target)
            if cand is not None and not cand.fallback:
                extra_iter += cand.qp_iterations
                options.append((replace(cand, source=SOLVE, status=f"{cand.status} (escape)"),
                                cand_prev))
        for u, states in self._raw_moves(moves, nearby):
            raw = Plan(ok=False, u=u, states=states, iterations=0, qp_iterations=0,
                       status="escape manoeuvre", fallback=False, slack=first.slack,
                       timings=dict(first.timings), source=MANOEUVRE)
            options.append((raw, hooks.empty_prev(u, states)))
        kept = self._contingency(x0, feasible, first)
        if kept is not None:
            options.append((kept, hooks.empty_prev(kept.u, kept.states)))
        into, tails = self._intrusions([p.states for p, _ in options], people, feasible,
                                       evasive=self.contingent)
        closing = nearby.closing(np.stack([p.states for p, _ in options]))
        margin = self.clearance - self.safety_distance
        scores = [Score(float(a), max(float(a) - margin, 0.0), float(b), hooks.cost(p),
                        p.source == SOLVE, i,
                        trusted=self.contingent and (p.source == SOLVE or p is kept),
                        closing=float(c))
                  for i, ((p, _), (a, b), c) in enumerate(zip(options, into, closing,
                                                              strict=True))]
        best = min(range(len(options)), key=lambda i: scores[i].key())
        plan, prev = options[best]
        left = (self.model.horizon - 1 if plan.source == SOLVE
                else self._committed.left - 1 if plan is kept else 0)
        self._commit(plan, tails[best], left)
        return replace(plan, qp_iterations=first.qp_iterations + extra_iter,
                       timings=dict(plan.timings)), prev
