"""Opt-in profiling of a process of the run: ``HMPCC_PROFILE=DIR`` (docs/design.md §3, "Scale").

With the variable set, the world and every robot process run under cProfile and write
``DIR/<role>-<pid>.prof`` when they end (read with ``python -m pstats FILE`` or snakeviz).
cProfile slows Python code about 1.5-2x, so it shows where the time goes, not how long a tick
takes; a sampling profiler (py-spy) attached to a live process does not slow it.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

VARIABLE = "HMPCC_PROFILE"


@contextlib.contextmanager
def profiled(role: str):
    """Profile the block when ``HMPCC_PROFILE`` names a folder; else do nothing."""
    folder = os.environ.get(VARIABLE)
    if not folder:
        yield
        return
    import cProfile

    profile = cProfile.Profile()
    profile.enable()
    try:
        yield
    finally:
        profile.disable()
        Path(folder).mkdir(parents=True, exist_ok=True)
        profile.dump_stats(str(Path(folder) / f"{role}-{os.getpid()}.prof"))
