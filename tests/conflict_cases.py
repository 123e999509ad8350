"""Hand-built conflicts between robots and walkers: the situations where safety must rank first.

Each case is a small scenario (a scenario-file table) in which a walker, who never avoids
anyone, comes at a robot that is stopped in an awkward place, and the coverage density pulls the
robot to stay where it is. Every case has an escape well within the robot's limits (a walker at
1 m/s against a robot of 1.5 m/s); the robot must take it.

Walkers go straight (``turn_sigma = 0``) and bounce off walls as billiard balls. Coordinates in
a 10 x 10 m square, [m]; headings [rad]. `variant` perturbs a case (robots' headings and
positions, walkers' starts and headings) for the perturbed runs of the tests and of
``benchmarks/bench_conflicts.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import shapely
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
    Case("boxed", ((4.55, 5.0, PI), (6.0, 5.0, 0.0)), ((6.0, 2.0, math.atan2(3.0, -1.4)),),
         (4.8, 5.0), obstacles=([[3.7, 2.0], [4.0, 2.0], [4.0, 8.0], [3.7, 8.0]],),
         why="held D_s off a wall by the density, a neighbour robot on its other side; a walker "
             "crosses the gap between them diagonally"),
    Case("doorway", ((5.0, 4.85, 0.0),), ((5.0, 8.5, -PI / 2),), (5.0, 4.85),
         obstacles=([[0.0, 4.7], [4.3, 4.7], [4.3, 5.0], [0.0, 5.0]],
                    [[5.7, 4.7], [10.0, 4.7], [10.0, 5.0], [5.7, 5.0]]),
         why="standing in a 1.4 m doorway, across it; a walker comes through the door"),
    Case("two_corner", ((0.35, 0.35, 0.0),), ((3.6, 0.5, PI), (0.5, 3.6, -PI / 2)), (0.5, 0.5),
         why="in a corner; two walkers come along both of its walls at once"),
    Case("wall_crossing", ((5.0, 0.4, PI / 2),), ((2.0, 3.4, -PI / 4),), (5.0, 0.4),
         why="at a wall, facing away from it; a walker crosses at 45 degrees to the robot's "
             "spot on the wall"),
    Case("box_corner", ((3.6, 3.6, PI / 4),), ((0.8, 0.8, PI / 4),), (3.6, 3.6),
         obstacles=([[4.0, 4.0], [7.0, 4.0], [7.0, 7.0], [4.0, 7.0]],),
         why="by a box's corner; a walker walks straight at the corner and comes back from it"),
)


# the perturbations of `variant`, at spread 1
ROBOT_SHIFT = 0.15  # [m] per coordinate
WALKER_SHIFT = 0.5  # [m] per coordinate
WALKER_TURN = 0.2  # [rad]
SIDE = 10.0  # [m] the side of the square
EDGE = 0.15  # [m] robots start at least this far inside the square
WALKER_EDGE = 0.3  # [m] walkers (radius 0.25) start this far inside it and off obstacles
SAFETY_DISTANCE = 0.5  # [m] D_s of every case


def _clear_of_obstacles(xy, obstacles, distance: float) -> bool:
    point = shapely.Point(xy)
    return all(shapely.Polygon(o).distance(point) >= distance for o in obstacles)


def _shifted(rng, xy, shift: float, low: float, obstacles, distance: float):
    """xy moved by up to ``shift`` per coordinate, kept in [low, SIDE - low] and
    ``distance`` off every obstacle (redrawn; xy itself if 100 draws fail)."""
    for _ in range(100):
        p = np.clip(np.asarray(xy) + rng.uniform(-shift, shift, 2), low, SIDE - low)
        if _clear_of_obstacles(p, obstacles, distance):
            return float(p[0]), float(p[1])
    return tuple(xy)


def variant(case, index: int, spread: float = 1.0):
    """The index-th perturbation of a case (deterministic); ``spread`` scales the shifts and
    turns."""
    rng = np.random.default_rng([index, CASES.index(case)])
    robots = tuple((*_shifted(rng, (x, y), spread * ROBOT_SHIFT, EDGE, case.obstacles,
                              SAFETY_DISTANCE), float(rng.uniform(-math.pi, math.pi)))
                   for x, y, _ in case.robots)
    walkers = tuple((*_shifted(rng, (x, y), spread * WALKER_SHIFT, WALKER_EDGE, case.obstacles,
                               WALKER_EDGE), h + spread * float(rng.uniform(-WALKER_TURN,
                                                                            WALKER_TURN)))
                    for x, y, h in case.walkers)
    return replace(case, robots=robots, walkers=walkers)


def scenario_table(case: Case, dynamics: str, alpha: float, controller: str = "hmpcc",
                   safety: str | None = None, escape: str | None = None) -> dict:
    """The scenario-file table of one case (load it with `scenario_from_dict`); ``safety``,
    ``escape``: its `controller.safety` and `controller.escape` (None: the default)."""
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
        "controller": {"kind": controller, "alpha": alpha, "safety_distance": 0.5,
                       **({"safety": safety} if safety else {}),
                       **({"escape": escape} if escape else {})},
    }


def scenario_toml(case: Case, dynamics: str, alpha: float, controller: str = "hmpcc") -> str:
    """The same table as scenario-file text."""
    return tomli_w.dumps(scenario_table(case, dynamics, alpha, controller))
