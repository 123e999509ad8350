"""The progress display of ``run``, ``experiment`` and ``sweep`` on stderr, drawn with rich.

On a terminal, one live line redrawn in place (at most every `TTY_EVERY` s)::

    step 40/100 ( 40%) ━━━━━━━━━━━╸━━━━━━━━━━━━━━━━ 4.1 s, 9.8 steps/s, ~6 s left  E 0.93

Off a terminal (a log file, a pipe) it is quiet: no control codes and no line per step, a plain
line every `LOG_EVERY` s, when the count reaches the total, and at `close` if the last count was
not shown yet.  Unbounded (`total` None or 0, a live run until it is stopped): ``step 627
62.7 s, 10.0 steps/s``, no percentage, no bar and no estimate.  The clock starts at the first
`update` (the first step done), not when the display is made, so waiting for the robots does not
count.  The rate is rich's estimate over the last 30 s, shown once `MIN_STEPS` steps have been
timed; the time left once `MIN_SECONDS` have passed too, so the first one is not a guess.
"""

from __future__ import annotations

import atexit
import sys
import time

from rich.console import Console
from rich.progress import BarColumn, ProgressColumn, Task
from rich.progress import Progress as _RichProgress
from rich.table import Column
from rich.text import Text

MIN_STEPS = 5  # steps timed before a rate or an estimate is shown
MIN_SECONDS = 1.0  # [s] timed before an estimate is shown
TTY_EVERY = 0.1  # [s] between redraws on a terminal
LOG_EVERY = 5.0  # [s] between lines when stderr is not a terminal


class _Count(ProgressColumn):
    """``step 40/100 ( 40%)``, or ``step 627`` unbounded."""

    def render(self, task: Task) -> Text:
        done = int(task.completed)
        if task.total is None:
            return Text(f"{task.description} {done}")
        share = 100 * done / task.total
        return Text(f"{task.description} {done}/{int(task.total)} ({share:3.0f}%)")


class _Timing(ProgressColumn):
    """``4.1 s, 9.8 steps/s, ~6 s left`` and the caller's note."""

    def __init__(self, unit: str) -> None:
        super().__init__(table_column=Column(no_wrap=True, overflow="ellipsis"))
        self.unit = unit

    def render(self, task: Task) -> Text:
        elapsed = task.elapsed or 0.0  # [s] since the first update
        timed = task.completed - task.fields["first"]
        rate = task.speed if timed >= MIN_STEPS else None  # [1/s]
        parts = [f"{elapsed:.1f} s"]
        if rate:
            parts.append(f"{rate:.1f} {self.unit}s/s")
            if task.total is not None and elapsed >= MIN_SECONDS and task.remaining > 0:
                parts.append(f"~{task.remaining / rate:.0f} s left")
        note = task.fields["note"]
        return Text(", ".join(parts) + (f"  {note}" if note else ""))


class Progress:
    """A count of `total` steps (None or 0: unbounded) shown on `stream` (stderr).

    `label` names what is counted in the line, `unit` in the rate; `clock` is monotonic [s]
    (injectable for tests).  With `enabled` False nothing is shown.
    """

    def __init__(self, total: int | None, enabled: bool = True, label: str = "step",
                 stream=None, unit: str = "step", clock=time.monotonic):
        self.total = int(total) if total else None  # None: unbounded
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.clock = clock
        self.console = Console(file=self.stream, highlight=False)
        self.tty = self.console.is_terminal and not self.console.is_dumb_terminal
        self._count, self._timing = _Count(), _Timing(unit)
        bar = [BarColumn(bar_width=20)] if self.tty and self.total is not None else []
        # what else is printed to stderr goes above the live line; stdout is left alone (rich
        # would send it through this console, to stderr, away from a file it is piped to)
        self._rich = _RichProgress(
            self._count, *bar, self._timing, console=self.console, auto_refresh=False,
            get_time=clock, redirect_stdout=False, redirect_stderr=self.stream is sys.stderr,
        )
        self._id = self._rich.add_task(label, total=self.total, start=False, first=0, note="")
        self._last: float | None = None  # when the display was last drawn
        self._pending = False  # a count not drawn yet
        self._live = False

    @property
    def _task(self) -> Task:
        return self._rich.tasks[0]

    def text(self) -> str:
        """The current line as plain text (without the bar)."""
        task = self._task
        return f"{self._count(task).plain}  {self._timing(task).plain}"

    def update(self, done: int, note: str = "") -> None:
        """`done` steps so far, with a short `note` (e.g. the latest metrics) after the line."""
        if not self.enabled:
            return
        if self._last is None:  # the first update starts the clock
            self._rich.start_task(self._id)
            self._rich.update(self._id, first=done)
        self._rich.update(self._id, completed=done, note=note)
        now = self.clock()
        finished = self.total is not None and done >= self.total
        every = TTY_EVERY if self.tty else LOG_EVERY
        if not finished and self._last is not None and now - self._last < every:
            self._pending = True
            return
        self._last = now
        self._draw()

    def _draw(self) -> None:
        self._pending = False
        if not self.tty:
            self.console.print(self.text(), soft_wrap=True, markup=False)
            return
        if not self._live:
            self._live = True
            atexit.register(self.close)  # the cursor comes back even if the caller fails
            self._rich.start()
        self._rich.refresh()

    def close(self) -> None:
        """End the display: the last count drawn, the terminal's line ended (idempotent)."""
        if not self.enabled:
            return
        if self._pending:
            self._draw()
        if self._live:
            self._live = False
            self._rich.stop()
            atexit.unregister(self.close)
