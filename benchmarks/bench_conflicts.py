"""Safety on perturbed conflicts: the test battery's situations, each shaken N times.

The conflict battery (`tests/conflict_cases.py`) asserts thirteen hand-built situations exactly
as written. A controller can pass those and still fail next to them, so this benchmark draws N
variants of every case from a seed (`conflict_cases.variant`): every robot at a random heading
and moved up to 0.15 m (kept inside the square and D_s off the obstacles), every walker moved
up to 0.5 m and turned up to 0.2 rad, all scaled by ``--spread``. Everything else is the case's
own (walkers at 1 m/s, straight, bouncing off walls). Each variant runs in-process for every
dynamics x alpha x controller on the same draw.

Prints, per (dynamics, alpha, controller): contact-free and D_s-intrusion-free rates with
Wilson 95 % intervals and the closest distance; ``--detail`` lists the variants that came
inside D_s (case, variant, closest) so that one can be replayed. Numbers only, no assertions:
a perturbed walker can start too close for any escape, which the battery's cases rule out.
``--oracle`` tells the two apart: it also says of every run whether an ideal single integrator
that knew every walker's path could have kept outside D_s (`escape_oracle.escapable`).

    python benchmarks/bench_conflicts.py --variants 10 --jobs 2          # ~5 min here
    python benchmarks/bench_conflicts.py --variants 10 --spread 2.5 --controllers hmpcc
    python benchmarks/bench_conflicts.py --variants 5 --dynamics unicycle --detail --oracle
    python benchmarks/bench_conflicts.py --variants 10 --controllers hmpcc --safety contingency
    python benchmarks/bench_conflicts.py --variants 10 --controllers hmpcc --escape away
    python benchmarks/bench_conflicts.py --variants 10 --cluster tcp://HOST:8786  # on Dask

The runs go through the batch engine (`hmpcc_launch.batch.engine`): ``--jobs`` local
processes, or a Dask scheduler with ``--cluster`` (workers with this repository on their
PYTHONPATH: the cases live in tests/conflict_cases.py).
"""

from __future__ import annotations

import argparse
import logging
import math
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.bench_safety import TOLERANCE, wilson  # noqa: E402
from hmpcc.contract.scenario.config import ESCAPE_TARGETS, SAFETY_MODES  # noqa: E402
from hmpcc_launch.batch.engine import open_executor  # noqa: E402
from tests.conflict_cases import CASES, SAFETY_DISTANCE, scenario_table, variant  # noqa: E402


def one_run(job: tuple) -> dict:
    case_index, index, spread, dynamics, alpha, controller, safety, escape, oracle = job
    logging.disable(logging.WARNING)
    from benchmarks.escape_oracle import CrowdPaths, every_robot_escapes
    from hmpcc.contract.scenario import resolve, scenario_from_dict
    from hmpcc.contract.scenario.config import default_input_bounds
    from hmpcc_launch.inprocess import run_inprocess

    case = variant(CASES[case_index], index, spread)
    hmpcc = controller == "hmpcc"
    table = scenario_table(case, dynamics, alpha, controller, safety if hmpcc else None,
                           escape if hmpcc else None)
    s = resolve(scenario_from_dict(table, case.name))
    crowd = CrowdPaths() if oracle else None  # the walkers' true paths (they ignore robots)
    summary = run_inprocess(s, None, progress=False, observe=crowd)
    d = summary["min_distances"]["robot_human"]
    row = {"case": case.name, "variant": index, "dynamics": dynamics, "alpha": alpha,
           "controller": controller, "contact": s.robots.radius + s.humans.radius,
           "closest": math.inf if d is None else d, "escapable": None}
    if crowd is not None:  # every robot alone (robots ignored): an upper bound on the run
        speed = float(min(default_input_bounds("single_integrator")[1]))
        row["escapable"] = every_robot_escapes(s, case.robots, crowd.people, speed)
    return row


def print_row(cell: list[dict]) -> None:
    r0, n = cell[0], len(cell)
    free = sum(r["closest"] >= r["contact"] for r in cell)
    clear = sum(r["closest"] >= SAFETY_DISTANCE - TOLERANCE for r in cell)
    (lo1, hi1), (lo2, hi2) = wilson(free, n), wilson(clear, n)
    closest = [r["closest"] for r in cell]
    alpha = f"{r0['alpha']:g}" if r0["controller"] == "hmpcc" else "-"
    print(f"| {r0['dynamics']} | {alpha} | {r0['controller']} | {free}/{n} [{lo1:.2f}, "
          f"{hi1:.2f}] | {clear}/{n} [{lo2:.2f}, {hi2:.2f}] | {min(closest):.3f} / "
          f"{statistics.median(closest):.3f} |", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", type=int, default=10, help="N perturbations per case")
    ap.add_argument("--first-variant", type=int, default=0)
    ap.add_argument("--spread", type=float, default=1.0, help="scale of the perturbations")
    ap.add_argument("--dynamics", nargs="+",
                    default=["unicycle", "single_integrator", "double_integrator"])
    ap.add_argument("--alpha", type=float, nargs="+", default=[0.1, 0.01])
    ap.add_argument("--controllers", nargs="+", default=["hmpcc", "baseline"])
    ap.add_argument("--cases", nargs="+", default=[c.name for c in CASES])
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--cluster", metavar="ADDRESS", help="tcp://HOST:PORT of a Dask scheduler")
    ap.add_argument("--detail", action="store_true", help="list the variants inside D_s")
    ap.add_argument("--oracle", action="store_true",
                    help="also say of each run whether an ideal single integrator knowing "
                         "every walker's path could have kept outside D_s (escape_oracle.py)")
    ap.add_argument("--safety", choices=SAFETY_MODES, default=None,
                    help="HMPCC's controller.safety (default: the scenario default)")
    ap.add_argument("--escape", choices=ESCAPE_TARGETS, default=None,
                    help="HMPCC's controller.escape (default: the scenario default)")
    a = ap.parse_args()
    names = [c.name for c in CASES]
    unknown = sorted(set(a.cases) - set(names))
    if unknown:
        ap.error(f"unknown case(s) {unknown}; the cases are {names}")
    cases = [names.index(c) for c in a.cases]
    variants = range(a.first_variant, a.first_variant + a.variants)
    print(f"{len(cases)} cases x {a.variants} variants per cell, spread {a.spread:g}")
    print("| dynamics | alpha | controller | contact-free [95 % CI] | intrusion-free [95 % CI] "
          "| closest min / median [m] |")
    print("|---|---|---|---|---|---|", flush=True)
    rows = []
    with open_executor(a.jobs, a.cluster) as pool:
        for dyn in a.dynamics:
            for c in a.controllers:  # the baseline has no risk level: once, alpha "-"
                for al in a.alpha if c == "hmpcc" else a.alpha[:1]:
                    jobs = [(i, v, a.spread, dyn, al, c, a.safety, a.escape, a.oracle)
                            for i in cases for v in variants]
                    cell = list(pool.map(one_run, jobs))
                    print_row(cell)
                    rows += cell
    inside = [r for r in rows if r["closest"] < SAFETY_DISTANCE - TOLERANCE]
    if a.detail:
        for r in inside:
            alpha = f"{r['alpha']:g}" if r["controller"] == "hmpcc" else "-"
            could = ("" if r["escapable"] is None else
                     "; escapable" if r["escapable"] else "; not escapable")
            print(f"{r['dynamics']} alpha {alpha} {r['controller']} {r['case']} variant "
                  f"{r['variant']}: closest {r['closest']:.3f} m{could}")
    if a.oracle:
        lost = sorted({(r["case"], r["variant"]) for r in rows if r["escapable"] is False})
        print(f"{len(inside)} runs inside D_s, {sum(bool(r['escapable']) for r in inside)} of "
              f"them escapable by an ideal single integrator with perfect foresight; variants "
              f"no robot could keep outside D_s: {lost or 'none'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
