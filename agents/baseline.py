"""The paper's baseline (docs/design.md §6): limited-range Lloyd plus potential repulsion.

u = sat(k (C − p) + Σ g(d) / (d − D_s) n), the authors' law: n the unit vector away from the
nearest point of each obstacle piece, circle or human within D_rep, and the gain shape
g(d) = (0.5 + 0.5 cos(π (d − D_s)/(D_rep − D_s)))^γ.  At and below D_s the law's denominator
vanishes and then flips sign (the raw law would pull the robot in): there the repulsion is held
at g(D_s) / REPULSION_FLOOR, far beyond any input bound, so the saturated input points straight
away.  Humans are treated as static obstacles.
"""

from __future__ import annotations

import numpy as np

from hmpcc.contract.scenario import ControllerConfig
from hmpcc.model.dynamics import make_dynamics
from hmpcc.model.geometry import nearest_on_convex
from hmpcc.model.tolerances import DIRECTION_EPS

# [m] distance of the controlled point ahead of a unicycle's axle (feedback linearization)
UNICYCLE_LOOKAHEAD = 0.2
REPULSION_FLOOR = 0.01  # [m] smallest d - D_s in the law's denominator (see above)


def repulsion_gain(d: np.ndarray, safety: float, reach: float, gamma: float) -> np.ndarray:
    """Authors' gain shape: 1 inside D_s, cosine fall-off to 0 at D_rep, 0 beyond."""
    d = np.asarray(d, float)
    s = np.clip((d - safety) / max(reach - safety, DIRECTION_EPS), 0.0, 1.0)
    g = (0.5 + 0.5 * np.cos(np.pi * s)) ** gamma
    return np.where(d >= reach, 0.0, g)


class BaselineLaw:
    """Closed-form baseline for any of the three dynamics."""

    def __init__(self, cfg: ControllerConfig, dynamics: str, u_min, u_max, v_max: float):
        self.cfg = cfg
        self.model = make_dynamics(dynamics)
        self.u_min = np.asarray(u_min, float)
        self.u_max = np.asarray(u_max, float)

    def desired_velocity(self, p, centroid, pieces, circles, humans) -> np.ndarray:
        """Planar velocity [m/s]: coverage + repulsion.  p, centroid: (2,); humans: (H, 2)."""
        cfg = self.cfg
        v = cfg.gain * (np.asarray(centroid) - p)
        near = []
        if pieces:
            _, nearest = nearest_on_convex(p[None], pieces)
            near.append(nearest[0])
        if len(circles):
            c = np.asarray(circles, float).reshape(-1, 3)
            off = p - c[:, :2]
            dist = np.maximum(np.hypot(*off.T), DIRECTION_EPS)
            near.append(c[:, :2] + off * (c[:, 2] / dist)[:, None])
        if len(humans):
            near.append(np.asarray(humans, float).reshape(-1, 2))
        if near:
            pts = np.concatenate(near)
            off = p - pts
            d = np.hypot(*off.T)
            g = repulsion_gain(d, cfg.safety_distance, cfg.repulsion_range, cfg.repulsion_gamma)
            keep = (g > 0) & (d > DIRECTION_EPS)
            if np.any(keep):
                mag = g[keep] / np.maximum(d[keep] - cfg.safety_distance, REPULSION_FLOOR)
                v = v + np.sum(mag[:, None] * off[keep] / d[keep, None], axis=0)  # [m/s]
        return v

    def input(self, x, v_des) -> np.ndarray:
        """Map the desired planar velocity to this model's input (its ``velocity_input``),
        saturated."""
        u = self.model.velocity_input(x, v_des, self.cfg.velocity_gain, UNICYCLE_LOOKAHEAD)
        return np.clip(u, self.u_min, self.u_max)
