"""Coverage metrics and failures, computed by the world from ground truth (docs/design.md §7).

H   = -Σ_i ∫_{V_i} ‖q − p_i‖² φ          over the unlimited Voronoi partition of Q_free
H^r = -Σ_i ∫_{V_i} min(‖q − p_i‖², r²) φ  (the limited-range function, r = R/2)
E   = Σ_i ∫_{V_i^r} φ / ∫_{Q_free} φ       over the limited cells
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from hmpcc.contract.messages import Failure
from hmpcc.model.density import Density
from hmpcc.model.geometry import Environment, disk_xy, voronoi_partition
from hmpcc.model.polygons import polygonal
from hmpcc.model.quadrature import batch_moments, moments
from hmpcc.model.tolerances import SAFETY_TOLERANCE  # noqa: F401  (world.metrics' public name)
from world.contacts import ContactLog


@dataclass(frozen=True, slots=True)
class Coverage:
    """One step's coverage: H and H^r [m^2] (higher is better) and E in [0, 1]."""
    H: float
    E: float
    Hr: float


class CoverageMetrics:
    """H, H^r and E of robot positions in one environment and density."""

    def __init__(self, env: Environment, density: Density, sensing_range: float):
        self.env = env
        self.density = density
        self.r = 0.5 * sensing_range
        self.total_mass = moments(env.free, density)[0]

    def __call__(self, positions: np.ndarray) -> Coverage:
        """positions: (N, 2) [m] of the live robots."""
        positions = np.asarray(positions, float).reshape(-1, 2)
        n = len(positions)
        if n == 0 or self.total_mass <= 0.0:
            return Coverage(H=0.0, E=0.0, Hr=0.0)
        cells = voronoi_partition(positions, self.env.free)
        # V_i ∩ B(p_i, r): the limited cells from the partition itself, one vectorized
        # intersection (3.5x cheaper for 50 robots than clipping each disk by its neighbours)
        disks = shapely.polygons(positions[:, None, :] + disk_xy(np.zeros(2), self.r,
                                                                  self.env.quad_segs))
        limited = [polygonal(g) for g in
                   shapely.intersection(np.asarray(cells, dtype=object), disks)]
        mass, first, second = batch_moments(list(cells) + list(limited), self.density)
        p2 = np.einsum("ij,ij->i", positions, positions)
        # ∫ ‖q − p‖² φ = ∫‖q‖²φ − 2 p·∫qφ + ‖p‖² ∫φ, per cell
        spread = second - 2.0 * np.einsum("ij,ij->i", first, np.tile(positions, (2, 1))) \
            + np.tile(p2, 2) * mass
        full, lim = slice(0, n), slice(n, 2 * n)
        H = -float(np.sum(spread[full]))
        Hr = -float(np.sum(spread[lim] + self.r**2 * np.maximum(mass[full] - mass[lim], 0.0)))
        return Coverage(H=H, E=float(np.sum(mass[lim])) / self.total_mass, Hr=Hr)


class SafetyMonitor:
    """Minimum distances and failure events over a run (judged on robot centres every step).

    A failure is recorded when a contact begins (not again at every step while it lasts);
    `contact_log` says, for the human ones, who moved into whom (and keeps the proxemic shares).
    """

    def __init__(self, env: Environment, robot_radius: float, human_radius: float,
                 safety_distance: float, dt: float = 0.1):
        self.env = env
        self.robot_radius = robot_radius
        self.human_radius = human_radius
        self.safety_distance = safety_distance
        self.min_robot_human = np.inf
        self.min_robot_obstacle = np.inf
        self.min_robot_robot = np.inf
        self.failures: list[Failure] = []
        self._contacts: set[tuple[int, str, int]] = set()
        self.contact_log = ContactLog(robot_radius, human_radius, dt)

    def check(self, step: int, robot_ids, robot_xy, human_ids, human_xy) -> dict:
        """Update with one step; returns this step's minimum distances [m] (inf if none)."""
        robot_xy = np.asarray(robot_xy, float).reshape(-1, 2)
        human_xy = np.asarray(human_xy, float).reshape(-1, 2)
        contacts: set[tuple[int, str, int]] = set()
        d_obs = self.env.obstacle_distance(robot_xy) if len(robot_xy) else np.zeros(0)
        if len(robot_xy):
            inside = self.env.inside_boundary(robot_xy)
        else:
            inside = np.zeros(0, bool)
        d_rh = np.hypot(*(robot_xy[:, None] - human_xy[None]).transpose(2, 0, 1))
        d_rr = np.hypot(*(robot_xy[:, None] - robot_xy[None]).transpose(2, 0, 1))
        d_rr[np.diag_indices(len(robot_xy))] = np.inf
        # the human contacts are the contact log's (one test of robot + human radius)
        touching = self.contact_log.update(step, robot_ids, robot_xy, human_ids, human_xy, d_rh)
        contacts.update((rid, "human", hid) for rid, hid in touching)
        for i, rid in enumerate(robot_ids):
            if d_obs[i] < self.robot_radius:
                contacts.add((int(rid), "obstacle", -1))
            if not inside[i]:
                contacts.add((int(rid), "boundary", -1))
            for j in np.flatnonzero(d_rr[i] < 2.0 * self.robot_radius):
                contacts.add((int(rid), "robot", int(robot_ids[j])))
        for c in sorted(contacts - self._contacts):
            self.failures.append(Failure(step, *c))
        self._contacts = contacts
        now = {
            "robot_human": float(d_rh.min()) if d_rh.size else np.inf,
            "robot_obstacle": float(d_obs.min()) if d_obs.size else np.inf,
            "robot_robot": float(d_rr.min()) if d_rr.size else np.inf,
        }
        self.min_robot_human = min(self.min_robot_human, now["robot_human"])
        self.min_robot_obstacle = min(self.min_robot_obstacle, now["robot_obstacle"])
        self.min_robot_robot = min(self.min_robot_robot, now["robot_robot"])
        return now

    @property
    def success(self) -> bool:
        """No failure (contact) was recorded."""
        return not self.failures

    @property
    def safe(self) -> bool:
        """A success that kept the safety distance [m] (less the tolerance) from humans and
        obstacles."""
        limit = self.safety_distance - SAFETY_TOLERANCE
        return self.success and self.min_robot_human >= limit and self.min_robot_obstacle >= limit

    def min_distances(self) -> dict:
        """Minimum centre distances of the run [m]; None where there was nothing to measure."""
        def finite(x):
            return float(x) if np.isfinite(x) else None

        return {
            "robot_human": finite(self.min_robot_human),
            "robot_obstacle": finite(self.min_robot_obstacle),
            "robot_robot": finite(self.min_robot_robot),
        }
