"""A one-line progress display on stderr: redrawn in place on a terminal, a line every few
seconds otherwise (a log file gets no line per step).

Bounded (`total` > 0): ``step 40/100 (40%)  4.1 s, 9.8 steps/s, ~6 s left``.  Unbounded
(`total` None or 0, a live run until it is stopped): ``step 627  62.7 s, 10.0 steps/s``, no
percentage and no estimate.  The clock starts at the first `update` (the first step done), not
when the display is made, so waiting for the robots does not count; and there is no estimate
until `MIN_STEPS` steps and `MIN_SECONDS` have passed, so the first one is not a guess.
"""

from __future__ import annotations

import sys
import time

MIN_STEPS = 5  # steps timed before a rate or an estimate is shown
MIN_SECONDS = 1.0  # [s] timed before an estimate is shown
TTY_EVERY = 0.1  # [s] between redraws on a terminal
LOG_EVERY = 5.0  # [s] between lines when stderr is not a terminal


class Progress:
    def __init__(self, total: int | None, enabled: bool = True, label: str = "step",
                 stream=None, unit: str = "step", clock=time.monotonic):
        self.total = int(total) if total else None  # None: unbounded
        self.enabled = enabled
        self.label = label
        self.unit = unit  # what is counted, for the rate
        self.clock = clock  # [s], monotonic
        self.stream = stream if stream is not None else sys.stderr
        self.tty = self.stream.isatty()
        self._start: tuple[float, int] | None = None  # (time, done) at the first update
        self._last: float | None = None  # when a line was last written
        self._shown = False

    def line(self, done: int, now: float, note: str = "") -> str:
        """The progress line after `done` steps at `now` [s] (of `clock`)."""
        if self._start is None:
            self._start = (now, done)
        t0, done0 = self._start
        elapsed = now - t0  # [s] since the first update
        timed = done - done0
        rate = timed / elapsed if elapsed > 0 and timed >= MIN_STEPS else None  # [1/s]
        parts = [f"{elapsed:.1f} s"]
        if rate is not None:
            parts.append(f"{rate:.1f} {self.unit}s/s")
        if self.total is None:
            head = f"{self.label} {done}"
        else:
            head = f"{self.label} {done}/{self.total} ({100 * done / self.total:3.0f}%)"
            if rate is not None and elapsed >= MIN_SECONDS and done < self.total:
                parts.append(f"~{(self.total - done) / rate:.0f} s left")
        return f"{head}  {', '.join(parts)}" + (f"  {note}" if note else "")

    def update(self, done: int, note: str = "") -> None:
        if not self.enabled:
            return
        now = self.clock()
        finished = self.total is not None and done >= self.total
        line = self.line(done, now, note)  # also starts the clock at the first update
        every = TTY_EVERY if self.tty else LOG_EVERY
        if not finished and self._last is not None and now - self._last < every:
            return
        self._last = now
        self.stream.write(("\r" + line + "\x1b[K") if self.tty else line + "\n")
        self.stream.flush()
        self._shown = True

    def close(self) -> None:
        if self.enabled and self.tty and self._shown:
            self.stream.write("\n")
            self.stream.flush()
