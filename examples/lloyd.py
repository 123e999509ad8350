"""Limited-range Lloyd coverage as a user's controller: move towards the centroid of your cell.

    python launch.py run convex --controller examples.lloyd:LloydController

The harness builds one ``LloydController(robot, spec)`` per robot (in its own process, or in the
launcher's with --inprocess) and calls ``step(view)`` once per step (docs/api.md).  The cell is
the robot's limited Voronoi cell, from what it senses (`agents.cell.CellModel`); the desired
velocity k (C - p) [m/s] becomes the input of the robot's dynamics as the baseline does it.  No
human or obstacle avoidance: it is a coverage law only.
"""

import time

import numpy as np

from agents.baseline import BaselineLaw
from agents.cell import CellModel
from hmpcc.contract.messages import Command, SolverStats

GAIN = 1.0  # k [1/s]


class LloydController:
    # the robot models it handles (every one: `BaselineLaw.input` maps the velocity to each);
    # a controller that declares fewer is refused on a scenario of another model
    dynamics = ("single_integrator", "double_integrator", "unicycle")

    def __init__(self, robot, spec):
        self.robot, self.spec = robot, spec
        self.cells = CellModel(spec)
        self.law = BaselineLaw(spec.controller, spec.dynamics, spec.u_min, spec.u_max, spec.v_max)

    def step(self, view):
        t0 = time.perf_counter()
        centroid = self.cells.compute(view).centroid  # [m]
        u = self.law.input(view.state, GAIN * (centroid - view.state[:2]))
        horizon = self.spec.controller.horizon
        return Command(robot=view.robot, step=view.step, u=u, plan=np.zeros((0, 2)),
                       prediction_ids=np.zeros(0, int),
                       prediction_means=np.zeros((0, horizon, 2)),
                       prediction_covs=np.zeros((0, horizon, 2, 2)),
                       stats=SolverStats(status="lloyd",
                                         solve_ms=1e3 * (time.perf_counter() - t0)))
