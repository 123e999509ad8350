"""How closely the safety score's walker paths follow the world's walkers.

    .venv/bin/python benchmarks/bench_walker_paths.py [--scenario crowd] [--seeds 10]

The score reflects each walker's straight path off the walls (`agents.mpc.safety.walker_paths`);
the world's walkers (`world.humans`) bounce off the same walls. With the walkers' heading noise
off (``turn_sigma = 0``), the two should agree but for how a bounce is stepped (the world
turns the step that would enter a wall into one from the walker's last position; the billiard
mirrors it). From every 5th step of a run, each walker's path is traced over 3 s at its true
velocity against the boundary, the pieces and the round obstacles, and compared with where the
world's walker went. Prints the largest error of each path over its 3 s (p50, p90, p99, max)
and the share of paths more than 0.3 m off. Numbers only, no assertions.
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from anywhere

import numpy as np  # noqa: E402

from agents.mpc import safety  # noqa: E402
from hmpcc.contract.scenario import load_scenario, resolve, with_overrides  # noqa: E402
from hmpcc.model.geometry import convex_halfplanes  # noqa: E402
from world.sim import Simulation  # noqa: E402

STEPS = 30  # traced steps (3 s at the built-in scenarios' dt of 0.1 s)
EVERY = 5  # a trace from every EVERY-th step


def path_errors(scenario: str, seed: int, humans: int | None) -> np.ndarray:
    """The largest error [m] of every traced path of one run (its walkers going straight)."""
    s = resolve(with_overrides(load_scenario(scenario), seed=seed, humans=humans))
    s = replace(s, humans=replace(s.humans, turn_sigma=0.0))
    sim = Simulation(s)
    crowd, dt = sim.crowd, s.dt
    walls = safety.walls_of(convex_halfplanes(s.environment.boundary),
                            tuple(sim.env.obstacle_pieces), circles=sim.env.circles)
    xy, heading = [crowd.xy.copy()], [crowd.heading.copy()]
    for _ in range(s.steps):
        crowd.step(dt)
        xy.append(crowd.xy.copy())
        heading.append(crowd.heading.copy())
    xy = np.array(xy)  # (steps + 1, H, 2)
    errors = []
    for k in range(0, s.steps - STEPS + 1, EVERY):
        vel = crowd.speed * np.column_stack([np.cos(heading[k]), np.sin(heading[k])])
        traced = safety.walker_paths(xy[k], vel, STEPS, dt, walls=walls)  # (H, STEPS, 2)
        went = xy[k + 1:k + 1 + STEPS].transpose(1, 0, 2)
        errors.append(np.hypot(*(traced - went).transpose(2, 0, 1)).max(axis=1))
    return np.concatenate(errors) if errors else np.zeros(0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="crowd", help="a built-in scenario")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--humans", type=int, default=None, help="walkers (default: the scenario's)")
    args = ap.parse_args()
    logging.disable(logging.WARNING)
    e = np.concatenate([path_errors(args.scenario, seed, args.humans)
                        for seed in range(args.seeds)])
    if not len(e):
        print("no walker paths (no humans, or the run is shorter than 3 s)")
        return
    print(f"{args.scenario}: {len(e)} walker paths of {STEPS} steps, seeds 0-{args.seeds - 1}")
    print(f"largest error per path [m]: p50 {np.median(e):.3f}  p90 {np.percentile(e, 90):.3f}"
          f"  p99 {np.percentile(e, 99):.3f}  max {e.max():.3f};"
          f"  more than 0.3 m off: {np.mean(e > 0.3):.1%}")


if __name__ == "__main__":
    main()
