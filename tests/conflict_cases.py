"""Hand-built conflicts between robots and walkers: the situations where safety must rank first.

Each case is a small scenario (a scenario-file table) in which a walker, who never avoids
anyone, comes at a robot that is stopped in an awkward place, and the coverage density pulls the
robot to stay where it is. Every case has an escape well within the robot's limits (a walker at
1 m/s against a robot of 1.5 m/s); the robot must take it.

Walkers go straight (``turn_sigma = 0``) and bounce off walls as billiard balls. Coordinates in
a 10 x 10 m square, [m]; headings [rad].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import tomli_w

PI = math.pi
SQUARE = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]


@dataclass(frozen=True)
class Case:
    """One conflict: robots [x, y, heading], walkers [x, y, heading], the density's peak."""

    name: str
    robots: tuple[tuple[float, float, float], ...]
    walkers: tuple[tuple[float, float, float], ...]
    peak: tuple[float, float]
    obstacles: tuple = ()
    duration: float = 5.0  # [s]
    why: str = ""


CASES = (
    Case("wall", ((5.0, 0.3, -PI / 2),), ((5.0, 3.6, -PI / 2),), (5.0, 0.5),
         why="stopped 0.2 m off a wall, facing it; a walker comes straight at it"),
    Case("corner", ((0.35, 0.35, -3 * PI / 4),), ((3.2, 3.2, -3 * PI / 4),), (0.5, 0.5),
         why="in a corner facing into it; a walker walks into the corner"),
    Case("wall_end", ((5.0, 5.65, -PI / 2),), ((5.0, 9.0, -PI / 2),), (5.0, 6.0),
         obstacles=([[4.85, 0.0], [5.15, 0.0], [5.15, 5.0], [4.85, 5.0]],),
         why="at the end of a wall, facing it; a walker comes down onto the wall's end"),
    Case("head_on", ((5.0, 5.0, 0.0),), ((8.5, 5.0, PI),), (6.0, 5.0),
         why="the density pulls the robot toward a walker coming head-on"),
    Case("pincer", ((5.0, 5.0, 0.0),), ((1.8, 5.0, 0.0), (8.2, 5.0, PI)), (5.0, 5.0),
         why="two walkers from both sides along the robot's heading"),
    Case("overtaking", ((3.5, 5.0, 0.0),), ((0.5, 5.0, 0.0),), (5.0, 5.0),
         why="a walker from behind, the density just ahead"),
    Case("corridor", ((4.0, 5.0, 0.0), (6.0, 5.0, 0.0)), ((0.6, 5.0, 0.0),), (5.0, 5.0),
         obstacles=([[2.0, 0.0], [8.0, 0.0], [8.0, 3.7], [2.0, 3.7]],
                    [[2.0, 6.3], [8.0, 6.3], [8.0, 10.0], [2.0, 10.0]]),
         why="two robots in a 2.6 m corridor, a walker coming down its middle"),
    Case("along_wall", ((5.0, 0.3, 0.0),), ((1.0, 0.4, 0.0),), (5.0, 0.4),
         why="pinned against a wall, a walker walking along the wall toward it"),
)


def scenario_table(case: Case, dynamics: str, alpha: float, controller: str = "hmpcc") -> dict:
    """The scenario-file table of one case (load it with `scenario_from_dict`)."""
    robots = [list(r) for r in case.robots]
    return {
        "name": f"conflict-{case.name}",
        "seed": 0,
        "dt": 0.1,
        "duration": case.duration,
        "environment": {"boundary": SQUARE, "obstacles": [list(o) for o in case.obstacles]},
        "density": {"components": [{"weight": 1.0, "mean": list(case.peak),
                                    "cov": [[0.5, 0.0], [0.0, 0.5]]}]},
        "robots": {"count": len(robots), "dynamics": dynamics, "initial": robots,
                   "sensing_range": 5.0, "radius": 0.1},
        "humans": {"count": len(case.walkers), "radius": 0.25, "speed": 1.0,
                   "turn_sigma": 0.0, "initial": [list(w) for w in case.walkers]},
        "controller": {"kind": controller, "alpha": alpha, "safety_distance": 0.5},
    }


def scenario_toml(case: Case, dynamics: str, alpha: float, controller: str = "hmpcc") -> str:
    """The same table as scenario-file text."""
    return tomli_w.dumps(scenario_table(case, dynamics, alpha, controller))
