"""Walkers as threats: their paths, the safety score that ranks plans first, and escapes.

The MPC's chance rows are linearized at the previous plan, so a robot on a walker's path sees a
half-plane that points straight back along that path: it retreats, into a wall or a corner, and
its one-second horizon does not show the trap until the walker is on it. What is here closes
that gap:

- ``intrusion``: a plan's safety score [m], the deepest a walker's extrapolated centre comes
  inside ``clearance`` of the plan's positions over the horizon and a look-ahead beyond it
  (the robot assumed to stop at the plan's end, or to brake from there: "if I stop there, am
  I run over?"). Plans are ranked by this score first and by their cost only among equally
  safe ones. Clearance, look-ahead and the walkers' turned headings (`clearance`,
  `look_ahead`, `fan`) grow as the risk level gets stricter than the paper's.
- ``brake_tail``: where a robot with momentum, which cannot stop at once, comes to rest
  braking from its plan's end: the positions its score holds it at.
- ``carry_on``: a plan's positions carried on past its end at its last velocity until a hard
  row stops it, the score's tie-break for a robot with momentum.
- ``walker_paths``: each walker's centre straight on at a sensed velocity, reflected off the
  walls as people are: a walker into a corner comes back out of it.
- ``escape_inputs``: input sequences that move the robot at full speed along each of a few
  directions (away from each walker, and both ways across its path), for every dynamics. The
  MPC seeds its SQP with the best of them (its linearization then sees the side the robot
  escapes to) and keeps a manoeuvre itself when no solve is as safe (`agents.mpc.escape`).

Pure numpy, one row per candidate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hmpcc.model.tolerances import DIRECTION_EPS

LOOK_AHEAD = 15  # steps beyond the horizon in which a stopped robot must stay clear (alpha 0.1)
CLEARANCE_MARGIN = 0.1  # [m] beyond D_s, for the walkers' deviation from straight lines
DIRECTIONS = 16  # evenly spaced escape directions tried besides the threat-relative ones
SPEEDS = (1.0, 0.5)  # escape speeds, as shares of full speed: near a wall or a neighbour only
#                      a slower manoeuvre may meet the hard rows
PAPER_ALPHA = 0.1  # the paper's risk level: the score below is for it, and grows stricter
MARGIN_PER_DECADE = 0.1  # [m] more clearance per decade of alpha below PAPER_ALPHA
FAN_PER_DECADE = 0.3  # [rad] walkers' headings turned this much further both ways, per decade
LOOK_AHEAD_PER_DECADE = 5  # steps of look-ahead more per decade
TURN_FIRST = 0.35  # [rad] a unicycle's turn-first variant drives only once this lined up
WALKER_RADIUS = 0.25  # [m] a person's assumed radius: where a walker turns at a wall


def strictness(alpha: float) -> float:
    """Decades of risk level below the paper's: 0 at alpha = 0.1, 1 at 0.01 (never below 0)."""
    return max(0.0, float(np.log10(PAPER_ALPHA / float(alpha))))


def clearance(safety_distance: float, alpha: float = PAPER_ALPHA) -> float:
    """[m] the distance a plan keeps from walkers' centres to score clear: D_s + a margin that
    grows as the risk level alpha gets stricter (0.6 m at alpha 0.1 and D_s 0.5 m, 0.7 at 0.01)."""
    margin = CLEARANCE_MARGIN + MARGIN_PER_DECADE * strictness(alpha)
    return float(safety_distance) + margin


def look_ahead(alpha: float) -> int:
    """Steps beyond the horizon in which a robot stopped at its plan's end must stay clear:
    LOOK_AHEAD at the paper's risk level, LOOK_AHEAD_PER_DECADE more per decade of alpha below
    it (15 at 0.1, 20 at 0.01: a stricter robot sees a walker coming half a second earlier)."""
    return LOOK_AHEAD + int(round(LOOK_AHEAD_PER_DECADE * strictness(alpha)))


def fan(alpha: float) -> float:
    """[rad] how far both ways the score also turns each walker's predicted heading: none at
    the paper's risk level, 0.3 rad at alpha 0.01 (people turn: set C's walkers by about
    0.3 rad in a second). With `clearance`, a smaller alpha can only call more plans unsafe."""
    return FAN_PER_DECADE * strictness(alpha)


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


@dataclass(frozen=True, slots=True, eq=False)
class Walls:
    """The walls walkers turn at, grown by their radius, as one edge table.

    normals (E, 2) unit, offsets (E,) [m]: s = n' p - off > 0 beyond a boundary edge, < 0 on
    every edge of a piece inside its outline grown by the radius; sets: (first edge, end,
    inside_is_free) per wall set (the boundary's B edges first, then each piece); boundary: B;
    piece_starts (P,): where each piece's edges start, counted from B; starts, edges (E - B, 2)
    [m]: each piece edge's own start and vector (the piece not grown), length2 (E - B,)
    [m^2] its squared length; edge_piece (E - B,): its piece; radius [m]; circles
    (C, 3) [m]: [cx, cy, radius + the walker's] of the round obstacles. A piece grown by the
    radius is round at its corners (every point within the radius of it), as the world's walls
    are. Build it with `walls_of` once per set of obstacles.
    """

    normals: np.ndarray
    offsets: np.ndarray
    sets: tuple[tuple[int, int, bool], ...]
    boundary: int
    piece_starts: np.ndarray
    starts: np.ndarray
    edges: np.ndarray
    length2: np.ndarray
    edge_piece: np.ndarray
    radius: float
    circles: np.ndarray


def walls_of(halfplanes=None, pieces=(), radius: float = WALKER_RADIUS,
             circles=None) -> Walls | None:
    """The `Walls` of the boundary ``halfplanes`` (A, b), convex ``pieces`` and round
    obstacles ``circles`` ((C, 3) [cx, cy, r], or None), or None when there is none."""
    circles = np.zeros((0, 3)) if circles is None else np.array(circles, dtype=float)
    circles = circles.reshape(-1, 3)
    sets = [] if halfplanes is None else [_inward(*halfplanes, radius)]
    sets += [_outward(piece, radius) for piece in pieces]
    if not sets and not len(circles):
        return None
    sizes = [len(off) for _, off, _ in sets]
    ends = np.cumsum(sizes).tolist()
    bounds = tuple((end - k, end, free) for end, k, (_, _, free) in zip(ends, sizes, sets,
                                                                        strict=True))
    boundary = 0 if halfplanes is None else sizes[0]
    corners = [np.asarray(piece, dtype=float).reshape(-1, 2) for piece in pieces]
    starts = np.concatenate(corners) if corners else np.zeros((0, 2))
    edges = (np.concatenate([np.roll(c, -1, axis=0) for c in corners]) if corners
             else np.zeros((0, 2))) - starts
    grown = circles.copy()
    grown[:, 2] += radius
    return Walls(
        normals=np.concatenate([n for n, _, _ in sets]) if sets else np.zeros((0, 2)),
        offsets=np.concatenate([off for _, off, _ in sets]) if sets else np.zeros(0),
        sets=bounds,
        boundary=boundary,
        piece_starts=np.array([a - boundary for a, _, free in bounds if not free], dtype=int),
        starts=starts,
        edges=edges,
        length2=np.maximum(edges[:, 0] * edges[:, 0] + edges[:, 1] * edges[:, 1],
                           DIRECTION_EPS**2),
        edge_piece=np.repeat(np.arange(len(corners)), [len(c) for c in corners]).astype(int),
        radius=float(radius),
        circles=grown,
    )


def walker_paths(starts, velocities, steps: int, dt: float, halfplanes=None, pieces=(),
                 radius: float = WALKER_RADIUS, walls: Walls | None = None) -> np.ndarray:
    """Centres (K, steps, 2) [m] at j = 1..steps of walkers going straight from starts (K, 2)
    [m] at velocities (K, 2) [m/s], reflected as billiard balls, ``radius`` off the walls: the
    boundary ``halfplanes`` = (A (W, 2), b (W,)), A p <= b inside, and the convex obstacle
    ``pieces`` (CCW (V, 2) each), or ``walls`` (`walls_of` them and the round obstacles,
    cached by the caller). A walker who walks into a corner or onto a wall's end comes back
    out of it, and a robot that waits there for the walker to pass is run over.
    """
    p = np.array(starts, dtype=float).reshape(-1, 2)
    v = np.array(velocities, dtype=float).reshape(-1, 2)
    if not len(p):
        return np.zeros((0, steps, 2))
    if walls is None:
        walls = walls_of(halfplanes, pieces, radius)
    if walls is None:
        return p[:, None, :] + v[:, None, :] * dt * np.arange(1, steps + 1)[None, :, None]
    # Straight on, then per walker from the first step beyond a wall: reflect there and go
    # straight on again (the same sums as step by step: leading zeros add nothing).
    k, j = len(p), np.arange(steps)
    moves = np.empty((k, steps + 1, 2))
    moves[:, 0], moves[:, 1:] = p, (v * dt)[:, None]
    out = np.add.accumulate(moves, axis=1)[:, 1:]
    first = _first_beyond(out, walls, None)
    rows = np.flatnonzero(first < steps)
    while len(rows):
        at = first[rows]
        q, w = out[rows, at], v[rows]
        _reflect(q, w, walls)
        v[rows] = w
        after = j[None, :] > at[:, None]  # (R, steps)
        moves = np.where(after[..., None], (w * dt)[:, None], 0.0)
        moves[np.arange(len(rows)), at] = q
        out[rows] = np.where((after | (j[None] == at[:, None]))[..., None],
                             np.add.accumulate(moves, axis=1), out[rows])
        first[rows] = _first_beyond(out[rows], walls, after)
        rows = rows[first[rows] < steps]
    return out


def _depths(points: np.ndarray, walls: Walls) -> np.ndarray:
    """s (..., E) = n' p - off [m] of points (..., 2) for every wall edge (elementwise, so a
    point's numbers do not depend on how many are computed with it)."""
    n = walls.normals
    return points[..., 0:1] * n[:, 0] + points[..., 1:2] * n[:, 1] - walls.offsets


def _gap(points: np.ndarray, piece: np.ndarray, walls: Walls):
    """Distance d (M,) [m] from points (M, 2) outside their pieces (M,) to the nearest point of
    the piece (not grown), and the vector (dx, dy) (M,) from that point to them (elementwise)."""
    a, e = walls.starts, walls.edges
    px, py = points[:, 0:1] - a[:, 0], points[:, 1:2] - a[:, 1]  # (M, edges)
    t = np.clip((px * e[:, 0] + py * e[:, 1]) / walls.length2, 0.0, 1.0)
    dx, dy = px - t * e[:, 0], py - t * e[:, 1]
    d2 = np.where(walls.edge_piece == piece[:, None], dx * dx + dy * dy, np.inf)
    rows, k = np.arange(len(points)), np.argmin(d2, axis=1)
    dx, dy = dx[rows, k], dy[rows, k]
    return np.hypot(dx, dy), dx, dy


def _in_pieces(points: np.ndarray, deepest: np.ndarray, walls: Walls, first: int = 0):
    """(..., P) whether points (..., 2) are within the walker's radius of the pieces first ..
    first + P - 1, given ``deepest`` (..., P): the largest s of each point over each piece's
    edges (elementwise); and where a piece's round corners were looked at (the index arrays
    of ``np.nonzero``: points past the piece itself, inside its grown outline) with the
    `_gap` of each of those points from its piece."""
    inside = deepest < 0.0  # inside the grown outline; only past the piece itself
    corner = np.nonzero(inside & (deepest > -walls.radius))  # can its corners be round there
    if not len(corner[0]):
        return inside, corner, (np.zeros(0),) * 3
    gap = _gap(points[corner[:-1]], corner[-1] + first, walls)
    inside[corner] = gap[0] < walls.radius
    return inside, corner, gap


def _beyond(points: np.ndarray, s: np.ndarray, walls: Walls) -> np.ndarray:
    """(...) whether each point (..., 2) is beyond some wall, given s (..., E) = n' p - off:
    past a boundary edge, within the walker's radius of a piece or of a round obstacle."""
    b = walls.boundary
    hit = s[..., :b].max(axis=-1) > 0.0 if b else np.zeros(points.shape[:-1], dtype=bool)
    if len(walls.piece_starts):
        deepest = np.maximum.reduceat(s[..., b:], walls.piece_starts, axis=-1)  # (..., P)
        hit |= _in_pieces(points, deepest, walls)[0].any(axis=-1)
    if len(walls.circles):
        c = walls.circles
        dx, dy = points[..., 0:1] - c[:, 0], points[..., 1:2] - c[:, 1]
        hit |= (dx * dx + dy * dy < c[:, 2] * c[:, 2]).any(axis=-1)
    return hit


def _first_beyond(paths: np.ndarray, walls: Walls, where: np.ndarray | None) -> np.ndarray:
    """(K,) the first step of each path (K, S, 2) beyond a wall among the steps ``where``
    (K, S) looks at (None: all), S if none."""
    hit = _beyond(paths, _depths(paths, walls), walls)
    if where is not None:
        hit &= where
    return np.where(hit.any(axis=1), np.argmax(hit, axis=1), hit.shape[1])


def _bounce(p: np.ndarray, v: np.ndarray, n: np.ndarray, depth: float) -> None:
    """Mirror a walker (2,) ``depth`` [m] past a wall with unit normal n (into the free side)
    back out of it, and its velocity (2,), in place."""
    p += 2.0 * depth * n
    v -= 2.0 * float(n @ v) * n


def _reflect(p: np.ndarray, v: np.ndarray, walls: Walls) -> None:
    """Reflect, in place, the walkers (K, 2) that are beyond a wall, wall set by wall set (the
    round obstacles last): off the edge crossed, or off the nearest point of a piece (a round
    corner), or radially off a round obstacle."""
    s = _depths(p, walls)  # (K, E)
    # the boundary's set (if any) comes first: the pieces are numbered from the set after it
    for piece, (lo, hi, inside_is_free) in enumerate(walls.sets,
                                                     start=-1 if walls.boundary else 0):
        sk = s[:, lo:hi]
        deepest = sk.max(axis=1)
        hit = deepest > 0.0 if inside_is_free else deepest < 0.0
        if not hit.any():
            continue
        past = {}  # walker -> its gap from the piece, when past the piece itself
        if not inside_is_free:  # inside the grown outline: off its round corners?
            inside, corner, (d, dx, dy) = _in_pieces(p, deepest[:, None], walls, piece)
            hit = inside[:, 0]
            past = {i: j for j, i in enumerate(corner[0].tolist())}
        n = walls.normals[lo:hi]
        for i in np.flatnonzero(hit).tolist():
            j = past.get(i)
            if j is not None and d[j] > DIRECTION_EPS:  # off the nearest point of the piece
                _bounce(p[i], v[i], np.array([dx[j], dy[j]]) / d[j], walls.radius - d[j])
                continue
            e = int(np.argmax(sk[i]))  # the edge crossed (the shallowest, for a piece)
            _bounce(p[i], v[i], -n[e] if inside_is_free else n[e],
                    sk[i, e] if inside_is_free else -sk[i, e])
        s = _depths(p, walls)  # the walkers moved: the next sets see them
    for cx, cy, r in walls.circles.tolist():
        dx, dy = p[:, 0] - cx, p[:, 1] - cy
        for i in np.flatnonzero(dx * dx + dy * dy < r * r).tolist():
            d = float(np.hypot(dx[i], dy[i]))
            if d > DIRECTION_EPS:
                _bounce(p[i], v[i], np.array([dx[i], dy[i]]) / d, r - d)
            else:
                v[i] = -v[i]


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


def points_ok(x0, points: np.ndarray, feasible) -> np.ndarray:
    """(M,) bool: which points (M, 2) [m] or states (M, nx) meet the hard rows as reached from
    the state x0 (nx,), one step each (``feasible`` as for `escape.manoeuvres`)."""
    x0 = np.asarray(x0, dtype=float)
    probe = np.zeros((len(points), 2, len(x0)))
    probe[:, 0] = x0
    probe[:, 1, :points.shape[1]] = points
    return feasible(probe)


def _held_before_rows(x0, ahead: np.ndarray, ends: np.ndarray, feasible) -> np.ndarray:
    """ahead (N, L, 2) [m] held, in place, at the last point before the first one that breaks
    a hard row (at ``ends`` (N, 2), the plans' last positions, if that is the first)."""
    n, steps = ahead.shape[:2]
    if steps == 0:
        return ahead
    ok = points_ok(x0, ahead.reshape(-1, 2), feasible).reshape(n, steps)
    for i in np.flatnonzero(~ok.all(axis=1)).tolist():
        first = int(np.argmin(ok[i]))
        ahead[i, first:] = ahead[i, first - 1] if first else ends[i]
    return ahead


def carry_on(states: np.ndarray, steps: int, feasible) -> np.ndarray:
    """Positions (steps, 2) [m] of a robot carrying on past its plan's end at the plan's last
    step's velocity, held at the last point that meets the hard rows once one does not (a
    robot running into a wall or a corner stops there). states: the plan's rollout (T+1, nx);
    ``feasible``: (N, T'+1, nx) rollouts -> (N,) bool, as for `escape.manoeuvres`."""
    states = np.asarray(states, dtype=float)
    if steps <= 0:
        return np.zeros((0, 2))
    step = states[-1, :2] - states[-2, :2]
    ahead = states[-1, :2] + step * np.arange(1, steps + 1)[:, None]
    return _held_before_rows(states[0], ahead[None], states[None, -1, :2], feasible)[0]


def brake_tail(model, states: np.ndarray, steps: int, feasible) -> np.ndarray:
    """Positions (steps, 2) [m] of a robot with momentum (a double integrator) braking as hard
    as its bounds allow from its plan's end, held at the last point that meets the hard rows
    once one does not: where such a robot held at its plan's end really is, since it cannot
    stop at once (from 1.5 m/s at 1.5 m/s², 0.75 m further on). states: the plan's rollout
    (T+1, 4), or N of them from the same x^0 (N, T+1, 4) -> (N, steps, 2); ``feasible`` as
    for `carry_on`."""
    states = np.asarray(states, dtype=float)
    single = states.ndim == 2
    states = states[None] if single else states
    dt = model.dt
    ahead = np.empty((len(states), max(steps, 0), 2))
    p, v = states[:, -1, :2].copy(), states[:, -1, 2:4].copy()
    for k in range(steps):  # the braking input depends on the velocity reached
        p = p + v * dt
        v = v + np.minimum(np.maximum(-v / dt, model.u_min), model.u_max) * dt
        ahead[:, k] = p
    ahead = _held_before_rows(states[0, 0], ahead, states[:, -1, :2], feasible)
    return ahead[0] if single else ahead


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
                  v_max: float, speeds=(1.0,)) -> np.ndarray:
    """Inputs (S * D', T, nu) that drive a robot from x0 along each direction (D, 2) at each
    share of full speed in ``speeds``, speed by speed.

    single_integrator: the velocity itself; double_integrator: accelerate toward the velocity
    (per-axis speed limit v_max); unicycle: turn toward the direction, or its opposite when
    reversing is the shorter turn, and drive at a speed that grows as the heading lines up,
    then (D' = 2 D) the same turning on the spot first, driving only once within TURN_FIRST
    (a unicycle facing a wall can only turn).
    """
    dirs = np.asarray(directions, dtype=float).reshape(-1, 2)
    lo, hi = np.asarray(u_min, dtype=float), np.asarray(u_max, dtype=float)
    n, shares = len(dirs), np.repeat(np.asarray(speeds, dtype=float), len(dirs))
    dirs = np.tile(dirs, (len(speeds), 1))
    if name == "single_integrator":
        speed = shares * float(np.min(np.abs(np.concatenate([lo, hi]))))
        u = np.clip(dirs * speed[:, None], lo, hi)
        return np.repeat(u[:, None, :], horizon, axis=1)
    if name == "double_integrator":
        target = dirs * (shares * v_max)[:, None]
        vel = np.broadcast_to(np.asarray(x0, dtype=float)[2:4], (len(dirs), 2)).copy()
        out = np.empty((len(dirs), horizon, 2))
        for k in range(horizon):
            out[:, k] = np.clip((target - vel) / dt, lo, hi)
            vel = vel + out[:, k] * dt
        return out
    if name == "unicycle":
        # per speed: the n plain manoeuvres, then their n turn-first variants
        k = np.arange(2 * len(dirs))
        speed_block, first = k // (2 * n), (k // n) % 2 == 1
        rows = speed_block * n + k % n  # the direction and share of output row k
        return _unicycle_escape(np.asarray(x0, dtype=float), dirs[rows], shares[rows], first,
                                horizon, dt, lo, hi)
    raise ValueError(f"no escape manoeuvre for dynamics {name!r}")


def _unicycle_escape(x0, dirs, shares, turn_first, horizon, dt, lo, hi) -> np.ndarray:
    n = len(dirs)
    goal = np.arctan2(dirs[:, 1], dirs[:, 0])
    err = np.angle(np.exp(1j * (goal - x0[2])))
    reverse = np.abs(err) > 0.5 * np.pi  # backing up turns less
    sign = np.where(reverse, -1.0, 1.0)
    heading = goal + np.where(reverse, np.pi, 0.0)
    speed = shares * np.where(reverse, -lo[0], hi[0])
    theta = np.full(n, x0[2])
    out = np.empty((n, horizon, 2))
    for k in range(horizon):
        e = np.angle(np.exp(1j * (heading - theta)))
        w = np.clip(e / dt, lo[1], hi[1])
        line_up = np.where(turn_first & (np.abs(e) >= TURN_FIRST), 0.0, np.maximum(np.cos(e), 0.0))
        out[:, k, 0] = np.clip(sign * speed * line_up, lo[0], hi[0])
        out[:, k, 1] = w
        theta = theta + w * dt
    return out
