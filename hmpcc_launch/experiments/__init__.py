"""`launch.py experiment`: the paper's experiment sets (docs/design.md §9, issue 4).

An experiment is a list of runs, each a normal run folder (``DIR/<set>/<config>/<controller>/
seedNN/``) with its resolved ``scenario.toml``, so that any one of them can be re-run alone with
the command recorded beside it (``experiment.json``, and ``DIR/runs.csv`` for all of them).

- `catalog`: the sets, the controllers compared, and the paper's numbers to compare with;
- `planning`: the runs of an experiment (`RunSpec`) and the scenario of each;
- the runs themselves go through `hmpcc_launch.batch` (the executor every batch shares: local
  ``--jobs`` workers or a Dask cluster with ``--cluster``; a failed run retried once);
- `folders`: the run folders' bookkeeping (``experiment.json``) and reading them back;
- `stats`: one row per (set, configuration, controller) (`aggregate`);
- `report`: ``results.csv``, ``results.md`` and ``runs.csv``;
- `driver`: all of it in order (`run_experiment`); the figures come from `hmpcc_launch.plots`.

A run that fails twice is recorded as failed, never counted.  Seeds 0..N-1: a seed fixes the
density and the starts (drawn streams of the scenario), and the controllers of one configuration
share them — a paired comparison.
"""
