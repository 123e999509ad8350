"""Reactive pedestrians (`humans.model = "social_force"`): the social force model.

Each pedestrian i accelerates as (Helbing & Molnár, "Social force model for pedestrian
dynamics", Phys. Rev. E 51, 1995)

    dv_i/dt = (v0 e_i − v_i) / τ  +  Σ_j f_ij  +  Σ_B f_iB,      |v_i| ≤ 1.3 v0

- driving term: desired speed v0 = `humans.speed` towards the current goal e_i, relaxation
  time τ = 0.5 s (Helbing & Molnár);
- other pedestrians and, with `react_to_robots`, the robots (as pedestrians that do not yield):
  the interaction of Moussaïd, Helbing, Garnier, Johansson, Combe, Theraulaz, "Experimental
  study of the behavioural mechanisms underlying self-organization in human crowds", Proc. R.
  Soc. B 276, 2009: with e_ij the unit vector from i to j and d_ij their centre distance,
  D = λ (v_i − v_j) + e_ij, t = D/|D|, n the left normal of t, θ the signed angle from t to
  e_ij, B = γ |D|,

      f_ij = −A exp(−d_ij / B) [ exp(−(n' B θ)²) t + K exp(−(n B θ)²) n ],   K = sign(θ)

  A = 4.5 m/s², γ = 0.35, n = 2, n' = 3, λ = 2 (their fitted values).  θ = 0 exactly (a
  perfectly head-on meeting, which only a constructed start has) takes K = +1: both sides turn
  right, as the paper's pedestrians mostly do;
- walls, obstacles and circles: the repulsive potential of Helbing & Molnár,
  f_iB = (U0 / R) exp(−d_iB / R) n_iB from the nearest point of each border B (each boundary
  edge, each obstacle, each circle), U0 = 10 m²/s², R = 0.2 m, d_iB the centre's distance.

Integrated with semi-implicit Euler in substeps of at most 0.1 s.  A step that would leave the
walkable space (the boundary shrunk and obstacles grown by the radius) slides along the wall or
stops, so nobody ever stands inside an obstacle.  Goals come from the model's own random stream
(`STREAM_SOCIAL_FORCE`): uniform over the walkable space and in straight sight of the
pedestrian (the model has no path planner, so a goal behind a wall would pin it to the wall); a
new goal when within GOAL_REACHED of it, or when it has not got there in GOAL_PATIENCE times
the walking time (a doorway blocked by a standing robot does not hold anyone for ever).
"""

from __future__ import annotations

import math

import numpy as np
import shapely

from hmpcc.contract.scenario import HumansConfig
from hmpcc.model.geometry import Environment
from world.humans.base import walkable_space

TAU = 0.5  # [s] relaxation time (Helbing & Molnár 1995)
MAX_SPEED_FACTOR = 1.3  # |v| <= 1.3 v0 (Helbing & Molnár 1995)
A = 4.5  # [m/s^2] interaction strength (Moussaïd et al. 2009)
GAMMA = 0.35  # interaction range per |D| (Moussaïd et al. 2009)
N_ANGLE = 2.0  # n: angular width of the sideways term (Moussaïd et al. 2009)
N_PRIME = 3.0  # n': angular width of the slowing term (Moussaïd et al. 2009)
LAMBDA = 2.0  # [s] weight of the relative velocity in D (Moussaïd et al. 2009)
U0 = 10.0  # [m^2/s^2] wall potential strength (Helbing & Molnár 1995)
R_WALL = 0.2  # [m] wall potential range (Helbing & Molnár 1995)
WALL_REACH = 2.0  # [m] walls further than this push less than 2e-3 m/s^2: left out
MAX_SUBSTEP = 0.1  # [s]
GOAL_REACHED = 0.5  # [m]
GOAL_PATIENCE = 3.0  # a goal is given up after this times its straight walking time, + 10 s
GOAL_MIN_DISTANCE = 1.0  # [m] a new goal is at least this far (no standing still)
GOAL_MARGIN = 0.1  # [m] goals keep this more than the radius from walls
GOAL_TRIES = 1000
EPS = 1e-9


def interaction(xy_i, v_i, xy_j, v_j) -> np.ndarray:
    """Σ_j f_ij (Moussaïd et al. 2009) on each i: (I, 2) [m/s^2].

    xy_i, v_i: (I, 2) [m], [m/s]; xy_j, v_j: (J, 2); pairs closer than EPS (i itself) are left
    out.
    """
    out = np.zeros((len(xy_i), 2))
    if len(xy_i) == 0 or len(xy_j) == 0:
        return out
    rel = xy_j[None, :, :] - xy_i[:, None, :]  # (I, J, 2) from i to j
    d = np.linalg.norm(rel, axis=2)
    valid = d > EPS
    e = rel / np.where(valid, d, 1.0)[..., None]
    D = LAMBDA * (v_i[:, None, :] - v_j[None, :, :]) + e
    D_len = np.maximum(np.linalg.norm(D, axis=2), EPS)
    t = D / D_len[..., None]
    n = np.stack([-t[..., 1], t[..., 0]], axis=2)  # left normal of t
    theta = np.arctan2(t[..., 0] * e[..., 1] - t[..., 1] * e[..., 0],
                       np.einsum("ijk,ijk->ij", t, e))  # signed angle from t to e
    K = np.where(theta >= 0.0, 1.0, -1.0)
    B = GAMMA * D_len
    base = -A * np.exp(-d / B)
    f = base[..., None] * (np.exp(-(N_PRIME * B * theta) ** 2)[..., None] * t
                           + (K * np.exp(-(N_ANGLE * B * theta) ** 2))[..., None] * n)
    return np.where(valid[..., None], f, 0.0).sum(axis=1)


class SocialForceCrowd:
    """ids: (H,) int; xy: (H, 2) [m]; heading: (H,) [rad]; vel: (H, 2) [m/s]; goals (H, 2) [m]."""

    def __init__(self, cfg: HumansConfig, env: Environment, rng: np.random.Generator):
        init = np.asarray(cfg.initial if cfg.initial is not None else [], float).reshape(-1, 3)
        self.ids = np.arange(len(init), dtype=int)
        self.xy = init[:, :2].copy()
        self.heading = init[:, 2].copy()
        self.vel = np.zeros_like(self.xy)  # everyone starts at rest
        self.speed = float(cfg.speed)
        self.radius = float(cfg.radius)
        self.react_to_robots = bool(cfg.react_to_robots)
        self._rng = rng
        self._walkable = walkable_space(env, self.radius)
        shapely.prepare(self._walkable)
        self._goal_space = walkable_space(env, self.radius + GOAL_MARGIN)
        if self._goal_space.is_empty:
            self._goal_space = self._walkable
        shapely.prepare(self._goal_space)
        self._edges = self._borders(env)
        self._circles = env.circles.copy()
        self._last_robots: np.ndarray | None = None
        self.time = 0.0  # [s]
        self.goals = np.zeros_like(self.xy)
        self._deadline = np.zeros(len(self.ids))
        for h in range(len(self.ids)):
            self._new_goal(h)

    @staticmethod
    def _borders(env: Environment) -> np.ndarray:
        """Shapely geometries: each boundary edge and each obstacle (pieces merged)."""
        ring = np.asarray(env.boundary_xy, float)
        closed = np.vstack([ring, ring[:1]])
        edges = [shapely.LineString(closed[k:k + 2]) for k in range(len(ring))]
        if env.obstacle_pieces:
            merged = shapely.union_all([shapely.Polygon(p) for p in env.obstacle_pieces])
            edges += [g.exterior for g in shapely.get_parts(merged)]
        return np.array(edges, dtype=object)

    # -- goals --------------------------------------------------------------------------------

    def _new_goal(self, h: int) -> None:
        """Draw pedestrian h's next goal (uniform, in sight, not too near) and its deadline."""
        lo, hi = np.array(self._goal_space.bounds[:2]), np.array(self._goal_space.bounds[2:])
        here = self.xy[h]
        fallback = None
        for _ in range(GOAL_TRIES):
            g = self._rng.uniform(lo, hi)
            if not shapely.contains_xy(self._goal_space, g[0], g[1]):
                continue
            if fallback is None:
                fallback = g
            if np.hypot(*(g - here)) < GOAL_MIN_DISTANCE:
                continue
            if self._walkable.covers(shapely.LineString([here, g])):
                break
        else:
            g = fallback if fallback is not None else here.copy()
        self.goals[h] = g
        walk = np.hypot(*(g - here)) / max(self.speed, 0.1)
        self._deadline[h] = self.time + GOAL_PATIENCE * walk + 10.0

    def send_to(self, h: int, goal, patience: float = math.inf) -> None:
        """Give pedestrian h (a row) the goal (2,) [m], kept for `patience` [s] unless reached."""
        self.goals[h] = np.asarray(goal, float)
        self._deadline[h] = self.time + patience

    # -- forces -------------------------------------------------------------------------------

    def _wall_force(self, xy: np.ndarray) -> np.ndarray:
        """Σ_B f_iB (Helbing & Molnár 1995): (H, 2) [m/s^2]."""
        out = np.zeros_like(xy)
        points = shapely.points(xy)
        if len(self._edges):
            near = shapely.get_coordinates(
                shapely.shortest_line(self._edges[:, None], points[None, :])).reshape(
                len(self._edges), len(xy), 2, 2)[:, :, 0, :]  # (B, H, 2) nearest border point
            r = xy[None] - near
            d = np.linalg.norm(r, axis=2)
            use = (d > EPS) & (d < WALL_REACH)
            mag = np.where(use, U0 / R_WALL * np.exp(-d / R_WALL) / np.maximum(d, EPS), 0.0)
            out += (mag[..., None] * r).sum(axis=0)
        if len(self._circles):
            r = xy[:, None, :] - self._circles[None, :, :2]
            dc = np.linalg.norm(r, axis=2)
            d = dc - self._circles[None, :, 2]
            use = (dc > EPS) & (d < WALL_REACH)
            mag = np.where(use, U0 / R_WALL * np.exp(-np.maximum(d, 0.0) / R_WALL)
                           / np.maximum(dc, EPS), 0.0)
            out += (mag[..., None] * r).sum(axis=1)
        return out

    def _robot_velocities(self, robot_xy: np.ndarray, dt: float) -> np.ndarray:
        """(N, 2) [m/s] from the robots' last displacement (0 when the team changed)."""
        last = self._last_robots
        if last is None or last.shape != robot_xy.shape or dt <= 0.0:
            return np.zeros_like(robot_xy)
        return (robot_xy - last) / dt

    # -- motion -------------------------------------------------------------------------------

    def step(self, dt: float, robot_xy: np.ndarray | None = None) -> None:
        """Advance by dt [s]; robot_xy (N, 2) [m]: the robots at the start of the step."""
        robots = np.zeros((0, 2)) if robot_xy is None else \
            np.asarray(robot_xy, float).reshape(-1, 2)
        robot_vel = self._robot_velocities(robots, dt)
        self._last_robots = robots.copy()
        if not self.react_to_robots:
            robots, robot_vel = np.zeros((0, 2)), np.zeros((0, 2))
        if len(self.ids):
            n_sub = max(1, math.ceil(dt / MAX_SUBSTEP - EPS))
            h = dt / n_sub
            for k in range(n_sub):
                self._substep(h, robots + robot_vel * (k * h), robot_vel)
        else:
            self.time += dt

    def _substep(self, h: float, robots: np.ndarray, robot_vel: np.ndarray) -> None:
        xy, vel = self.xy, self.vel
        to_goal = self.goals - xy
        dist = np.linalg.norm(to_goal, axis=1)
        e = to_goal / np.maximum(dist, EPS)[:, None]
        acc = (self.speed * e - vel) / TAU
        acc += interaction(xy, vel, xy, vel)
        acc += interaction(xy, vel, robots, robot_vel)
        acc += self._wall_force(xy)
        vel = vel + acc * h
        speed = np.linalg.norm(vel, axis=1)
        cap = MAX_SPEED_FACTOR * self.speed
        vel = vel * np.minimum(1.0, cap / np.maximum(speed, EPS))[:, None]
        proposal = xy + vel * h
        ok = shapely.contains_xy(self._walkable, proposal[:, 0], proposal[:, 1])
        for i in np.flatnonzero(~ok):  # only the few at a wall
            proposal[i], vel[i] = self._slide(xy[i], vel[i], h)
        self.xy, self.vel = proposal, vel
        moving = np.linalg.norm(vel, axis=1) > 0.05  # [m/s] below this the heading is kept
        self.heading = np.where(moving, np.arctan2(vel[:, 1], vel[:, 0]), self.heading)
        self.time += h
        reached = np.linalg.norm(self.goals - self.xy, axis=1) < GOAL_REACHED
        for i in np.flatnonzero(reached | (self.time >= self._deadline)):
            self._new_goal(i)

    def _slide(self, xy, vel, h):
        """A step that left the walkable space: its part along the wall, or none."""
        wall = shapely.get_coordinates(shapely.shortest_line(
            self._walkable.boundary, shapely.Point(xy)))[0]
        normal = wall - xy
        norm = np.hypot(*normal)
        if norm > EPS:
            normal = normal / norm
            along = vel - max(float(vel @ normal), 0.0) * normal
            q = xy + along * h
            if shapely.contains_xy(self._walkable, q[0], q[1]):
                return q, along
        return xy.copy(), np.zeros(2)
