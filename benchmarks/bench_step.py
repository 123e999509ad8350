"""Speed of the whole controller step on `crowd`, against the irreducible work of the same step.

    .venv/bin/python benchmarks/bench_step.py [--seeds 3] [--duration 15]
    .venv/bin/python benchmarks/bench_step.py --scenario hall --seeds 1 --duration 5
    .venv/bin/python benchmarks/bench_step.py --against HEAD~1 [--rounds 3] [--results NAME]
    .venv/bin/python benchmarks/bench_step.py --set controller.kalman_calibrate=false

Runs the crowd scenario (or another built-in, ``--scenario``) in one process (world and
metrics included), times every HMPCC step per robot and its phases, then, on the same views of
the same run, the floor: one limited cell with shapely (disk ∩ free space) and its mass and
centroid, plus `sqp_iterations` warm OSQP solves of the robot's own QP (same size and pattern,
already at its optimum).  Prints p50/p99 and our step as a multiple of the floor, in wall time
and in this process's CPU time (which other work on a shared machine inflates less); the mean
CPU time too (what a machine running many robots pays).  Numbers only, no assertions.

``--against REF`` times this checkout and the commit REF side by side in one run: REF is
checked out into a temporary worktree, and each round runs this script on both codes, one
after the other, in alternating order (ABBA: a machine that slows down mid-run does not
favour either), each in its own process. It prints every run's p50/p99 (CPU time) and the
pooled figures and the p50 ratio per round, and the step in units of a fixed
workload timed in each round (`machine_gauge`: the same VM has been 4 times slower on one day
than on another, for the same commit). ``--set`` (a scenario field, repeatable) applies
to both sides.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
HERE = Path(__file__).resolve().parents[1]
# the checkout whose code is timed: this script's own, or an --against run's other side
CODE = Path(os.environ.get("HMPCC_BENCH_CODE", HERE))
sys.path.insert(0, str(CODE))

import numpy as np  # noqa: E402
import shapely  # noqa: E402

from agents.controller import make_controller  # noqa: E402
from hmpcc.contract.scenario import (  # noqa: E402
    load_scenario,
    parse_setting,
    resolve,
    with_overrides,
)
from hmpcc.model.geometry import disk_xy  # noqa: E402
from hmpcc.model.quadrature import moments  # noqa: E402
from world.metrics import CoverageMetrics  # noqa: E402
from world.sim import Simulation  # noqa: E402

AUTHORS_MS = 550.0  # one HMPCC robot tick of the authors' CasADi/IPOPT code, measured here


def pct(values, q):
    return float(np.percentile(values, q)) if len(values) else float("nan")


def run(scenario: str, seed: int, duration: float, settings: tuple = ()):
    s = resolve(with_overrides(load_scenario(scenario), seed=seed, duration=duration,
                               settings=settings))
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


def main(scenario: str, seeds: int, duration: float, settings: tuple = (),
         samples: Path | None = None) -> None:
    steps, all_phases, run_ms = {"wall": [], "cpu": [], "qp": [], "fallbacks": 0}, {}, []
    cell_f, qp_f = ([], []), ([], [])
    for seed in range(seeds):
        s, sim, ctrls, stats, phases, views, per_robot_step = run(scenario, seed, duration,
                                                                  settings)
        if samples is not None:  # an --against run's side: the step times are all it needs
            steps["cpu"] += stats["cpu"]
            run_ms.append(per_robot_step)
            continue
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
    if samples is not None:
        samples.write_text(json.dumps({
            "cpu_ms": steps["cpu"], "run_ms": float(np.mean([r[1] for r in run_ms])),
            "robots": s.robots.count, "humans": s.humans.count}))
        return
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
            f"max {v.max():6.2f}  mean {v.mean():6.2f}   (target p50 <= 2, p99 <= 12)"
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
    gauge = machine_gauge()
    print(f"machine gauge {gauge:.1f} ms CPU: our step p50 is "
          f"{pct(np.array(steps['cpu']), 50) / gauge:.3f} gauges (CPU)")
    p50 = pct(np.array(steps["wall"]), 50)
    print(
        f"authors' code: ~{AUTHORS_MS:.0f} ms per robot tick -> ours is "
        f"{AUTHORS_MS / p50:.0f}x faster at p50"
    )


def machine_gauge(repeats: int = 5) -> float:
    """CPU ms of a fixed mix of Python and small-numpy work (p50 of ``repeats``).

    The same VM has run this project's step 1.7 to 7.8 ms p50 on different days: a step in
    gauge units is what can be compared across machines and days, not the milliseconds.
    """
    rng = np.random.default_rng(0)
    a, v = rng.standard_normal((12, 12)), rng.standard_normal(12)
    times = []
    for _ in range(repeats):
        c0 = time.process_time()
        total = 0.0
        for i in range(20000):
            total += float(a[i % 12] @ v) + i * 0.5
        times.append(1e3 * (time.process_time() - c0))
    return float(np.median(times))


def side_by_side(against: str, rounds: int, argv: list[str], scenario: str = "crowd",
                 results: str | None = None, notes: tuple = ()) -> None:
    """Time this checkout and the commit ``against`` in alternating runs (module docstring);
    with ``results``, also write the rounds as the table docs/results/<results>.json, the
    pooled figures and ``notes`` under it."""
    from commit_checkout import checkout

    rows = []
    with checkout(against, "bench-step-") as (tree, short):
        codes = {"now": HERE, f"before ({short})": tree}
        runs = {name: [] for name in codes}
        gauges = []
        for i in range(rounds):
            gauges.append(machine_gauge())
            order = list(codes) if i % 2 == 0 else list(codes)[::-1]
            for name in order:
                out = tree.parent / "samples.json"
                subprocess.run([sys.executable, __file__, *argv, "--samples", str(out)],
                               check=True, env={**os.environ,
                                                "HMPCC_BENCH_CODE": str(codes[name])})
                run = json.loads(out.read_text())
                runs[name].append(run)
                cpu = run["cpu_ms"]
                print(f"round {i + 1} {name:22s} p50 {pct(cpu, 50):6.2f}  "
                      f"p99 {pct(cpu, 99):6.2f}  mean {np.mean(cpu):6.2f} ms CPU  "
                      f"(whole run {run['run_ms']:.2f} ms per robot-step)",
                      flush=True)
                rows.append([scenario, name, run["robots"], run["humans"], len(cpu), i + 1,
                             round(pct(cpu, 50), 2), round(pct(cpu, 99), 2),
                             round(float(np.mean(cpu)), 2), round(run["run_ms"], 2),
                             round(gauges[-1], 1)])
    first = runs[next(iter(runs))][0]
    lines = [f"controller step, {first['robots']} robots, {first['humans']} humans, "
             f"{rounds} rounds, CPU time [ms]:"]
    for name, rs in runs.items():
        cpu = np.concatenate([r["cpu_ms"] for r in rs])
        lines.append(f"  {name:22s} pooled p50 {pct(cpu, 50):6.2f}  p99 {pct(cpu, 99):6.2f}  "
                     f"mean {cpu.mean():6.2f}   (target p50 <= 2, p99 <= 12)")
    now, before = runs.values()
    ratios = [pct(a["cpu_ms"], 50) / pct(b["cpu_ms"], 50) for a, b in zip(now, before)]
    lines.append(f"  p50 now / before per round: {', '.join(f'{r:.3f}' for r in ratios)}")
    gauge = float(np.median(gauges))
    lines.append(f"  machine gauge {gauge:.1f} ms CPU (per round "
                 f"{', '.join(f'{g:.1f}' for g in gauges)}); p50 in gauge units: "
                 + ", ".join(f"{name} "
                             f"{pct(np.concatenate([r['cpu_ms'] for r in rs]), 50) / gauge:.3f}"
                             for name, rs in runs.items()))
    print("\n" + "\n".join(lines))
    if results:
        from hmpcc_launch.results_io import MACHINE, write_table

        command = f"python benchmarks/bench_step.py {' '.join(argv)} --against {against} " \
                  f"--rounds {rounds}"
        columns = ["scenario", "code", "robots", "humans", "robot-steps", "round", "p50 [ms]",
                   "p99 [ms]", "mean [ms]", "whole run per robot-step [ms]",
                   "machine gauge [ms]"]
        pooled = "Pooled: " + "; ".join(" ".join(x.split()) for x in lines[1:])
        path = write_table(results, command, MACHINE, columns, rows, [pooled, *notes],
                           title="The controller step", section="speed", order=1)
        print(f"wrote {path}")


if __name__ == "__main__":
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--scenario", default="crowd", help="a built-in scenario (default crowd)")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--duration", type=float, default=15.0)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a scenario field, as `launch.py run --set` (repeatable)")
    p.add_argument("--against", metavar="REF",
                   help="a commit to time side by side with this checkout")
    p.add_argument("--rounds", type=int, default=3, help="with --against: runs of each")
    p.add_argument("--samples", type=Path, help=argparse.SUPPRESS)  # an --against side
    p.add_argument("--results", metavar="NAME", help="with --against: also write the rounds "
                   "as docs/results/NAME.json (`make results`)")
    p.add_argument("--note", action="append", default=[], metavar="TEXT",
                   help="with --results: a paragraph under the table (repeatable)")
    a = p.parse_args()
    if a.against:
        argv = ["--scenario", a.scenario, "--seeds", str(a.seeds), "--duration",
                str(a.duration)] + [f"--set={x}" for x in a.set]
        side_by_side(a.against, a.rounds, argv, a.scenario, a.results, tuple(a.note))
    else:
        main(a.scenario, a.seeds, a.duration, tuple(parse_setting(x) for x in a.set),
             a.samples)
