"""One run of a batch (`run_task`): a prepared folder's scenario.toml run in-process (in this
worker process) or as a ``launch.py run`` of its own (its own run id and port).

On a cluster the worker may not share the client's file system: a shipped task (``ship``)
carries its scenario's text, runs in a scratch folder of the worker and returns the folder's
files in its outcome, which the client writes into the run folder (`write_files`).
"""

from __future__ import annotations

import signal
import socket
import subprocess
import tempfile
import time
import uuid
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from hmpcc.contract.scenario import load_scenario
from hmpcc_launch.children import ROOT, child_env, run_argv


@dataclass(frozen=True, slots=True)
class RunTask:
    """What a worker needs to run one prepared folder (scenario.toml written)."""

    run_dir: str
    inprocess: bool
    record_plans: bool
    run_id: str  # Zenoh key space of a distributed run (`unique_run_id`)
    timeout: float  # [s] a distributed run is stopped after this
    scenario_text: str | None = None  # set: shipped (run in a scratch folder, files returned)


@dataclass(frozen=True, slots=True)
class RunOutcome:
    ok: bool
    code: int  # the exit code (0 ok; -1: an exception in the worker; -2: timed out)
    message: str  # the last lines of the run's stderr, or the exception
    wall_s: float  # [s] as seen by the worker, process start-up included
    files: tuple[tuple[str, bytes], ...] = ()  # a shipped run's folder: (relative path, bytes)


def unique_run_id(prefix: str) -> str:
    """A run id no other batch uses, on any host (the key space ``hmpcc/<id>/``)."""
    return f"{prefix}-{uuid.uuid4().hex[:12]}"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tail(text: str, lines: int = 3) -> str:
    return " | ".join(line.strip() for line in text.strip().splitlines()[-lines:])


def run_task(task: RunTask) -> RunOutcome:
    """Run one task; never raises (a failure is an outcome)."""
    if task.scenario_text is None:
        return _run_in(task, Path(task.run_dir))
    with tempfile.TemporaryDirectory(prefix="hmpcc-run-") as scratch:
        run_dir = Path(scratch)
        (run_dir / "scenario.toml").write_text(task.scenario_text)
        outcome = _run_in(task, run_dir)
        files = tuple((p.relative_to(run_dir).as_posix(), p.read_bytes())
                      for p in sorted(run_dir.rglob("*")) if p.is_file())
        return RunOutcome(outcome.ok, outcome.code, outcome.message, outcome.wall_s, files)


def _run_in(task: RunTask, run_dir: Path) -> RunOutcome:
    t0 = time.perf_counter()
    summary = run_dir / "summary.json"
    try:
        if summary.exists():
            summary.unlink()  # a stale summary must not pass for this attempt's
        if task.inprocess:
            # here, not at the top: a distributed batch never loads the simulation
            from hmpcc_launch.inprocess import run_inprocess

            run_inprocess(load_scenario(run_dir / "scenario.toml"), run_dir,
                          record_plans=task.record_plans, progress=False)
            code, message = 0, ""
        else:
            code, message = _run_distributed(task, run_dir)
    except Exception as e:  # noqa: BLE001 - a worker reports, the scheduler decides
        code, message = -1, f"{type(e).__name__}: {e}"
    ok = code == 0 and summary.exists()
    if code == 0 and not ok:
        message = "exit 0 but no summary.json"
    return RunOutcome(ok, code, message, time.perf_counter() - t0)


def _run_distributed(task: RunTask, run_dir: Path) -> tuple[int, str]:
    cmd = run_argv(run_dir / "scenario.toml", run_dir, run_id=task.run_id,
                   listen=f"tcp/127.0.0.1:{_free_port()}", quiet=True, json=True,
                   record_plans=task.record_plans)
    proc = subprocess.Popen(
        cmd, cwd=ROOT, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        _, err = proc.communicate(timeout=task.timeout)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # launch.py stops its world and robots on SIGINT
        try:
            _, err = proc.communicate(timeout=30.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        return -2, f"timed out after {task.timeout:.0f} s; {_tail(err)}"
    return proc.returncode, _tail(err)


def write_files(run_dir: Path, outcome: RunOutcome) -> RunOutcome:
    """Write a shipped outcome's files into `run_dir`; the outcome (failed if a file name
    would leave the folder: such a message is not written, and counted as the run's failure)."""
    for name, data in outcome.files:
        rel = PurePosixPath(name)
        if rel.is_absolute() or ".." in rel.parts or not rel.parts:
            return RunOutcome(False, -1, f"a returned file {name!r} is outside its run folder",
                              outcome.wall_s)
    for name, data in outcome.files:
        path = run_dir / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    return RunOutcome(outcome.ok, outcome.code, outcome.message, outcome.wall_s)
