"""The progress display (`hmpcc.progress`): what it says, bounded and unbounded, on a terminal
and off one, on an injected clock (no sleeping, no timing assertions)."""

from __future__ import annotations

import io

from hmpcc.progress import LOG_EVERY, MIN_STEPS, TTY_EVERY, Progress


class _Stream(io.StringIO):
    def __init__(self, tty: bool):
        super().__init__()
        self._tty = tty

    def isatty(self) -> bool:
        return self._tty


class _Clock:
    def __init__(self):
        self.t = 100.0  # [s]

    def __call__(self) -> float:
        return self.t


def _count(total: int | None, steps: int, dt: float, tty: bool, note: str = "") -> str:
    """What the display writes for `steps` updates `dt` [s] apart, then `close`."""
    clock, stream = _Clock(), _Stream(tty)
    bar = Progress(total, stream=stream, clock=clock)
    for step in range(1, steps + 1):
        clock.t += dt
        bar.update(step, note)
    bar.close()
    return stream.getvalue()


def test_an_unbounded_run_has_no_percentage_and_no_estimate():
    lines = _count(0, 100, 0.1, tty=False, note="E 0.5").splitlines()
    assert lines[0] == "step 1  0.0 s  E 0.5"
    assert len(lines) == 3 and lines[1].startswith("step 5")  # one line every LOG_EVERY s
    assert "s, 10.0 steps/s  E 0.5" in lines[1]
    assert lines[2].startswith("step 100  9.9 s")  # close shows the last count
    assert not any("%" in x or "left" in x for x in lines)


def test_the_estimate_comes_after_a_few_steps_and_counts_from_the_first():
    clock, stream = _Clock(), _Stream(tty=True)
    bar = Progress(100, stream=stream, clock=clock)
    clock.t += 600.0  # waiting for the robots before step 1 does not count
    bar.update(1)
    assert "left" not in bar.text() and "steps/s" not in bar.text()
    for step in range(2, MIN_STEPS + 1):
        clock.t += 0.1
        bar.update(step)
    assert "left" not in bar.text()  # rate known, too early to guess the rest
    for step in range(MIN_STEPS + 1, 21):
        clock.t += 0.1
        bar.update(step)
    assert bar.text() == "step 20/100 ( 20%)  1.9 s, 10.0 steps/s, ~8 s left"  # 80 at 10/s
    bar.update(100)
    bar.close()
    out = stream.getvalue()
    assert "step 100/100 (100%)" in out
    assert out.replace("\x1b[?25h", "").endswith("\n")  # the line ended, the cursor shown


def test_a_terminal_is_redrawn_at_most_every_tty_every():
    draws = _count(1000, 1000, 0.001, tty=True).count("step ")  # 1 s in all
    assert 2 <= draws <= 1.0 / TTY_EVERY + 3  # not one per step


def test_off_a_terminal_a_line_every_few_seconds_and_no_control_codes():
    out = _count(1000, 1000, 0.01, tty=False)  # 10 s in all
    lines = out.splitlines()
    assert len(lines) == int(10 / LOG_EVERY) + 1  # the first, one every 5 s, the last
    assert lines[-1].startswith("step 1000/1000 (100%)")
    assert "\x1b" not in out and "\r" not in out


def test_counting_runs_with_a_label_and_a_unit():
    clock, stream = _Clock(), _Stream(tty=False)
    bar = Progress(18, stream=stream, clock=clock, label="set C (crowd): runs", unit="run")
    bar.update(0)
    for run in range(1, 19):
        clock.t += 2.0
        bar.update(run, "failed 1" if run > 9 else "")
    bar.close()
    last = stream.getvalue().splitlines()[-1]
    assert last == "set C (crowd): runs 18/18 (100%)  36.0 s, 0.5 runs/s  failed 1"


def test_disabled_shows_nothing():
    stream = _Stream(tty=True)
    bar = Progress(10, enabled=False, stream=stream, clock=_Clock())
    for step in range(1, 11):
        bar.update(step)
    bar.close()
    assert stream.getvalue() == ""
