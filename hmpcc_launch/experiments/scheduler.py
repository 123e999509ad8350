"""A small scheduler: every task through an executor, a failed one retried (`run_tasks`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Executor, Future, wait
from dataclasses import dataclass

ATTEMPTS = 2  # a failed run is retried once


@dataclass(frozen=True, slots=True)
class RunOutcome:
    ok: bool
    code: int  # the exit code (0 ok; -1: an exception in the worker)
    message: str  # the last lines of the run's stderr, or the exception
    wall_s: float  # [s] as seen by the scheduler, process start-up included


def run_tasks(
    tasks: Sequence,
    worker: Callable,
    executor: Executor,
    *,
    attempts: int = ATTEMPTS,
    on_done: Callable | None = None,
    on_retry: Callable | None = None,
) -> list[tuple[RunOutcome, int]]:
    """Run every task through `executor`, retrying a failed one up to `attempts` times in all.

    worker(task) -> RunOutcome.  `on_done(index, outcome, attempts_used)` is called once per
    task when it is final, `on_retry(index, outcome)` before a retry.  Returns
    [(final outcome, attempts used)] in the order of `tasks`.
    """
    results: list[tuple[RunOutcome, int] | None] = [None] * len(tasks)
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
    return results  # type: ignore[return-value]
