"""`launch.py sweep` end to end (`run_sweep`): plan and check every run, prepare the folders,
run what is missing through the batch engine, write the tables.

The tables are written from the run folders, not from what this process saw, so that a resumed
sweep's tables hold every run, and a sweep's result is the same whichever workers ran it.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path

from hmpcc.contract.scenario import Scenario, check_plugins
from hmpcc.progress import Progress
from hmpcc_launch.batch import folders, tables
from hmpcc_launch.batch.engine import open_executor, run_tasks
from hmpcc_launch.batch.grid import Axis, SweepRun, plan_sweep
from hmpcc_launch.batch.runner import RunTask, run_task, unique_run_id, write_files

log = logging.getLogger("hmpcc.sweep")
PLAN = "plan.json"  # the sweep's own record: scenario, grid, controllers, seeds, command
CELLS_NOTE = ("*contact-free*: no contact with a human; *intrusion-free*: never closer to a "
              "human than D_s - 1 mm. Brackets: Wilson 95 % intervals. E: the final coverage "
              "share, mean over the finished runs; closest human: each run's closest approach "
              "[m], mean over the runs with humans.\n")


@dataclass(frozen=True, slots=True)
class SweepResult:
    runs_csv: Path
    cells_csv: Path
    cells_md: Path
    table: str  # cells.md's table
    ran: int  # runs run by this call (the others were kept by --resume)
    failed: int  # runs that failed twice

    @property
    def code(self) -> int:
        """The exit code: 0 if every run finished."""
        return 1 if self.failed else 0


def run_sweep(source: str, out: Path, *, axes: Sequence[Axis] = (),
              controllers: Sequence[str] = ("hmpcc",), seeds: Sequence[int] = (0,),
              settings: Sequence[tuple[str, object]] = (), jobs: int = 2,
              cluster: str | None = None, resume: bool = False, progress: bool = True,
              command: str = "") -> SweepResult:
    """Run every combination of the grid `axes` x `controllers` x `seeds` of scenario `source`
    (a built-in name or a TOML path) with the ``--set`` `settings`, into `out`.

    In-process runs, `jobs` local worker processes or the Dask scheduler at `cluster`.  Raises
    ScenarioError, PluginError or ValueError naming the key or the flag before anything is
    written, FolderBusy if another sweep writes into `out`, ClusterError if `cluster` cannot
    be used.
    """
    if jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {jobs}")
    planned = plan_sweep(source, axes, controllers, seeds, settings)
    for _, scenario in {run.controller: (run, s) for run, s in planned}.values():
        check_plugins(scenario.controller)  # a user's controller imports, before any run
    # the executor first: an unreachable cluster is refused before anything is written (a
    # local pool starts its processes only at the first run)
    with open_executor(min(jobs, len(planned)), cluster) as ex, folders.hold(out):
        _write_plan(out, source, axes, controllers, seeds, settings, command)
        todo = [(run, s) for run, s in planned if folders.prepare_run(out, run, s, resume)]
        if len(todo) < len(planned):
            log.warning("%d runs already done (--resume), %d to run", len(planned) - len(todo),
                        len(todo))
        failed = _run(out, todo, len(planned), ex, ship=cluster is not None,
                      progress=progress)
        return _write_tables(out, planned, axes, ran=len(todo), failed=failed)


def _write_plan(out: Path, source: str, axes, controllers, seeds, settings, command) -> None:
    plan = {"scenario": source, "grid": {a.key: list(a.values) for a in axes},
            "controllers": list(controllers), "seeds": list(seeds),
            "settings": {k: v for k, v in settings}, "command": command}
    (out / PLAN).write_text(json.dumps(plan, indent=2) + "\n")


def _run(out: Path, todo: list[tuple[SweepRun, Scenario]], total: int, ex: Executor, *,
         ship: bool, progress: bool) -> int:
    """Run `todo` on `ex`, each result written as it arrives; the number that failed twice.
    `ship`: the scenarios travel with the tasks (a cluster's worker may not see this file
    system) and the run folders' files come back in the outcomes."""
    tasks = [RunTask(str(out / run.path), True, False, unique_run_id("sweep"), timeout=0.0,
                     scenario_text=(out / run.path / "scenario.toml").read_text()
                     if ship else None) for run, _ in todo]
    bar = Progress(total, enabled=progress, label="sweep: runs", unit="run")
    done, failed = total - len(todo), 0

    def on_retry(i, outcome):
        log.warning("run %s failed (exit %d: %s); retrying once", todo[i][0].path, outcome.code,
                    outcome.message)

    def on_done(i, outcome, used):
        nonlocal done, failed
        run_dir = out / todo[i][0].path
        outcome = write_files(run_dir, outcome)
        folders.write_meta(run_dir, todo[i][0], "ok" if outcome.ok else "failed", used, outcome)
        done += 1
        if not outcome.ok:
            failed += 1
            log.error("run %s FAILED twice (exit %d: %s)", todo[i][0].path, outcome.code,
                      outcome.message)
        bar.update(done, f"failed {failed}" if failed else "")

    bar.update(done)
    run_tasks(tasks, run_task, ex, on_done=on_done, on_retry=on_retry)
    bar.close()
    return failed


def _write_tables(out: Path, planned: list[tuple[SweepRun, Scenario]], axes: Sequence[Axis],
                  *, ran: int, failed: int) -> SweepResult:
    keys = [a.key for a in axes]
    rows = [tables.run_row(run, folders.read_run(out / run.path), run.path.as_posix())
            for run, _ in planned]
    safety = [s.controller.safety_distance for _, s in planned]
    cells = tables.cell_rows(keys, rows, safety)
    runs_csv = tables.write_csv(out / "runs.csv", [*keys, *tables.RUN_COLUMNS,
                                                   *tables.TRAILING], rows)
    cells_csv = tables.write_csv(out / "cells.csv", [*keys, *tables.CELL_COLUMNS], cells)
    table = tables.cells_markdown(keys, cells)
    cells_md = out / "cells.md"
    cells_md.write_text(f"# Sweep cells\n\n{CELLS_NOTE}\n{table}")
    missing = sum(r["status"] != "ok" for r in rows)
    return SweepResult(runs_csv, cells_csv, cells_md, table, ran, max(failed, missing))
