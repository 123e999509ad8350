"""An experiment end to end (`run_experiment`): plan, run each set (`run_set`), collect,
aggregate, write the results and draw the figures."""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hmpcc.contract.scenario import check_plugins
from hmpcc.progress import Progress
from hmpcc_launch.batch.engine import open_executor, run_tasks
from hmpcc_launch.batch.runner import RunTask, run_task, unique_run_id, write_files
from hmpcc_launch.experiments.catalog import SETS
from hmpcc_launch.experiments.folders import collect, prepare_run, write_meta
from hmpcc_launch.experiments.planning import RunSpec, make_scenario, plan_runs
from hmpcc_launch.experiments.report import write_manifest, write_results
from hmpcc_launch.experiments.stats import SetTiming, aggregate

log = logging.getLogger("hmpcc.experiment")


@dataclass(frozen=True, slots=True)
class ExperimentResult:
    """What an experiment wrote: per-set timings, the result tables, the figures, the failures."""

    timings: list[SetTiming]
    csv_path: Path
    md_path: Path
    figures: list[Path]
    failed: list[dict]  # the runs that failed twice (folder records of `collect`)

    @property
    def code(self) -> int:
        """The exit code: 0 if every run finished."""
        return 1 if self.failed else 0


def _tasks(root: Path, todo: Sequence[RunSpec], inprocess: bool, ship: bool) -> list[RunTask]:
    """One task per run; `ship`: the scenario travels with it (a cluster's worker may not see
    this file system) and the run's files come back in its outcome."""
    return [
        RunTask(
            str(root / s.path),
            inprocess,
            s.record_plans,
            unique_run_id("exp"),
            timeout=max(300.0, 60.0 * s.duration),
            scenario_text=(root / s.path / "scenario.toml").read_text() if ship else None,
        )
        for s in todo
    ]


def run_set(
    root: Path,
    specs: list[RunSpec],
    *,
    inprocess: bool,
    jobs: int,
    resume: bool,
    progress: bool,
    label: str,
    cluster: str | None = None,
) -> SetTiming:
    """Prepare and run the runs of one set (on the Dask scheduler `cluster` if given); record
    every outcome in its experiment.json."""
    timing = SetTiming(label, runs=len(specs))
    t0 = time.perf_counter()
    todo = [s for s in specs if prepare_run(root, s, inprocess, resume)]
    tasks = _tasks(root, todo, inprocess, ship=cluster is not None)
    skipped = len(specs) - len(todo)
    if skipped:
        log.warning("%s: %d runs already done (--resume), %d to run", label, skipped, len(todo))
    bar = Progress(len(specs), enabled=progress, label=f"{label}: runs", unit="run")
    done = skipped

    def on_retry(i, outcome):
        log.warning(
            "run %s failed (exit %d: %s); retrying once",
            todo[i].path,
            outcome.code,
            outcome.message,
        )

    def on_done(i, outcome, used):
        nonlocal done
        done += 1
        outcome = write_files(root / todo[i].path, outcome)
        status = "ok" if outcome.ok else "failed"
        run_id = tasks[i].run_id if not inprocess else None
        write_meta(root / todo[i].path, todo[i], inprocess, status, used, outcome, run_id)
        if outcome.ok:
            timing.run_wall.append(outcome.wall_s)
        else:
            timing.failed += 1
            log.error(
                "run %s FAILED twice (exit %d: %s); not counted",
                todo[i].path,
                outcome.code,
                outcome.message,
            )
        bar.update(done, f"failed {timing.failed}" if timing.failed else "")

    bar.update(done)
    if tasks:
        workers = max(1, min(jobs, len(tasks)))
        with open_executor(workers, cluster, threads=not inprocess) as ex:
            run_tasks(tasks, run_task, ex, on_done=on_done, on_retry=on_retry)
    bar.close()
    timing.wall_s = time.perf_counter() - t0
    return timing


def _run_sets(out: Path, specs: list[RunSpec], *, inprocess: bool, jobs: int, resume: bool,
              progress: bool, cluster: str | None) -> list[tuple[str, SetTiming]]:
    """Run every set of `specs`; (set name, timing) of each, wall time kept in timing.json."""
    # wall time per set, kept across --resume (a resumed set adds its new wall time)
    timing_file = out / "timing.json"
    saved = json.loads(timing_file.read_text()) if resume and timing_file.exists() else {}
    timings = []
    for set_name in SETS:
        set_specs = [s for s in specs if s.set == set_name]
        if not set_specs:
            continue
        t = run_set(
            out,
            set_specs,
            inprocess=inprocess,
            jobs=jobs,
            resume=resume,
            progress=progress,
            label=f"set {SETS[set_name].paper} ({set_name})",
            cluster=cluster,
        )
        t.wall_s += saved.get(set_name, {}).get("wall_s", 0.0)
        saved[set_name] = {"label": t.name, "runs": t.runs, "wall_s": t.wall_s}
        timing_file.write_text(json.dumps(saved, indent=2) + "\n")
        timings.append((set_name, t))
    return timings


def _figures(out: Path, records: list[dict], rows: list[dict]) -> list[Path]:
    # here, not at the top: matplotlib only when the figures are drawn
    from hmpcc_launch.plots.canvas import PlotError
    from hmpcc_launch.plots.paper import experiment_figures

    try:
        return experiment_figures(out, records, rows)
    except PlotError as e:
        log.error("no figures: %s", e)
        return []


def run_experiment(
    name: str,
    out: Path,
    *,
    runs: int = 10,
    duration: float | None = None,
    robots: Sequence[int] | None = None,
    controllers: Sequence[str] | None = None,
    settings: Sequence[tuple[str, object]] = (),
    jobs: int = 2,
    inprocess: bool = False,
    resume: bool = False,
    figures: bool = True,
    progress: bool = True,
    command: str = "",
    cluster: str | None = None,
) -> ExperimentResult:
    """Run experiment `name` into `out`, write results and figures (duration [s]).

    `cluster`: the ``tcp://HOST:PORT`` of a Dask scheduler that runs the runs (`jobs` is then
    unused); else `jobs` local workers.

    `controllers` replaces the sets' controllers (labels or a user's package.module:Name, each
    with its own rows in the results), `settings` (``--set`` pairs) apply to every run.  Raises
    ValueError (ScenarioError, PluginError) for a bad name, count, duration, setting or
    controller, before anything is written.
    """
    specs = plan_runs(name, runs, robots=robots, duration=duration, controllers=controllers,
                      settings=settings)
    if jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {jobs}")
    for spec in {s.controller: s for s in specs}.values():  # one run per controller
        check_plugins(make_scenario(spec).controller)
    out.mkdir(parents=True, exist_ok=True)
    named = _run_sets(out, specs, inprocess=inprocess, jobs=jobs, resume=resume,
                      progress=progress, cluster=cluster)
    records, failed = collect(out)
    wanted = {(s.set, s.config, s.controller, s.seed) for s in specs}
    records = [r for r in records if (r["set"], r["config"], r["controller"], r["seed"]) in wanted]
    failed = [r for r in failed if (r["set"], r["config"], r["controller"], r["seed"]) in wanted]
    for set_name, t in named:  # from the run folders, so that resumed runs count too
        t.failed = sum(r["set"] == set_name for r in failed)
        t.run_wall = [r["wall_s"] for r in records if r["set"] == set_name and r.get("wall_s")]
    timings = [t for _, t in named]
    rows = aggregate(records, failed)
    figs = _figures(out, records, rows) if figures else []
    write_manifest(out, records, failed)
    mode = "in-process" if inprocess else "distributed (one process per robot over Zenoh)"
    if cluster is not None:
        mode += f" on the Dask cluster {cluster}"
    csv_path, md_path = write_results(
        out, rows, timings, command=command, mode=mode, failed=failed, figures=figs
    )
    return ExperimentResult(timings, csv_path, md_path, figs, failed)
