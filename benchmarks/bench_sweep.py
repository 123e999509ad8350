"""The local executor of a sweep, measured: the standard library's process pool against Dask's
LocalCluster on this machine, side by side in one run (the choice in docs/sweeps.md).

For each backend, alternately (``--repeat``): the start-up (executor made until a first trivial
task has come back from every worker) and the wall time of the same N prepared in-process runs
submitted through `hmpcc_launch.batch.engine.run_tasks`, as runs per minute.

    python benchmarks/bench_sweep.py                       # 12 crowd runs of 3 s, 2 workers
    python benchmarks/bench_sweep.py --runs 24 --duration 5 --repeat 2
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hmpcc_launch.batch import folders  # noqa: E402
from hmpcc_launch.batch.engine import open_executor, run_tasks  # noqa: E402
from hmpcc_launch.batch.grid import plan_sweep  # noqa: E402
from hmpcc_launch.batch.runner import RunTask, run_task, unique_run_id  # noqa: E402


def ready(_: int) -> float:
    """A trivial task: a worker is up."""
    return time.time()


@contextmanager
def local_cluster(jobs: int):
    """Dask's LocalCluster of `jobs` one-thread worker processes, used through --cluster's
    path (open_executor with its address)."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster:  # no fixed port
        with open_executor(jobs, cluster.scheduler_address) as ex:
            yield ex


BACKENDS = {
    "process pool (stdlib, spawn)": lambda jobs: open_executor(jobs),
    "Dask LocalCluster": local_cluster,
}


def prepared_tasks(out: Path, args) -> list[RunTask]:
    settings = [("duration", args.duration), ("robots.count", args.robots)]
    planned = plan_sweep(args.scenario, [], ["hmpcc"], range(args.runs), settings)
    for run, scenario in planned:
        folders.prepare_run(out, run, scenario, resume=False)
    return [RunTask(str(out / run.path), True, False, unique_run_id("bench"), 0.0)
            for run, _ in planned]


def measure(name: str, args, out: Path) -> tuple[float, float]:
    """(start-up [s], runs per minute) of one backend."""
    tasks = prepared_tasks(out, args)
    t0 = time.perf_counter()
    with BACKENDS[name](args.jobs) as ex:
        list(ex.map(ready, range(args.jobs)))
        startup = time.perf_counter() - t0
        t1 = time.perf_counter()
        results = run_tasks(tasks, run_task, ex)
        wall = time.perf_counter() - t1
    failed = sum(not outcome.ok for outcome, _ in results)
    if failed:
        raise SystemExit(f"{name}: {failed} runs failed")
    return startup, 60.0 * len(tasks) / wall


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=12, help="runs per measurement")
    ap.add_argument("--jobs", type=int, default=2, help="workers of each backend")
    ap.add_argument("--scenario", default="crowd")
    ap.add_argument("--duration", type=float, default=3.0, help="[s] of each run")
    ap.add_argument("--robots", type=int, default=6)
    ap.add_argument("--repeat", type=int, default=1, help="alternate rounds")
    a = ap.parse_args()
    got: dict[str, list[tuple[float, float]]] = {name: [] for name in BACKENDS}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.repeat):
            for i, name in enumerate(BACKENDS):
                got[name].append(measure(name, a, Path(tmp, f"{r}-{i}")))
    print(f"{a.runs} runs of {a.scenario} ({a.robots} robots, {a.duration:g} s) on {a.jobs} "
          f"workers, {a.repeat} round(s), {time.perf_counter() - t0:.0f} s in all")
    print("| backend | start-up [s] | runs per minute |")
    print("|---|---|---|")
    for name, values in got.items():
        start = statistics.median(s for s, _ in values)
        rate = statistics.median(r for _, r in values)
        print(f"| {name} | {start:.2f} | {rate:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
