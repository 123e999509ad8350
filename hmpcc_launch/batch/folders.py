"""A sweep's folder: its lock (`hold`), its run folders prepared (`prepare_run`), recorded
(`write_meta`) and read back (`read_run`).  A run folder's ``sweep.json`` holds its cell,
controller, seed, outcome and the command that re-runs it alone."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
from collections.abc import Iterator
from pathlib import Path

from hmpcc.contract.scenario import Scenario, dump_scenario, load_scenario
from hmpcc_launch.batch.grid import SweepRun
from hmpcc_launch.batch.runner import RunOutcome
from hmpcc_launch.children import run_argv

META = "sweep.json"
LOCK = ".sweep.lock"


class FolderBusy(RuntimeError):
    """Another sweep is writing into this folder now."""


@contextlib.contextmanager
def hold(out: Path) -> Iterator[None]:
    """Hold `out` for one sweep: a second sweep into the same folder, on any host of a shared
    file system that honours locks, is refused instead of mixing its runs with ours."""
    out.mkdir(parents=True, exist_ok=True)
    with open(out / LOCK, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.seek(0)
            raise FolderBusy(f"--out {out}: another sweep is writing there now "
                             f"({f.read().strip() or 'unknown process'}); give another "
                             "--out") from None
        f.truncate(0)
        f.write(f"pid {os.getpid()} on {os.uname().nodename}\n")
        f.flush()
        try:
            yield
        finally:
            f.truncate(0)
            fcntl.flock(f, fcntl.LOCK_UN)


def prepare_run(root: Path, run: SweepRun, scenario: Scenario, resume: bool) -> bool:
    """Write the run folder's scenario.toml and a pending sweep.json; False if it is already
    done (with `resume`: a finished run of this very resolved scenario)."""
    run_dir = root / run.path
    if resume and read_run(run_dir).get("status") == "ok":
        if load_scenario(run_dir / "scenario.toml") == scenario:
            return False
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "summary.json").unlink(missing_ok=True)  # never another scenario's outcome
    dump_scenario(scenario, run_dir / "scenario.toml")
    write_meta(run_dir, run, "pending", 0, None)
    return True


def write_meta(run_dir: Path, run: SweepRun, status: str, attempts: int,
               outcome: RunOutcome | None) -> None:
    """RUN_DIR/sweep.json: the run, its status (pending | ok | failed) and outcome."""
    meta = {
        "cell": {k: v for k, v in run.cell},
        "controller": run.controller,
        "seed": run.seed,
        "status": status,
        "attempts": attempts,
        "exit_code": None if outcome is None else outcome.code,
        "message": None if outcome is None else outcome.message,
        "wall_s": None if outcome is None else outcome.wall_s,
        "command": " ".join(run_argv(run_dir / "scenario.toml", run_dir, inprocess=True,
                                     recorded=True)),
    }
    (run_dir / META).write_text(json.dumps(meta, indent=2) + "\n")


def read_run(run_dir: Path) -> dict:
    """A run folder's sweep.json with its summary (key "summary", when it finished); {} for a
    folder with no readable record (never prepared, or cut short while it was written)."""
    try:
        meta = json.loads((run_dir / META).read_text())
        if meta.get("status") == "ok":
            meta["summary"] = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return {}
    return meta
