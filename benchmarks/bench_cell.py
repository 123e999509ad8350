"""Benchmark: a robot's limited cell and its integrals on typical cells (docs/design.md §4).

r = 2.5 m (R = 5 m), 0–5 sensed neighbours, the paper's density (2 components, cov 1.75 I) in a
10 × 10 m square, without and with a wall obstacle cutting the cell.  Prints p50 / p99 [ms] of
the cell geometry, the integrals and the whole `CellModel.compute`, over many evaluations.

    python benchmarks/bench_cell.py [--evaluations 1000] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from anywhere

import numpy as np  # noqa: E402

from agents.cell import CellModel  # noqa: E402
from hmpcc.contract.messages import RobotSpec, SensedView  # noqa: E402
from hmpcc.contract.scenario import EnvironmentConfig  # noqa: E402
from hmpcc.contract.scenario.model import environment_from  # noqa: E402
from hmpcc.model.density import Density  # noqa: E402
from hmpcc.model.geometry import (  # noqa: E402
    QUAD_SEGS,
    Environment,
    limited_voronoi_cells,
    voronoi_partition,
)
from hmpcc.model.quadrature import batch_moments  # noqa: E402

R = 5.0  # [m] sensing range
WALL = ((4.0, 0.0), (4.3, 0.0), (4.3, 6.0), (4.0, 6.0))  # [m] a wall as in the scenario example


def _spec(rng: np.random.Generator) -> RobotSpec:
    return RobotSpec(
        dt=0.1,
        boundary=np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]),
        density_weights=np.array([0.5, 0.5]),
        density_means=rng.uniform(1.0, 9.0, (2, 2)),
        density_covs=np.array([1.75 * np.eye(2)] * 2),
        dynamics="single_integrator",
        sensing_range=R,
        radius=0.1,
        u_min=np.array([-1.5, -1.5]),
        u_max=np.array([1.5, 1.5]),
        v_max=1.5,
        controller={},
    )


def _views(env: Environment, rng: np.random.Generator, n: int, near_wall: bool):
    views = []
    while len(views) < n:
        p = (
            np.array([rng.uniform(2.5, 5.5), rng.uniform(0.5, 6.0)])
            if near_wall
            else (rng.uniform(0.5, 9.5, 2))
        )
        if env.obstacle_distance(p[None])[0] < 0.3:
            continue
        k = int(rng.integers(0, 6))
        ang = rng.uniform(0.0, 2.0 * np.pi, k)
        dist = rng.uniform(0.5, R, k)
        nb = p + dist[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        ids = env.pieces_within(p, R)
        circles = env.circles[env.circles_within(p, R)]
        views.append(
            SensedView(
                robot=0,
                step=len(views),
                t=0.0,
                state=p,
                neighbor_ids=np.arange(k),
                neighbors=nb,
                human_ids=np.zeros(0, int),
                humans=np.zeros((0, 2)),
                obstacle_ids=ids,
                obstacles=tuple(env.all_pieces[i] for i in ids),
                circles=circles,
            )
        )
    return views


def _row(name: str, values: list[float]) -> str:
    v = np.asarray(values)
    return f"{name:<34s} p50 {np.percentile(v, 50):7.3f}  p99 {np.percentile(v, 99):7.3f} ms"


def main(evaluations: int, seed: int, quad_segs: int) -> None:
    rng = np.random.default_rng(seed)
    model = CellModel(_spec(rng), quad_segs=quad_segs)
    for label, cfg, near in (
        ("no obstacle", EnvironmentConfig(), False),
        ("wall cutting the cell", EnvironmentConfig(obstacles=(WALL,)), True),
    ):
        env = environment_from(cfg)
        views = _views(env, rng, evaluations, near)
        geometry, integrals, total, by_k = [], [], [], {}
        cut = 0
        for view in views:
            cell = model.compute(view)
            geometry.append(cell.cell_ms)
            integrals.append(cell.integrals_ms)
            total.append(cell.cell_ms + cell.integrals_ms)
            by_k.setdefault(len(view.neighbors), []).append(total[-1])
            cut += cell.polygon.geom_type != "Polygon" or len(view.obstacles) > 0
        print(
            f"{label}: {evaluations} cells, r = {R / 2} m, quad_segs = {model.quad_segs}, "
            f"{cut} with sensed obstacles"
        )
        print(_row("  cell geometry", geometry))
        print(_row("  integrals (mass, first, second)", integrals))
        print(_row("  total", total))
        for k in sorted(by_k):
            print(_row(f"    total, {k} neighbours", by_k[k]))


def world_metrics(rng: np.random.Generator, repeats: int = 20) -> None:
    """The world's per-step coverage work: unlimited and limited cells of N robots, batched."""
    env = environment_from(EnvironmentConfig(obstacles=(WALL,)))
    density = Density.from_arrays([0.5, 0.5], rng.uniform(1, 9, (2, 2)), [1.75 * np.eye(2)] * 2)
    for n in (6, 30):
        cells_ms, moments_ms = [], []
        for _ in range(repeats):
            pts = rng.uniform(0.5, 9.5, (n, 2))
            t0 = time.perf_counter()
            cells = voronoi_partition(pts, env.free) + limited_voronoi_cells(pts, R / 2, env.free)
            t1 = time.perf_counter()
            batch_moments(cells, density)
            t2 = time.perf_counter()
            cells_ms.append(1e3 * (t1 - t0))
            moments_ms.append(1e3 * (t2 - t1))
        print(f"world metrics, {n} robots (unlimited + limited cells, batched moments):")
        print(_row("  cells", cells_ms))
        print(_row("  batch_moments", moments_ms))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--evaluations", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quad-segs", type=int, default=QUAD_SEGS, help="disk segments / 4")
    args = parser.parse_args()
    main(args.evaluations, args.seed, args.quad_segs)
    world_metrics(np.random.default_rng(args.seed))
