"""One run of an experiment in a prepared folder (`run_task`), and the executor running them."""

from __future__ import annotations

import signal
import socket
import subprocess
import time
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path

from hmpcc.contract.scenario import load_scenario
from hmpcc_launch.children import ROOT, child_env, run_argv
from hmpcc_launch.experiments.scheduler import RunOutcome


@dataclass(frozen=True, slots=True)
class RunTask:
    """What a worker needs to run one prepared folder (scenario.toml written)."""

    run_dir: str
    inprocess: bool
    record_plans: bool
    run_id: str  # Zenoh key space of a distributed run
    timeout: float  # [s] a distributed run is stopped after this


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tail(text: str, lines: int = 3) -> str:
    return " | ".join(line.strip() for line in text.strip().splitlines()[-lines:])


def run_task(task: RunTask) -> RunOutcome:
    """Run one prepared folder; never raises (a failure is an outcome)."""
    t0 = time.perf_counter()
    run_dir = Path(task.run_dir)
    summary = run_dir / "summary.json"
    try:
        if summary.exists():
            summary.unlink()  # a stale summary must not pass for this attempt's
        if task.inprocess:
            # here, not at the top: a distributed experiment never loads the simulation
            from hmpcc_launch.inprocess import run_inprocess

            run_inprocess(
                load_scenario(run_dir / "scenario.toml"),
                run_dir,
                record_plans=task.record_plans,
                progress=False,
            )
            code, message = 0, ""
        else:
            code, message = _run_distributed(task)
    except Exception as e:  # noqa: BLE001 - a worker reports, the scheduler decides
        code, message = -1, f"{type(e).__name__}: {e}"
    ok = code == 0 and summary.exists()
    if code == 0 and not ok:
        message = "exit 0 but no summary.json"
    return RunOutcome(ok, code, message, time.perf_counter() - t0)


def _run_distributed(task: RunTask) -> tuple[int, str]:
    run_dir = Path(task.run_dir)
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


def executor(inprocess: bool, jobs: int) -> Executor:
    """`jobs` workers: processes for in-process runs, threads that wait on `launch.py run`."""
    if inprocess:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # spawn: a clean interpreter per worker (no forked threads); it imports once
        return ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"))
    from concurrent.futures import ThreadPoolExecutor

    return ThreadPoolExecutor(jobs)  # each thread waits on its own `launch.py run` subprocess
