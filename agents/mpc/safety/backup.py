"""A plan's braking backup, and the escape manoeuvres that seed the stage's extra solves.

The backup is what the robot does after its plan if nothing better comes: brake as hard as its
bounds allow (`braking_rollout` of its dynamics; a robot without momentum stops at once),
held at the last point that meets the hard rows (a robot braking into a wall stops there).
The manoeuvres drive the robot along a few directions (away from each person and both ways
across its path, then evenly spaced ones) at full and half speed (`direction_inputs` of its
dynamics); those breaking a hard row are dropped or, for a robot with momentum, cut short where
their braking stays on the rows.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from agents.mpc.acceptance import clean_inputs
from hmpcc.model.tolerances import DIRECTION_EPS

DIRECTIONS = 16  # evenly spaced manoeuvre directions besides the person-relative ones
SPEEDS = (1.0, 0.5)  # manoeuvre speeds, shares of full speed (near a wall only a slow one fits)
NEAREST_PEOPLE = 3  # paths (nearest first) whose directions seed the manoeuvres

Feasible = Callable[[np.ndarray], np.ndarray]  # rollouts (N, T'+1, nx) -> (N,) bool


def points_ok(x0, points: np.ndarray, feasible: Feasible) -> np.ndarray:
    """(M,) bool: which points (M, 2) [m] meet the hard rows as reached from x0 (nx,)."""
    x0 = np.asarray(x0, dtype=float)
    probe = np.zeros((len(points), 2, len(x0)))
    probe[:, 0] = x0
    probe[:, 1, :points.shape[1]] = points
    return feasible(probe)


def hold_off_rows(tails: np.ndarray, ok: np.ndarray, starts: np.ndarray) -> list[tuple]:
    """Hold each tail (M, S, 2) [m], in place, from its first step that is not ``ok`` (M, S)
    at the point before it (``starts`` (M, 2) for a first step); (tail, step) of those held."""
    held = []
    for i in np.flatnonzero(~ok.all(axis=1)).tolist():
        first = int(np.argmin(ok[i]))
        tails[i, first:] = tails[i, first - 1] if first else starts[i]
        held.append((i, first))
    return held


def held_positions(model, states: np.ndarray, steps: int, feasible: Feasible | None):
    """Positions (N, T + steps, 2) [m] of plans' rollouts (N, T+1, nx) from one x^0, followed
    by their braking backups; a backup that moves (momentum) is held before its first point off
    the hard rows (``feasible``; None: not checked)."""
    states = np.asarray(states, dtype=float)
    tail = model.dynamics.braking_rollout(states[:, -1], steps, model.dt, model.u_min,
                                          model.u_max)
    moving = np.any(np.abs(tail - states[:, -1:, :2]) > 0.0, axis=(1, 2))
    if feasible is not None and moving.any():
        rows = np.flatnonzero(moving)
        sub = tail[rows]
        ok = points_ok(states[0, 0], sub.reshape(-1, 2), feasible).reshape(len(rows), steps)
        hold_off_rows(sub, ok, states[rows, -1, :2])
        tail[rows] = sub
    return np.concatenate([states[:, 1:, :2], tail], axis=1)


def evasive_tails(model, state: np.ndarray, centres: np.ndarray, steps: int, x0,
                  feasible: Feasible) -> tuple[np.ndarray, np.ndarray]:
    """Positions (E, steps, 2) [m] and inputs (E, steps, nu) of evasive backups from a plan's
    last state (nx,): at full speed away from the NEAREST_PEOPLE paths (K, S, 2) nearest to its
    position and both ways across them (`direction_inputs` of the dynamics), each held (its
    inputs stopped) from its first point off the hard rows (``feasible``, as reached from
    x0), or dropped there for a robot with momentum; none without paths."""
    none = np.zeros((0, steps, 2)), np.zeros((0, steps, model.nu))
    if not len(centres) or steps <= 0:
        return none
    p = state[:2]
    near = np.argsort(np.hypot(centres[..., 0] - p[0], centres[..., 1] - p[1]).min(axis=1),
                      kind="stable")[:NEAREST_PEOPLE]
    dirs = directions(p, centres[near], spread=0)
    if not len(dirs):
        return none
    dyn = model.dynamics
    inputs = dyn.direction_inputs(state, dirs, np.ones(len(dirs)), steps, model.dt,
                                  model.u_min, model.u_max, model.v_max)
    pos = dyn.rollout(state, inputs, model.dt)[:, 1:, :2].copy()
    ok = points_ok(x0, pos.reshape(-1, 2), feasible).reshape(len(pos), steps)
    if dyn.has_velocity:  # it cannot stop where the rows end: only backups that keep to them
        keep = ok.all(axis=1)
        return pos[keep], inputs[keep]
    stop = dyn.stopped_input(state, model.u_min, model.u_max, model.dt)
    for i, first in hold_off_rows(pos, ok, np.broadcast_to(p, (len(pos), 2))):
        inputs[i, first:] = stop
    return pos, inputs


def directions(p0: np.ndarray, centres: np.ndarray, spread: int = DIRECTIONS) -> np.ndarray:
    """Unit directions (D, 2): away from each path's nearest approach to p0 and both ways
    across it (less any part toward where the person is next), then ``spread`` evenly spaced
    ones (the hard rows decide which are open)."""
    dirs = []
    for c in centres:
        d = np.hypot(c[:, 0] - p0[0], c[:, 1] - p0[1])
        k = int(np.argmin(d))
        away = p0 - c[k]
        vel = c[min(k + 1, len(c) - 1)] - c[max(k - 1, 0)]
        now = c[0] - p0  # toward where the person is next: crossing never closes in on them
        now = now / max(float(np.hypot(*now)), DIRECTION_EPS)
        for v in (away, _without_toward(np.array([-vel[1], vel[0]]), now),
                  _without_toward(np.array([vel[1], -vel[0]]), now)):
            norm = float(np.hypot(*v))
            if norm > DIRECTION_EPS:
                dirs.append(v / norm)
    ang = 2.0 * np.pi * np.arange(spread) / max(spread, 1)
    dirs.extend(np.column_stack([np.cos(ang), np.sin(ang)]))
    return np.asarray(dirs, dtype=float).reshape(-1, 2)


def _without_toward(v: np.ndarray, toward: np.ndarray) -> np.ndarray:
    """v (2,) less its component along the unit vector ``toward`` when that is positive."""
    return v - max(float(v @ toward), 0.0) * toward


def manoeuvres(model, x0, centres: np.ndarray, feasible: Feasible,
               extra: np.ndarray | None = None) -> list:
    """Escape manoeuvres (inputs (T, nu), rollout (T+1, nx)) that meet the hard rows, stopping
    first, unranked; none without paths. ``extra``: more unit directions (E, 2) to drive."""
    if not len(centres):
        return []
    near = np.argsort(np.hypot(centres[:, 0, 0] - x0[0], centres[:, 0, 1] - x0[1]),
                      kind="stable")
    dirs = directions(x0[:2], centres[near[:NEAREST_PEOPLE]])
    if extra is not None and len(extra):
        dirs = np.vstack([dirs, extra])
    shares = np.repeat(np.asarray(SPEEDS, dtype=float), len(dirs))
    dyn = model.dynamics
    inputs = dyn.direction_inputs(x0, np.tile(dirs, (len(SPEEDS), 1)), shares, model.horizon,
                                  model.dt, model.u_min, model.u_max, model.v_max)
    inputs = clean_inputs(model, x0, inputs[first_distinct(inputs)])  # met twice: once
    xs, us = model.stopped_rollout(x0)
    moves = [(us, xs), *zip(inputs, dyn.rollout(x0, inputs, model.dt), strict=True)]
    ok = feasible(np.stack([x for _, x in moves]))
    found = [m for m, good in zip(moves, ok, strict=True) if good]
    if dyn.has_velocity:  # one that cannot stop at once keeps the part before a hard row
        found += cut_short(model, x0, [m for m, good in zip(moves, ok, strict=True) if not good],
                           feasible)
    return found


def first_distinct(rows: np.ndarray) -> np.ndarray:
    """Indices, ascending, of the first of each set of equal finite rows (N, ...): what
    ``np.sort(np.unique(rows, axis=0, return_index=True)[1])`` gives, a sixth of its cost
    (rows compared as bytes, -0.0 made 0.0 first)."""
    flat = np.ascontiguousarray(rows.reshape(len(rows), -1), dtype=float) + 0.0
    raw, width = flat.tobytes(), flat.shape[1] * flat.itemsize
    seen: dict = {}
    for i in range(len(flat)):
        seen.setdefault(raw[i * width:(i + 1) * width], i)
    return np.fromiter(seen.values(), dtype=int, count=len(seen))


def cut_short(model, x0, moves: list, feasible: Feasible) -> list:
    """Manoeuvres (inputs, rollout) that break a hard row, flown until the latest step from
    which braking keeps them on the rows over the horizon, then braking; none when nothing is
    left to keep."""
    if not moves:
        return []
    us = np.stack([u for u, _ in moves])
    xs = np.stack([x for _, x in moves])
    m, t = us.shape[:2]
    ok = points_ok(x0, xs[:, 1:].reshape(m * t, -1), feasible).reshape(m, t)
    first = np.where(ok.all(axis=1), t, np.argmin(ok, axis=1))  # inputs kept at most
    rows = [i for i, f in enumerate(first.tolist()) for _ in range(f)]
    cuts = [k for f in first.tolist() for k in range(f, 0, -1)]  # latest first
    if not rows:
        return []
    rows, cuts = np.array(rows), np.array(cuts)
    dyn, dt = model.dynamics, model.dt
    x = np.broadcast_to(np.asarray(x0, dtype=float), (len(rows), xs.shape[2])).copy()
    u = np.empty((len(rows), t, us.shape[2]))
    for j in range(t):  # the braking input depends on the state reached
        stop = dyn.stopped_input(x, model.u_min, model.u_max, dt)
        u[:, j] = np.where((j < cuts)[:, None], us[rows, j], stop)
        x = dyn.step(x, u[:, j], dt)
    roll = dyn.rollout(x0, u, dt)
    out, taken = [], set()
    for r, g in enumerate(feasible(roll).tolist()):  # per manoeuvre, its latest good cut
        if g and rows[r] not in taken:
            taken.add(int(rows[r]))
            out.append((u[r], roll[r]))
    return out
