"""What the progress display costs a step: microseconds per `Progress.update`.

Prints numbers, asserts nothing::

    .venv/bin/python benchmarks/bench_progress.py [--steps 20000]

Each case counts `--steps` updates on the real clock into an in-memory stream that says it is
(or is not) a terminal, so the terminal case draws rich's live line every `TTY_EVERY` s as it
would on screen.  A controller step is ~2-4 ms (benchmarks/bench_step.py).
"""

from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hmpcc.progress import Progress  # noqa: E402


class _Stream(io.StringIO):
    def __init__(self, tty: bool):
        super().__init__()
        self._tty = tty

    def isatty(self) -> bool:
        return self._tty


def per_update_us(steps: int, tty: bool, enabled: bool = True, total: int | None = None) -> float:
    """Mean wall time [us] of one update, `steps` of them, the note as `run` writes it."""
    bar = Progress(total, enabled=enabled, stream=_Stream(tty))
    t0 = time.perf_counter()
    for k in range(1, steps + 1):
        bar.update(k, f"H {-1.0 / k:.3f}  E {0.5:.3f}")
    bar.close()
    return 1e6 * (time.perf_counter() - t0) / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    a = ap.parse_args()
    n = a.steps
    print(f"{n} updates each; microseconds per update:")
    print(f"  disabled (--quiet)        {per_update_us(n, tty=False, enabled=False):7.2f}")
    print(f"  off a terminal, bounded   {per_update_us(n, tty=False, total=n):7.2f}")
    print(f"  off a terminal, unbounded {per_update_us(n, tty=False):7.2f}")
    print(f"  terminal, bounded         {per_update_us(n, tty=True, total=n):7.2f}")
    print(f"  terminal, unbounded       {per_update_us(n, tty=True):7.2f}")


if __name__ == "__main__":
    main()
