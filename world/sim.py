"""The world's ground truth: robots, humans, sensing and the physics step (pure, no transport).

The in-process loop and the world process both drive this one class, so the distributed lockstep
run reproduces the in-process run exactly.
"""

from __future__ import annotations

import logging

import numpy as np
import shapely

from hmpcc.contract.messages import RobotSpec, SensedView
from hmpcc.contract.scenario import STREAM_NOISE, Scenario, rng_for
from hmpcc.contract.scenario.model import density_from, environment_from
from hmpcc.model.dynamics import make_dynamics
from world.humans import make_humans
from world.perception import Perception
from world.sensing import sense, sense_all

log = logging.getLogger("hmpcc.world")


class Simulation:
    """Robots (by id), humans and the clock of one run.  `scenario` must be resolved."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.dt = float(scenario.dt)
        self.env = environment_from(scenario.environment)
        self.density = density_from(scenario.density)
        self.dynamics = make_dynamics(scenario.robots.dynamics)
        self.u_min = np.asarray(scenario.robots.u_min, float)
        self.u_max = np.asarray(scenario.robots.u_max, float)
        self.crowd = make_humans(scenario, self.env)  # walkers, replay or social force (§5)
        self._poses_rng = rng_for(scenario.seed, STREAM_NOISE)
        sensing_seed = scenario.sensing.seed
        perception = Perception(scenario.sensing, self.env,
                                scenario.seed if sensing_seed is None else sensing_seed)
        # a perfect sensor takes the plain path: the runs without [sensing] stay as they were
        self.perception = perception if perception.active else None
        self.robots: dict[int, np.ndarray] = {}
        self.step = 0
        self._next_id = scenario.robots.count

    @property
    def t(self) -> float:
        """Simulated time of the current step [s]."""
        return round(self.step * self.dt, 9)

    # -- robots -----------------------------------------------------------------------------

    def slot_state(self, slot: int) -> np.ndarray:
        """Initial state of the scenario's robot `slot` (its id)."""
        return self.dynamics.initial_state(self.scenario.robots.initial[slot])

    def add_robot(self, robot: int, state: np.ndarray) -> None:
        """Put robot `robot` in the world at `state`; ValueError if it is already there."""
        if robot in self.robots:
            raise ValueError(f"robot {robot} is already in the world")
        self.robots[int(robot)] = np.asarray(state, float).copy()
        self._next_id = max(self._next_id, int(robot) + 1)
        log.info("robot %d joined at step %d", robot, self.step)

    def remove_robot(self, robot: int) -> bool:
        """Drop a robot (it left or died); True if it was there."""
        gone = self.robots.pop(int(robot), None) is not None
        if gone:
            log.info("robot %d left at step %d", robot, self.step)
        return gone

    def new_robot_id(self) -> int:
        """A fresh id for a robot joining after step 0 (never reused)."""
        rid = self._next_id
        self._next_id += 1
        return rid

    def free_pose(self, at=None) -> np.ndarray:
        """A start state for a robot joining mid-run: at [x, y(, theta)] if free, else drawn.

        Raises ValueError when `at` is blocked or no free pose is found.
        """
        r = self.scenario.robots
        clearance = 2.0 * r.radius + 1e-3
        if at is not None:
            state = self.dynamics.initial_state(at)
            if not self._pose_is_free(state[:2], clearance):
                pose = [float(x) for x in at]
                raise ValueError(f"pose {pose} is not free (obstacle, boundary or occupied)")
            return state
        minx, miny, maxx, maxy = self.env.free.bounds
        for _ in range(10_000):
            xy = self._poses_rng.uniform([minx, miny], [maxx, maxy])
            if self._pose_is_free(xy, max(r.start_clearance, clearance)):
                theta = self._poses_rng.uniform(-np.pi, np.pi)
                return self.dynamics.initial_state([xy[0], xy[1], theta])
        raise ValueError("no free pose found for a new robot")

    def _pose_is_free(self, xy, clearance) -> bool:
        xy = np.asarray(xy, float).reshape(1, 2)
        if not self.env.inside_boundary(xy)[0] or self.env.obstacle_distance(xy)[0] < clearance:
            return False
        bd = self.env.boundary.exterior.distance(shapely.Point(xy[0]))
        if bd < self.scenario.robots.radius:
            return False
        others = [s[:2] for s in self.robots.values()] + list(self.crowd.xy)
        return all(np.hypot(*(xy[0] - o)) >= clearance for o in others)

    def robot_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """ids (N,) sorted, states (N, nx)."""
        ids = np.array(sorted(self.robots), dtype=int)
        if len(ids) == 0:  # a team that has all left is not an error
            return ids, np.zeros((0, self.dynamics.nx))
        return ids, np.array([self.robots[i] for i in ids], float)

    # -- sensing and physics ----------------------------------------------------------------

    def spec(self) -> RobotSpec:
        """What every robot may know before it senses anything (the map)."""
        s = self.scenario
        return RobotSpec(
            dt=self.dt,
            boundary=np.asarray(s.environment.boundary, float),
            density_weights=self.density.weights.copy(),
            density_means=self.density.means.copy(),
            density_covs=self.density.covs.copy(),
            dynamics=s.robots.dynamics,
            sensing_range=float(s.robots.sensing_range),
            radius=float(s.robots.radius),
            u_min=self.u_min.copy(),
            u_max=self.u_max.copy(),
            v_max=float(s.robots.v_max),
            controller=s.controller,
        )

    def sense(self, robot: int) -> SensedView:
        """What robot `robot` senses at this step."""
        ids, states = self.robot_arrays()
        return sense(robot, self.step, self.t, ids, states, self.crowd.ids, self.crowd.xy,
                     self.env, self.scenario.robots.sensing_range, self.perception)

    def sense_all(self) -> dict[int, SensedView]:
        """The views of every robot, by id (the same as `sense` of each, in one pass)."""
        ids, states = self.robot_arrays()
        return sense_all(self.step, self.t, ids, states, self.crowd.ids, self.crowd.xy,
                         self.env, self.scenario.robots.sensing_range, self.perception)

    def advance(self, inputs: dict[int, np.ndarray]) -> None:
        """Apply one input per robot (saturated; a missing one stops the robot), move humans
        (a reactive model sees the robots where they stood at the start of the step)."""
        robot_xy = self.robot_arrays()[1][:, :2].copy()
        for rid in sorted(self.robots):
            x = self.robots[rid]
            u = inputs.get(rid)
            if u is None or not np.all(np.isfinite(u)):
                u = self.dynamics.stopped_input(x, self.u_min, self.u_max, self.dt)
            u = np.clip(np.asarray(u, float), self.u_min, self.u_max)
            x = self.dynamics.step(x, u, self.dt)
            self.robots[rid] = self.dynamics.saturate_state(x, self.scenario.robots.v_max)
        self.crowd.step(self.dt, robot_xy)
        self.step += 1
