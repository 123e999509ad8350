"""What the progress display costs a step: microseconds per `Progress.update`.

Prints numbers, asserts nothing::

    .venv/bin/python benchmarks/bench_progress.py [--steps 20000] [--results]

With ``--results`` it also writes its table to docs/results/speed_progress.json (then
``make results`` renders it into docs/results.md).

Each case counts `--steps` updates on the real clock into a pseudo-terminal (rich draws its
live line every `TTY_EVERY` s, as on screen) or into /dev/null (not a terminal).  A controller
step is ~2-4 ms (benchmarks/bench_step.py).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hmpcc.progress import Progress  # noqa: E402
from hmpcc_launch.results_io import MACHINE, write_table  # noqa: E402

CASES = (  # (what, on a terminal, enabled, bounded)
    ("disabled (--quiet)", False, False, True),
    ("off a terminal, bounded", False, True, True),
    ("off a terminal, unbounded", False, True, False),
    ("terminal, bounded", True, True, True),
    ("terminal, unbounded", True, True, False),
)


@contextlib.contextmanager
def _stream(tty: bool):
    """A real stream: a pseudo-terminal (drained by a thread, as a terminal reads its screen) or
    /dev/null, which is not a terminal."""
    if not tty:
        with open(os.devnull, "w") as devnull:
            yield devnull
        return
    leader, follower = os.openpty()
    drain = threading.Thread(target=_drain, args=(leader,), daemon=True)
    drain.start()
    with open(follower, "w", closefd=True) as terminal:
        yield terminal
    drain.join(5.0)
    os.close(leader)


def _drain(fd: int) -> None:
    try:
        while os.read(fd, 65536):
            pass
    except OSError:  # the terminal's other end closed
        pass


def per_update_us(steps: int, tty: bool, enabled: bool = True, total: int | None = None) -> float:
    """Mean CPU time [us] of one update, `steps` of them, the note as `run` writes it."""
    with _stream(tty) as stream:
        bar = Progress(total, enabled=enabled, stream=stream)
        t0 = time.process_time()  # CPU: robust to a machine shared with other work
        for k in range(1, steps + 1):
            bar.update(k, f"H {-1.0 / k:.3f}  E {0.5:.3f}")
        bar.close()
        return 1e6 * (time.process_time() - t0) / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--results", action="store_true", help="write docs/results/speed_progress.json")
    a = ap.parse_args()
    n = a.steps
    rows = []
    print(f"{n} updates each; CPU microseconds per update:")
    for what, tty, enabled, bounded in CASES:
        us = per_update_us(n, tty=tty, enabled=enabled, total=n if bounded else None)
        rows.append([what, round(us, 2)])
        print(f"  {what:<26} {us:7.2f}")
    if a.results:
        path = write_table(
            "speed_progress", command=f".venv/bin/python benchmarks/bench_progress.py --steps {n}"
            " --results", machine=MACHINE, columns=["display", "per update [us]"], rows=rows,
            formats={"per update [us]": ".2f"}, title="What the progress display costs a step",
            section="speed", order=9,
            notes=["CPU time of the process per `Progress.update` (the display of `run`, "
                   "`experiment` and `sweep`), into a pseudo-terminal or /dev/null; a controller "
                   "step is 2–4 ms, so the display adds well under a thousandth of it. One run; "
                   "two runs in a row agree within 10 %."])
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
