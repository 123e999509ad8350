"""A one-line progress display on stderr (redrawn in place on a terminal, sparse otherwise)."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, enabled: bool = True, label: str = "step"):
        self.total = max(int(total), 1)
        self.enabled = enabled
        self.label = label
        self.t0 = time.monotonic()
        self.tty = sys.stderr.isatty()
        self._last = -1.0

    def update(self, done: int, note: str = "") -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not self.tty and now - self._last < 5.0 and done < self.total:
            return
        if self.tty and now - self._last < 0.1 and done < self.total:
            return
        self._last = now
        elapsed = now - self.t0
        left = elapsed / max(done, 1) * (self.total - done)
        line = (f"{self.label} {done}/{self.total} ({100 * done / self.total:3.0f}%)  "
                f"{elapsed:5.1f} s, ~{left:4.0f} s left  {note}")
        sys.stderr.write(("\r" + line + "\x1b[K") if self.tty else line + "\n")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            sys.stderr.write("\n")
            sys.stderr.flush()
