"""Speed of the whole controller step on `crowd`, against the irreducible work of the same step.

    .venv/bin/python benchmarks/bench_step.py [--seeds 3] [--duration 15]
    .venv/bin/python benchmarks/bench_step.py --scenario hall --seeds 1 --duration 5

Runs the crowd scenario (or another built-in, ``--scenario``) in one process (world and
metrics included), times every HMPCC step per robot and its phases, then, on the same views of
the same run, the floor: one limited cell with shapely (disk ∩ free space) and its mass and
centroid, plus `sqp_iterations` warm OSQP solves of the robot's own QP (same size and pattern,
already at its optimum).  Prints p50/p99 and our step as a multiple of the floor, in wall time
and in this process's CPU time (which other work on a shared machine inflates less); the mean
CPU time too (what a machine running many robots pays).  Numbers only, no assertions.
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
from hmpcc.contract.scenario import load_scenario, with_overrides  # noqa: E402
from hmpcc.model.geometry import disk_xy  # noqa: E402
from hmpcc.model.quadrature import moments  # noqa: E402
from world.metrics import CoverageMetrics  # noqa: E402
from world.sim import Simulation  # noqa: E402

AUTHORS_MS = 550.0  # one HMPCC robot tick of the authors' CasADi/IPOPT code, measured here


def pct(values, q):
    return float(np.percentile(values, q)) if len(values) else float("nan")


def run(scenario: str, seed: int, duration: float):
    s = with_overrides(load_scenario(scenario), seed=seed, duration=duration)
    sim = Simulation(s)
    for rid in range(s.robots.count):
        sim.add_robot(rid, sim.slot_state(rid))
    spec = sim.spec()
    ctrls = {r: make_controller(r, spec) for r in sorted(sim.robots)}
    metrics = CoverageMetrics(sim.env, sim.density, s.robots.sensing_range)
    step_ms, cpu_ms, phases, views, qp_iters, fallbacks = [], [], {}, [], [], 0
    t_run, c_run = time.perf_counter(), time.process_time()
    for _ in range(s.steps):
        cmds = {}
        for r in sorted(sim.robots):
            view = sim.sense(r)
            c0 = time.process_time()
            cmd = ctrls[r].step(view)
            cpu_ms.append(1e3 * (time.process_time() - c0))
            cmds[r] = cmd
            step_ms.append(cmd.stats.solve_ms)
            qp_iters.append(cmd.stats.qp_iterations)
            fallbacks += cmd.stats.fallback
            for k, v in cmd.stats.timings.items():
                phases.setdefault(k, []).append(v)
            views.append(view)
        sim.advance({r: c.u for r, c in cmds.items()})
        metrics(np.array([sim.robots[r][:2] for r in sorted(sim.robots)]))
    n = s.steps * s.robots.count
    run_ms = (1e3 * (time.perf_counter() - t_run) / n, 1e3 * (time.process_time() - c_run) / n)
    stats = {"wall": step_ms, "cpu": cpu_ms, "qp": qp_iters, "fallbacks": fallbacks}
    return s, sim, ctrls, stats, phases, views, run_ms


def floor(s, sim, ctrls, views):
    """Per view: one shapely cell + its moments, and warm re-solves of the robot's QP.

    Returns wall and CPU times [ms] of the cells (per view) and of the re-solves (per repeat).
    """
    r = 0.5 * s.robots.sensing_range
    cell_ms, qp_ms = ([], []), ([], [])
    for view in views:
        t0, c0 = time.perf_counter(), time.process_time()
        disk = shapely.Polygon(disk_xy(view.state[:2], r, 32))
        cell = shapely.intersection(disk, sim.env.free)
        moments(cell, sim.density)
        cell_ms[0].append(1e3 * (time.perf_counter() - t0))
        cell_ms[1].append(1e3 * (time.process_time() - c0))
    for ctrl in ctrls.values():
        mpc = ctrl.mpc  # the robot's own problem, at its last optimum
        mpc.solver.set_max_iter(mpc.budget)
        for _ in range(200):
            t0, c0 = time.perf_counter(), time.process_time()
            for _ in range(s.controller.sqp_iterations):
                mpc.solver.solve()  # the compiled solver, as the controller calls it
            qp_ms[0].append(1e3 * (time.perf_counter() - t0))
            qp_ms[1].append(1e3 * (time.process_time() - c0))
    return tuple(map(np.array, cell_ms)), tuple(map(np.array, qp_ms))


def main(scenario: str, seeds: int, duration: float) -> None:
    steps, all_phases, run_ms = {"wall": [], "cpu": [], "qp": [], "fallbacks": 0}, {}, []
    cell_f, qp_f = ([], []), ([], [])
    for seed in range(seeds):
        s, sim, ctrls, stats, phases, views, per_robot_step = run(scenario, seed, duration)
        for k in ("wall", "cpu", "qp"):
            steps[k] += stats[k]
        steps["fallbacks"] += stats["fallbacks"]
        for k, v in phases.items():
            all_phases.setdefault(k, []).extend(v)
        c, q = floor(s, sim, ctrls, views)
        for i in (0, 1):
            cell_f[i].append(c[i])
            qp_f[i].append(q[i])
        run_ms.append(per_robot_step)
    n = len(steps["wall"])
    print(
        f"{scenario}: {s.robots.count} {s.robots.dynamics}s, {s.humans.count} humans, "
        f"{seeds} seeds x {s.steps} steps = {n} robot-steps"
    )
    ratios = []
    for i, clock in enumerate(("wall", "cpu")):
        v = np.array(steps[clock])
        floor_p50 = pct(np.concatenate(cell_f[i]), 50) + pct(np.concatenate(qp_f[i]), 50)
        ratios.append((clock, pct(v, 50) / floor_p50))
        print(
            f"controller step [ms] {clock:4s}  p50 {pct(v, 50):6.2f}  p99 {pct(v, 99):6.2f}  "
            f"max {v.max():6.2f}  mean {v.mean():6.2f}   (target p50 <= 2, p99 <= 6)"
        )
    print(
        f"whole in-process run  {np.mean([r[0] for r in run_ms]):6.2f} ms wall, "
        f"{np.mean([r[1] for r in run_ms]):6.2f} ms CPU per robot-step (world and metrics "
        f"included; target < 5)"
    )
    qp = np.array(steps["qp"])
    print(
        f"ADMM iterations per step: p50 {pct(qp, 50):.0f}, p99 {pct(qp, 99):.0f}, "
        f"max {qp.max()}; fallbacks {steps['fallbacks']}"
    )
    print("phases [ms, wall]     p50     p99")
    for k in sorted(all_phases):
        v = all_phases[k]
        print(f"  {k:18s} {pct(v, 50):7.3f} {pct(v, 99):7.3f}")
    for i, clock in enumerate(("wall", "cpu")):
        c, q = np.concatenate(cell_f[i]), np.concatenate(qp_f[i])
        print(
            f"floor [ms, {clock}]: shapely cell + moments p50 {pct(c, 50):.3f}, "
            f"{s.controller.sqp_iterations} warm OSQP solves p50 {pct(q, 50):.3f}, "
            f"sum {pct(c, 50) + pct(q, 50):.3f}"
        )
    print(
        "our step / floor (p50): "
        + ", ".join(f"{r:.2f}x {k}" for k, r in ratios)
        + "   (aim <= 3x)"
    )
    p50 = pct(np.array(steps["wall"]), 50)
    print(
        f"authors' code: ~{AUTHORS_MS:.0f} ms per robot tick -> ours is "
        f"{AUTHORS_MS / p50:.0f}x faster at p50"
    )


if __name__ == "__main__":
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--scenario", default="crowd", help="a built-in scenario (default crowd)")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--duration", type=float, default=15.0)
    a = p.parse_args()
    main(a.scenario, a.seeds, a.duration)
