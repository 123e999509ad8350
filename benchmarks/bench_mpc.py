"""Benchmark: one robot's HMPCC solve (SQP on OSQP, T = 10) for each dynamics (docs/design.md §4).

Each case runs ``--solves`` warm-started consecutive solves in closed loop (the robot applies
u^0): the centroid circles slowly, and in the "full" case 3 humans walk across (constant
velocity predictions, Sigma^j = 0.1 (j + 1) I), 2 obstacles (a box and a circle) stand nearby and
2 neighbours move with the robot. Prints p50 / p99 [ms] of ``HmpccMpc.solve``, the split into
per-solve geometry ("setup"), rows and values ("linearize"), ``osqp.update`` and ``osqp.solve``
(means per solve [ms]), the SQP and OSQP iterations, and the fallbacks.

    python benchmarks/bench_mpc.py [--solves 500] [--seed 0] [--cpu]
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from anywhere

import numpy as np  # noqa: E402

from agents.mpc import HmpccMpc, convex_halfplanes  # noqa: E402
from hmpcc.contract.scenario import ControllerConfig  # noqa: E402
from hmpcc.model.dynamics import DYNAMICS_NAMES, make_dynamics  # noqa: E402

DT = 0.1  # [s]
T = 10
SQUARE = ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0))  # [m]
BOX = np.array([[6.0, 6.5], [6.8, 6.5], [6.8, 7.3], [6.0, 7.3]])  # [m]
CIRCLES = np.array([[3.0, 7.0, 0.3]])  # [m]


def _humans(k: int, rng: np.random.Generator, state: dict) -> tuple[np.ndarray, np.ndarray]:
    """3 humans at 1 m/s with a little heading noise, bouncing off the square; predictions."""
    state["heading"] += rng.normal(0.0, 0.1, 3)
    vel = np.stack([np.cos(state["heading"]), np.sin(state["heading"])], axis=1)  # [m/s]
    state["xy"] += vel * DT
    out = (state["xy"] < 0.5) | (state["xy"] > 9.5)
    state["heading"] = np.where(out.any(axis=1), state["heading"] + np.pi, state["heading"])
    state["xy"] = np.clip(state["xy"], 0.5, 9.5)
    j = np.arange(1, T + 1)
    means = state["xy"][:, None, :] + (j[None, :, None] * DT) * vel[:, None, :]
    covs = (0.1 + 0.1 * j)[None, :, None, None] * np.eye(2) * np.ones((3, 1, 1, 1))
    return means, covs


def run(name: str, full: bool, solves: int, seed: int, timer) -> dict:
    rng = np.random.default_rng(seed)
    dyn = make_dynamics(name)
    lo, hi = dyn.default_bounds()
    boundary = convex_halfplanes(SQUARE)
    mpc = HmpccMpc(dyn, ControllerConfig(), DT, lo, hi, 1.5, 0.1, boundary, clock=timer)
    x = dyn.initial_state([2.0, 2.0, 0.0])
    humans = {
        "xy": np.array([[8.0, 2.0], [2.0, 8.0], [5.0, 9.0]]),
        "heading": np.array([np.pi, -np.pi / 2, -np.pi / 2]),
    }
    total, parts, sqp, qp, fallbacks = [], {}, [], [], 0
    for k in range(solves):
        c = np.array([5.0 + 2.0 * np.cos(k / 60), 5.0 + 2.0 * np.sin(k / 60)])  # [m]
        if full:
            means, covs = _humans(k, rng, humans)
            neighbors = x[:2] + np.array([[1.4, 0.4], [-0.6, -1.5]])
            args = ((BOX,), CIRCLES, neighbors, means, covs)
        else:
            args = ()
        t0 = timer()
        plan = mpc.solve(x, c, 1.0, *args)
        total.append(1e3 * (timer() - t0))
        for key in ("setup", "linearize", "update", "solve"):
            parts.setdefault(key, []).append(plan.timings[key])
        sqp.append(plan.iterations)
        qp.append(plan.qp_iterations)
        fallbacks += plan.fallback
        x = dyn.saturate_state(dyn.step(x, plan.u[0], DT), 1.5)
    total = np.array(total)
    return {
        "p50": np.percentile(total, 50),
        "p99": np.percentile(total, 99),
        "max": total.max(),
        "parts": {key: float(np.mean(v)) for key, v in parts.items()},
        "sqp": float(np.mean(sqp)),
        "qp_mean": float(np.mean(qp)),
        "qp_p99": float(np.percentile(qp, 99)),
        "fallbacks": fallbacks,
        "nnz": mpc.nnz,
        "shape": mpc.shape,
    }


def main(solves: int, seed: int, cpu: bool) -> None:
    logging.basicConfig(level=logging.ERROR)
    # CPU time of this process: what a loaded machine does not inflate
    timer = time.process_time if cpu else time.perf_counter
    clock = "CPU time (process_time)" if cpu else "wall time"
    print(f"HmpccMpc.solve, T = {T}, {solves} warm-started consecutive solves per case, {clock}")
    head = (
        f"{'dynamics':18s} {'case':14s} {'p50':>6s} {'p99':>6s} {'max':>6s} | "
        f"{'setup':>6s} {'linear':>6s} {'update':>6s} {'solve':>6s} | "
        f"{'SQP':>4s} {'QP it':>6s} {'QP p99':>6s} {'fb':>3s}  (n, m) nnz(A, P)"
    )
    print(head)
    for name in DYNAMICS_NAMES:
        for full in (False, True):
            r = run(name, full, solves, seed, timer)
            p = r["parts"]
            case = "3h+2obs+2nbr" if full else "free"
            print(
                f"{name:18s} {case:14s} {r['p50']:6.3f} {r['p99']:6.3f} {r['max']:6.2f} | "
                f"{p['setup']:6.3f} {p['linearize']:6.3f} {p['update']:6.3f} "
                f"{p['solve']:6.3f} | {r['sqp']:4.2f} {r['qp_mean']:6.1f} {r['qp_p99']:6.0f} "
                f"{r['fallbacks']:3d}  {r['shape']} {r['nnz']}"
            )
    print(
        "times [ms]: p50/p99/max of the whole solve; setup/linear/update/solve are means per "
        "solve (linear = rows, values and bounds of every SQP iteration)"
    )


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solves", type=int, default=500, help="consecutive solves per case")
    parser.add_argument("--seed", type=int, default=0, help="seed of the human motion")
    parser.add_argument(
        "--cpu",
        action="store_true",
        help="time with the process CPU clock (for a shared, loaded machine)",
    )
    args = parser.parse_args()
    main(args.solves, args.seed, args.cpu)
