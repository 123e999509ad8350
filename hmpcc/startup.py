"""The environment every HMPCC process starts with, set before numpy (or zenoh) loads.

- one thread per process for the numerical libraries (docs/design.md §3): each robot is its own
  process, and the machine's cores are shared among them;
- more Zenoh receive threads: Zenoh closes a link to an unreachable peer with a 10 s SO_LINGER on
  its receive pool (2 threads by default), so two robots cut off together stalled all routing
  for 10 s (measured, zenoh 1.10.2).

Import this module first, before anything that imports numpy: it imports only `os` (and the
`hmpcc` package, which imports nothing).
"""

import os
from collections.abc import MutableMapping

THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
ZENOH_RUNTIME = "(rx: (worker_threads: 8))"


def apply_startup_env(env: MutableMapping[str, str] | None = None, *, force: bool = False):
    """Set the start-up variables in `env` (default `os.environ`) and return it.

    Values already set are kept, unless `force` (for the environment of a child process, whose
    thread counts the launcher decides); ``ZENOH_RUNTIME`` is never overridden.
    """
    env = os.environ if env is None else env
    for var in THREAD_VARIABLES:
        if force:
            env[var] = "1"
        else:
            env.setdefault(var, "1")
    env.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    return env
