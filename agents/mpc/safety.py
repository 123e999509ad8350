"""Walkers as threats: their paths, the safety score that ranks plans first, and escapes.

The MPC's chance rows are linearized at the previous plan, so a robot on a walker's path sees a
half-plane that points straight back along that path: it retreats, into a wall or a corner, and
its one-second horizon does not show the trap until the walker is on it. Two things here close
that gap:

- ``intrusion``: a plan's safety score [m], the deepest a walker's extrapolated centre comes
  inside ``clearance`` of the plan's positions over the horizon and a look-ahead beyond it
  (the robot assumed to stop at the plan's end: "if I stop there, am I run over?"). Plans are
  ranked by this score first and by their cost only among equally safe ones.
- ``walker_paths``: each walker's centre straight on at a sensed velocity, reflected off the
  walls as people are: a walker into a corner comes back out of it.
- ``escape_inputs``: input sequences that move the robot at full speed along each of a few
  directions (away from each walker, and both ways across its path), for every dynamics. The
  MPC seeds its SQP with the best of them (its linearization then sees the side the robot
  escapes to) and keeps a manoeuvre itself when no solve is as safe (`agents.mpc.escape`).

Pure numpy, one row per candidate.
"""

from __future__ import annotations

import numpy as np

from hmpcc.model.tolerances import DIRECTION_EPS

LOOK_AHEAD = 15  # steps beyond the horizon in which a stopped robot must stay clear
CLEARANCE_MARGIN = 0.1  # [m] beyond D_s, for the walkers' deviation from straight lines
DIRECTIONS = 16  # evenly spaced escape directions tried besides the threat-relative ones
WALKER_RADIUS = 0.25  # [m] a person's assumed radius: where a walker turns at a wall


def clearance(safety_distance: float) -> float:
    """[m] the distance a plan keeps from walkers' centres to score clear: D_s + margin."""
    return float(safety_distance) + CLEARANCE_MARGIN


def extrapolate(means: np.ndarray, look_ahead: int) -> np.ndarray:
    """Walkers' centres (H, T + L, 2) [m]: the predicted means (H, T, 2) for j = 1..T, then on
    at the last predicted velocity for L more steps (constant velocity)."""
    means = np.asarray(means, dtype=float)
    h, t = means.shape[:2]
    if h == 0 or look_ahead <= 0:
        return means
    step = means[:, -1] - means[:, -2] if t > 1 else np.zeros((h, 2))
    extra = means[:, -1:, :] + step[:, None, :] * np.arange(1, look_ahead + 1)[None, :, None]
    return np.concatenate([means, extra], axis=1)


def walker_paths(starts, velocities, steps: int, dt: float, halfplanes=None, pieces=(),
                 radius: float = WALKER_RADIUS) -> np.ndarray:
    """Centres (K, steps, 2) [m] at j = 1..steps of walkers going straight from starts (K, 2)
    [m] at velocities (K, 2) [m/s], reflected as billiard balls, ``radius`` off the walls: the
    boundary ``halfplanes`` = (A (W, 2), b (W,)), A p <= b inside, and the convex obstacle
    ``pieces`` (CCW (V, 2) each). A walker who walks into a corner or onto a wall's end comes
    back out of it, and a robot that waits there for the walker to pass is run over.
    """
    p = np.array(starts, dtype=float).reshape(-1, 2)
    v = np.array(velocities, dtype=float).reshape(-1, 2)
    walls = [] if halfplanes is None else [_inward(*halfplanes, radius)]
    walls += [_outward(piece, radius) for piece in pieces]
    out = np.empty((len(p), steps, 2))
    if not walls:
        return p[:, None, :] + v[:, None, :] * dt * np.arange(1, steps + 1)[None, :, None]
    # all edges at once, to find the (rare) steps where some walker meets a wall
    normals = np.concatenate([n for n, _, _ in walls])
    offsets = np.concatenate([off for _, off, _ in walls])
    sizes = [len(off) for _, off, _ in walls]
    starts_at = np.cumsum([0, *sizes[:-1]])
    inward = np.concatenate([np.full(k, free) for k, (_, _, free) in zip(sizes, walls,
                                                                        strict=True)])
    pieces_idx = [np.arange(a, a + k) for a, k, (_, _, free) in zip(starts_at, sizes, walls,
                                                                   strict=True) if not free]
    vmax = max((len(i) for i in pieces_idx), default=0)
    padded = np.array([np.pad(i, (0, vmax - len(i)), mode="edge") for i in pieces_idx], int)
    # the straight paths first (the same sums as step by step); walls only from the first
    # step at which some walker meets one
    step = np.broadcast_to((v * dt)[:, None, :], (len(p), steps, 2))
    out[:] = np.add.accumulate(np.concatenate([p[:, None], step], axis=1), axis=1)[:, 1:]
    s = out @ normals.T - offsets  # (K, steps, E) [m] beyond each edge line
    hit = (s[..., inward] > 0.0).any(axis=(0, 2))
    if len(padded):
        hit |= (s[..., padded] < 0.0).all(axis=3).any(axis=(0, 2))
    if not hit.any():
        return out
    first = int(np.argmax(hit))
    p = out[:, first - 1].copy() if first else p
    for j in range(first, steps):
        p = p + v * dt
        _reflect(p, v, walls)
        out[:, j] = p
    return out


def _reflect(p: np.ndarray, v: np.ndarray, walls) -> None:
    """Reflect, in place, the walkers (K, 2) that are beyond a wall, wall set by wall set."""
    for n, off, inside_is_free in walls:
        s = p @ n.T - off  # (K, E) [m] beyond each edge line (grown by the radius)
        hit = (s > 0.0).any(axis=1) if inside_is_free else (s < 0.0).all(axis=1)
        for i in np.flatnonzero(hit).tolist():
            e = int(np.argmax(s[i]))  # the edge crossed (the shallowest, for a piece)
            depth = s[i, e] if inside_is_free else -s[i, e]
            sign = -1.0 if inside_is_free else 1.0
            p[i] += sign * 2.0 * depth * n[e]
            v[i] -= 2.0 * float(n[e] @ v[i]) * n[e]


def _inward(a, b, radius):
    """Unit edge normals (W, 2) and offsets (W,) of half-planes A p <= b shrunk by radius."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    norm = np.hypot(a[:, 0], a[:, 1])
    return a / norm[:, None], b / norm - radius, True


def _outward(piece, radius):
    """Unit outward normals (V, 2) and offsets (V,) of a CCW convex piece grown by radius."""
    v = np.asarray(piece, dtype=float).reshape(-1, 2)
    e = np.roll(v, -1, axis=0) - v
    length = np.maximum(np.hypot(e[:, 0], e[:, 1]), DIRECTION_EPS)
    n = np.column_stack([e[:, 1], -e[:, 0]]) / length[:, None]
    return n, np.einsum("ij,ij->i", n, v) + radius, False


def intrusion(positions: np.ndarray, centres: np.ndarray, clearance: float) -> np.ndarray:
    """Safety score [m] of plans: max over walkers and steps of (clearance - distance)+.

    positions: (N, T, 2) [m] planned p^1..p^T of N plans (or (T, 2) for one);
    centres:   (H, T + L, 2) [m] walkers' centres at j = 1..T+L; steps beyond T compare with
               the plan's last position. Returns (N,) (or a float), 0 for a clear plan.
    """
    pos = np.asarray(positions, dtype=float)
    single = pos.ndim == 2
    pos = pos[None] if single else pos
    n, t = pos.shape[:2]
    if len(centres) == 0:
        out = np.zeros(n)
    else:
        tl = centres.shape[1]
        full = np.concatenate([pos, np.repeat(pos[:, -1:], tl - t, axis=1)], axis=1)  # (N, TL, 2)
        d = np.hypot(full[:, None, :, 0] - centres[None, :, :, 0],
                     full[:, None, :, 1] - centres[None, :, :, 1])  # (N, H, TL)
        out = np.maximum(clearance - d, 0.0).max(axis=(1, 2))
    return float(out[0]) if single else out


def escape_directions(p0: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Unit directions (D, 2): away from each walker's nearest approach and both ways across
    its path, then ``DIRECTIONS`` evenly spaced ones (walls decide which of them are open)."""
    dirs = []
    for c in centres:
        d = np.hypot(c[:, 0] - p0[0], c[:, 1] - p0[1])
        k = int(np.argmin(d))
        away = p0 - c[k]
        vel = c[min(k + 1, len(c) - 1)] - c[max(k - 1, 0)]
        for v in (away, np.array([-vel[1], vel[0]]), np.array([vel[1], -vel[0]])):
            norm = float(np.hypot(*v))
            if norm > DIRECTION_EPS:
                dirs.append(v / norm)
    ang = 2.0 * np.pi * np.arange(DIRECTIONS) / DIRECTIONS
    dirs.extend(np.column_stack([np.cos(ang), np.sin(ang)]))
    return np.asarray(dirs, dtype=float)


def escape_inputs(name: str, x0, directions, horizon: int, dt: float, u_min, u_max,
                  v_max: float) -> np.ndarray:
    """Inputs (D, T, nu) that drive a robot from x0 along each direction (D, 2) at full speed.

    single_integrator: the velocity itself; double_integrator: accelerate toward the velocity
    (per-axis speed limit v_max); unicycle: turn toward the direction, or its opposite when
    reversing is the shorter turn, and drive at a speed that grows as the heading lines up.
    """
    dirs = np.asarray(directions, dtype=float)
    lo, hi = np.asarray(u_min, dtype=float), np.asarray(u_max, dtype=float)
    n = len(dirs)
    if name == "single_integrator":
        speed = float(np.min(np.abs(np.concatenate([lo, hi]))))
        u = np.clip(dirs * speed, lo, hi)
        return np.repeat(u[:, None, :], horizon, axis=1)
    if name == "double_integrator":
        target = dirs * v_max
        vel = np.broadcast_to(np.asarray(x0, dtype=float)[2:4], (n, 2)).copy()
        out = np.empty((n, horizon, 2))
        for k in range(horizon):
            out[:, k] = np.clip((target - vel) / dt, lo, hi)
            vel = vel + out[:, k] * dt
        return out
    if name == "unicycle":
        return _unicycle_escape(np.asarray(x0, dtype=float), dirs, horizon, dt, lo, hi)
    raise ValueError(f"no escape manoeuvre for dynamics {name!r}")


def _unicycle_escape(x0, dirs, horizon, dt, lo, hi) -> np.ndarray:
    n = len(dirs)
    goal = np.arctan2(dirs[:, 1], dirs[:, 0])
    err = np.angle(np.exp(1j * (goal - x0[2])))
    reverse = np.abs(err) > 0.5 * np.pi  # backing up turns less
    sign = np.where(reverse, -1.0, 1.0)
    heading = goal + np.where(reverse, np.pi, 0.0)
    speed = np.where(reverse, -lo[0], hi[0])
    theta = np.full(n, x0[2])
    out = np.empty((n, horizon, 2))
    for k in range(horizon):
        e = np.angle(np.exp(1j * (heading - theta)))
        w = np.clip(e / dt, lo[1], hi[1])
        line_up = np.maximum(np.cos(e), 0.0)
        out[:, k, 0] = np.clip(sign * speed * line_up, lo[0], hi[0])
        out[:, k, 1] = w
        theta = theta + w * dt
    return out
