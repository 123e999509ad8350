"""Speed of the whole controller step on `crowd`, against the irreducible work of the same step.

    .venv/bin/python benchmarks/bench_step.py [--seeds 3] [--duration 15]

Runs the crowd scenario in one process (world and metrics included), times every HMPCC step
per robot and its phases, then, on the same views of the same run, the floor: one limited cell
with shapely (disk ∩ free space) and its mass and centroid, plus `sqp_iterations` warm OSQP
solves of the robot's own QP (same size and pattern, already at its optimum).  Prints p50/p99 and
our step as a multiple of the floor.  Numbers only, no assertions (machines here are noisy).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import shapely  # noqa: E402

from agents.controller import make_controller  # noqa: E402
from world.geometry import disk_xy  # noqa: E402
from world.metrics import CoverageMetrics  # noqa: E402
from world.quadrature import moments  # noqa: E402
from world.scenario import load_scenario, with_overrides  # noqa: E402
from world.sim import Simulation  # noqa: E402

AUTHORS_MS = 550.0  # one HMPCC robot tick of the authors' CasADi/IPOPT code, measured here


def pct(values, q):
    return float(np.percentile(values, q)) if len(values) else float("nan")


def run(seed: int, duration: float):
    s = with_overrides(load_scenario("crowd"), seed=seed, duration=duration)
    sim = Simulation(s)
    for rid in range(s.robots.count):
        sim.add_robot(rid, sim.slot_state(rid))
    spec = sim.spec()
    ctrls = {r: make_controller(r, spec) for r in sorted(sim.robots)}
    metrics = CoverageMetrics(sim.env, sim.density, s.robots.sensing_range)
    step_ms, phases, views = [], {}, []
    t_run = time.perf_counter()
    for _ in range(s.steps):
        cmds = {}
        for r in sorted(sim.robots):
            view = sim.sense(r)
            cmd = ctrls[r].step(view)
            cmds[r] = cmd
            step_ms.append(cmd.stats.solve_ms)
            for k, v in cmd.stats.timings.items():
                phases.setdefault(k, []).append(v)
            views.append(view)
        sim.advance({r: c.u for r, c in cmds.items()})
        metrics(np.array([sim.robots[r][:2] for r in sorted(sim.robots)]))
    run_ms = 1e3 * (time.perf_counter() - t_run) / (s.steps * s.robots.count)
    return s, sim, ctrls, step_ms, phases, views, run_ms


def floor(s, sim, ctrls, views):
    """Per view: one shapely cell + its moments, and warm re-solves of the robot's QP."""
    r = 0.5 * s.robots.sensing_range
    cell_ms, qp_ms = [], []
    for view in views:
        t0 = time.perf_counter()
        disk = shapely.Polygon(disk_xy(view.state[:2], r, 32))
        cell = shapely.intersection(disk, sim.env.free)
        moments(cell, sim.density)
        cell_ms.append(1e3 * (time.perf_counter() - t0))
    for ctrl in ctrls.values():
        solver = ctrl.mpc._osqp  # the robot's own problem, at its last optimum
        for _ in range(200):
            t0 = time.perf_counter()
            for _ in range(s.controller.sqp_iterations):
                solver.solve(raise_error=False)
            qp_ms.append(1e3 * (time.perf_counter() - t0))
    return np.array(cell_ms), np.array(qp_ms)


def main(seeds: int, duration: float) -> None:
    all_steps, all_phases, cell_f, qp_f, run_ms = [], {}, [], [], []
    for seed in range(seeds):
        s, sim, ctrls, steps, phases, views, per_robot_step = run(seed, duration)
        all_steps += steps
        for k, v in phases.items():
            all_phases.setdefault(k, []).extend(v)
        c, q = floor(s, sim, ctrls, views)
        cell_f.append(c)
        qp_f.append(q)
        run_ms.append(per_robot_step)
    cell_f, qp_f = np.concatenate(cell_f), np.concatenate(qp_f)
    steps = np.array(all_steps)
    floor_p50 = pct(cell_f, 50) + pct(qp_f, 50)
    print(f"crowd: {s.robots.count} unicycles, {s.humans.count} humans, {seeds} seeds x "
          f"{s.steps} steps = {len(steps)} robot-steps")
    print(f"controller step [ms]  p50 {pct(steps, 50):6.2f}  p99 {pct(steps, 99):6.2f}  "
          f"max {steps.max():6.2f}   (target p50 <= 2, p99 <= 6)")
    print(f"whole in-process run  {np.mean(run_ms):6.2f} ms per robot-step (world and metrics "
          f"included; target < 5)")
    print("phases [ms]           p50     p99")
    for k in sorted(all_phases):
        v = all_phases[k]
        print(f"  {k:18s} {pct(v, 50):7.3f} {pct(v, 99):7.3f}")
    print(f"floor [ms]: shapely cell + moments p50 {pct(cell_f, 50):.3f}, "
          f"{s.controller.sqp_iterations} warm OSQP solves p50 {pct(qp_f, 50):.3f}, "
          f"sum {floor_p50:.3f}")
    print(f"our step / floor (p50): {pct(steps, 50) / floor_p50:.2f}x   (aim <= 3x)")
    print(f"authors' code: ~{AUTHORS_MS:.0f} ms per robot tick -> ours is "
          f"{AUTHORS_MS / pct(steps, 50):.0f}x faster at p50")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--duration", type=float, default=15.0)
    a = p.parse_args()
    main(a.seeds, a.duration)
