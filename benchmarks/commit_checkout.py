"""A commit of this repository checked out beside it, for the benchmarks' ``--against REF``.

`bench_step.py` and `check_states.py` run the same work from this checkout and from another
commit, in the same environment, so the two can be compared on the machine at hand.
"""

from __future__ import annotations

import contextlib
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def checkout(ref: str, prefix: str) -> Iterator[tuple[Path, str]]:
    """Yield (the worktree, its short commit id) of ``ref``, in a temporary directory that
    the caller may also use for scratch files (the worktree's parent); both go at the end."""
    sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", ref],
                         capture_output=True, text=True)
    if sha.returncode:
        raise SystemExit(f"--against {ref}: not a commit of {REPO} ({sha.stderr.strip()})")
    short = sha.stdout.strip()
    with tempfile.TemporaryDirectory(prefix=prefix) as tmp:
        tree = Path(tmp) / "against"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", "--quiet",
                        str(tree), short], check=True)
        try:
            yield tree, short
        finally:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(tree)],
                           check=False)
