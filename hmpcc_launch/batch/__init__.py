"""Batches of runs: one engine for every batch (``sweep``, ``experiment``, the benchmarks).

- `engine`: the executor a batch submits to (`open_executor`: a local process or thread pool,
  or a Dask distributed scheduler with ``--cluster``) and `run_tasks`, which submits every task,
  hands each result back as it finishes and retries a failed one once;
- `runner`: one run (`RunTask` -> `RunOutcome`), in-process or a ``launch.py run`` of its own,
  into its folder or (on a cluster) into a scratch folder whose files travel back;
- `grid`: a sweep's ``--seeds`` and ``--grid`` read and checked, and its runs planned;
- `folders`: a sweep's run folders prepared, recorded and read back;
- `tables`: ``runs.csv``, ``cells.csv`` and ``cells.md`` (Wilson 95 % intervals);
- `sweep`: all of it in order (`run_sweep`).
"""
