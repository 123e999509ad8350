"""The one executor every batch of runs goes through (`open_executor`), and the loop that
submits the runs to it (`run_tasks`).

Locally, a standard-library pool: spawned processes for in-process runs (a clean interpreter
each, no forked threads), threads for runs that are ``launch.py run`` subprocesses of their own.
With a cluster address, a Dask distributed client's `concurrent.futures` executor: the same
interface, so that a batch does not know where its runs go.  Dask is imported only then (the
optional extra ``cluster``).  Why the local default is not Dask's LocalCluster: docs/sweeps.md.
"""

from __future__ import annotations

import contextlib
import multiprocessing
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import (
    FIRST_COMPLETED,
    Executor,
    Future,
    ProcessPoolExecutor,
    ThreadPoolExecutor,
    wait,
)
from concurrent.futures.process import BrokenProcessPool

from hmpcc_launch.batch.runner import RunOutcome

ATTEMPTS = 2  # a failed run is retried once (a lost Dask worker's runs are re-run by Dask)
CONNECT_TIMEOUT = 30.0  # [s] to reach a cluster's scheduler


class ClusterError(RuntimeError):
    """The cluster cannot be used: Dask missing, or its scheduler unreachable."""


@contextlib.contextmanager
def open_executor(jobs: int, cluster: str | None = None, *, threads: bool = False
                  ) -> Iterator[Executor]:
    """An executor for a batch: `cluster` (``tcp://HOST:PORT`` of a Dask scheduler), else
    `jobs` local workers, threads if `threads` (each waits on a subprocess) else processes.

    Every task submitted to a cluster gets a key of its own (``pure=False``): two batches on
    one scheduler never share a result.
    """
    if cluster is not None:
        client = _dask_client(cluster)
        try:
            yield client.get_executor(pure=False)
        finally:
            client.close()
        return
    if jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {jobs}")
    pool: Executor = ThreadPoolExecutor(jobs) if threads else RenewingProcessPool(jobs)
    with pool:
        yield pool


class RenewingProcessPool(Executor):
    """`jobs` spawned processes (a clean interpreter each, no forked threads) that outlive the
    death of one of them: the standard pool then fails every run in flight (BrokenProcessPool)
    and refuses new ones, so the next submit starts a fresh pool and the failed runs are
    retried there (`run_tasks`)."""

    def __init__(self, jobs: int):
        self.jobs = jobs
        self._pool = self._new()

    def _new(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(self.jobs, mp_context=multiprocessing.get_context("spawn"))

    def submit(self, fn, /, *args, **kwargs) -> Future:
        try:
            return self._pool.submit(fn, *args, **kwargs)
        except BrokenProcessPool:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = self._new()
            return self._pool.submit(fn, *args, **kwargs)

    def shutdown(self, wait: bool = True, *, cancel_futures: bool = False) -> None:
        self._pool.shutdown(wait=wait, cancel_futures=cancel_futures)


def _dask_client(address: str):
    try:
        from distributed import Client
    except ImportError:
        raise ClusterError("--cluster needs Dask: pip install -e '.[cluster]'") from None
    try:
        return Client(address, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError) as e:
        raise ClusterError(f"--cluster {address}: no Dask scheduler answers there "
                           f"({type(e).__name__}: {e})") from None


def run_tasks(
    tasks: Sequence,
    worker: Callable,
    executor: Executor,
    *,
    attempts: int = ATTEMPTS,
    on_done: Callable | None = None,
    on_retry: Callable | None = None,
) -> list:
    """Run every task through `executor`, retrying a failed one up to `attempts` times in all.

    worker(task) -> an outcome with a bool ``ok`` (`runner.RunOutcome`); an exception in the
    worker (a worker process that died, Dask's KilledWorker) becomes a failed RunOutcome.
    `on_done(index, outcome, attempts_used)` is called once per task as soon as it is final (in
    the order they finish), `on_retry(index, outcome)` before a retry.  Returns [(final
    outcome, attempts used)] in the order of `tasks`.
    """
    results: list = [None] * len(tasks)
    used = [0] * len(tasks)
    pending: dict[Future, int] = {}

    def submit(i):
        used[i] += 1
        pending[executor.submit(worker, tasks[i])] = i

    for i in range(len(tasks)):
        submit(i)
    try:
        while pending:
            done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for fut in done:
                i = pending.pop(fut)
                try:
                    outcome = fut.result()
                except Exception as e:  # noqa: BLE001 - e.g. a worker process that died
                    outcome = RunOutcome(False, -1, f"{type(e).__name__}: {e}", 0.0)
                if not outcome.ok and used[i] < attempts:
                    if on_retry is not None:
                        on_retry(i, outcome)
                    submit(i)
                    continue
                results[i] = (outcome, used[i])
                if on_done is not None:
                    on_done(i, outcome, used[i])
    except BaseException:  # Ctrl-C: start nothing more (the runs in flight get SIGINT too)
        for fut in pending:
            fut.cancel()
        raise
    return results
