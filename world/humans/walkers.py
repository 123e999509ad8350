"""The walkers (`humans.model = "walkers"`): the paper's motion model (section V-C), bouncing.

Each human walks at constant speed ν (`humans.speed`) with a heading turned every step by ψΔt,
ψ ~ N(0, σ²), σ = `humans.turn_sigma` [rad/s].  Humans do not avoid robots.  A step that would
leave the walkable space (boundary shrunk and obstacles grown by the human radius) is reflected
on the normal of the wall it hits, as a billiard ball.
"""

from __future__ import annotations

import numpy as np
import shapely
import shapely.ops

from hmpcc.contract.scenario import HumansConfig
from hmpcc.model.geometry import Environment
from hmpcc.model.tolerances import LENGTH_EPS
from world.humans.base import walkable_space


class HumanCrowd:
    """The walkers of a run.  ids: (H,) int; xy: (H, 2) [m]; heading: (H,) [rad]."""

    def __init__(self, cfg: HumansConfig, env: Environment, rng: np.random.Generator):
        init = np.asarray(cfg.initial if cfg.initial is not None else [], float).reshape(-1, 3)
        self.ids = np.arange(len(init), dtype=int)
        self.xy = init[:, :2].copy()
        self.heading = init[:, 2].copy()
        self.speed = float(cfg.speed)
        self.turn_sigma = float(cfg.turn_sigma)
        self.radius = float(cfg.radius)
        self._rng = rng
        walkable = walkable_space(env, self.radius)
        self._walkable = walkable
        self._walls = walkable.boundary
        shapely.prepare(self._walkable)

    def step(self, dt: float, robot_xy: np.ndarray | None = None) -> None:
        """Advance every human by one step of dt [s] (the walkers do not look at robots)."""
        if len(self.ids) == 0:
            return
        # draw for every human every step, so the stream does not depend on who bounced
        turn = self._rng.normal(0.0, self.turn_sigma, len(self.ids))
        self.heading = self.heading + turn * dt
        vel = self.speed * np.column_stack([np.cos(self.heading), np.sin(self.heading)])
        proposal = self.xy + vel * dt
        ok = shapely.contains_xy(self._walkable, proposal[:, 0], proposal[:, 1])
        for h in np.flatnonzero(~ok):  # only the few that hit a wall
            proposal[h], self.heading[h] = self._bounce(self.xy[h], vel[h], proposal[h], dt)
        self.xy = proposal
        self.heading = np.arctan2(np.sin(self.heading), np.cos(self.heading))

    def _bounce(self, xy, vel, target, dt):
        wall = shapely.get_coordinates(shapely.ops.nearest_points(self._walls,
                                                                   shapely.Point(target))[0])[0]
        normal = wall - target  # inward normal at the contact
        norm = np.hypot(*normal)
        candidates = []
        if norm > LENGTH_EPS:
            n = normal / norm
            candidates.append(vel - 2.0 * np.dot(vel, n) * n)
        candidates += [vel * [-1.0, 1.0], vel * [1.0, -1.0], -vel]
        for v in candidates:
            q = xy + v * dt
            if shapely.contains_xy(self._walkable, q[0], q[1]):
                return q, float(np.arctan2(v[1], v[0]))
        return xy.copy(), float(np.arctan2(-vel[1], -vel[0]))  # cornered: turn round in place
