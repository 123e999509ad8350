"""The command lines the launcher starts or records, built here and nowhere else.

Children: the world (``python -m world``), a robot (``python -m agents``) and a ``launch.py run``
(an experiment's distributed run), each with `child_env`.  Recorded: the ``python launch.py …``
that re-runs one run folder or a whole experiment, written as seen from the repository root.
The tests find the world and the robots by their command lines (tests/distributed_util.py):
keep the order of the flags.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import re
import shlex
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from hmpcc.contract.scenario import setting_text
from hmpcc_launch.endpoints import ZenohFlags

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "launch.py"
# Zenoh closes a link to an unreachable peer with a 10 s SO_LINGER on its receive pool (2 threads
# by default): two robots cut off together stalled all routing for 10 s (measured, zenoh 1.10.2).
ZENOH_RUNTIME = "(rx: (worker_threads: 8))"
RECORDED = ("python", "launch.py")  # how a recorded command starts (from the repository root)


RUN_ID_MAX = 64  # characters of a run id (hmpcc.contract.protocol.Keys)


def safe_run_id(text: str) -> str:
    """A valid run id ``[A-Za-z0-9_.-]{1,64}`` made from any text (a user's controller name
    ``package.module:Name`` included): other characters become ``-``; a longer text keeps its
    start and a hash of the whole, so that two different texts stay two different ids."""
    cleaned = re.sub(r"[^A-Za-z0-9_.-]+", "-", text).strip("-") or "run"
    if len(cleaned) <= RUN_ID_MAX and cleaned == text:
        return cleaned
    digest = hashlib.sha1(text.encode()).hexdigest()[:8]
    return f"{cleaned[:RUN_ID_MAX - 9]}-{digest}"


PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _prctl():
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):  # not Linux: children of `run` then outlive a killed run
        return None


_PRCTL = _prctl()


# Robots of `run` share this machine's cores with the world that serves them all: the world's
# tick (physics, sensing for every robot) must not queue behind 50 robots' solves, or every
# robot is late together (docs/design.md §3, "Scale").  A robot on a host of its own is not
# niced.
ROBOT_NICE = 5


def die_with_parent(sig: int = signal.SIGTERM, nice: int = 0) -> Callable[[], None] | None:
    """A ``preexec_fn`` for `run`'s children: the child gets `sig` when the process that
    started it dies, even by SIGKILL (Linux ``PR_SET_PDEATHSIG``), and runs `nice` steps nicer;
    None where prctl is missing (and `nice` is 0).

    SIGTERM, so that a world still writes its summary and a robot leaves cleanly.  Only for the
    children of ``launch.py run``: a robot brought by ``launch.py add`` lives on its own.
    """
    if _PRCTL is None and not nice:
        return None
    parent = os.getpid()

    def preexec() -> None:  # in the child, between fork and exec: no allocation-heavy work
        if nice:
            os.nice(nice)
        if _PRCTL is None:
            return
        _PRCTL(PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent:  # the parent died before prctl took effect
            os.kill(os.getpid(), sig)

    return preexec


def child_env() -> dict:
    """The environment of a child: one numerical thread, more zenoh receive threads, ROOT and
    the working directory importable (docs/design.md §3)."""
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = "1"
    env.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    # the children start in ROOT; the caller's working directory stays importable for them, so
    # that a user's own controller (--controller package.module:Name) loads in every robot
    paths = [str(ROOT), os.getcwd()] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(paths))
    return env


def world_argv(scenario_file: Path, out: Path, *, run_id: str, start_timeout: float,
               step_timeout: float, zenoh: ZenohFlags, realtime: bool, record_plans: bool,
               unbounded: bool, quiet: bool, verbose: int,
               keep_going: bool = False) -> list[str]:
    """``python -m world``: the world of a run, writing its outputs to `out`.

    start_timeout, step_timeout [s]; unbounded: run until stopped; keep_going: a robot's
    controller error does not end the run.
    """
    # the world starts in ROOT: paths as the user wrote them would point elsewhere
    argv = [sys.executable, "-m", "world", str(Path(scenario_file).absolute()),
            "--out", str(Path(out).absolute()),
            "--run-id", run_id, "--start-timeout", str(start_timeout),
            "--step-timeout", str(step_timeout), *zenoh.argv()]
    argv += _switches(realtime=realtime, record_plans=record_plans, unbounded=unbounded,
                      quiet=quiet, keep_going=keep_going)
    return argv + ["-v"] * verbose


def robot_argv(run_id: str, zenoh: ZenohFlags, *, realtime: bool = False,
               at: Sequence[float] | None = None, announce: bool = False,
               verbose: int = 0, robot_id: int | None = None) -> list[str]:
    """``python -m agents``: one robot joining run `run_id`; `at` is its start pose
    (x [m], y [m][, theta [rad]]); `announce` prints its id when it has joined; `robot_id`:
    it joins as that id only (with --secure, showing its own certificate)."""
    argv = [sys.executable, "-m", "agents", "--run-id", run_id, *zenoh.argv()]
    if robot_id is not None:
        argv += ["--robot-id", str(robot_id)]
    if realtime:
        argv.append("--realtime")
    if at is not None:
        argv += ["--at", *map(str, at)]
    if announce:
        argv.append("--announce")
    return argv + ["-v"] * verbose


def run_argv(scenario_file: Path, out: Path, *, run_id: str | None = None,
             listen: str | None = None, inprocess: bool = False, quiet: bool = False,
             json: bool = False, record_plans: bool = False, recorded: bool = False) -> list[str]:
    """``launch.py run SCENARIO_FILE --out OUT …``; `recorded`: as written down for a person
    (``python launch.py``), else this interpreter and the absolute launch.py, with the paths
    made absolute (the child starts in ROOT, not in the caller's working directory)."""
    if not recorded:
        scenario_file, out = Path(scenario_file).absolute(), Path(out).absolute()
    argv = [*_launch_py(recorded), "run", str(scenario_file)]
    if run_id is not None:
        argv += ["--run-id", run_id]
    if listen is not None:
        argv += ["--listen", listen]
    argv += ["--out", str(out)]
    return argv + _switches(inprocess=inprocess, quiet=quiet, json=json,
                            record_plans=record_plans)


def experiment_argv(name: str, runs: int, out: Path, *, duration: float | None,
                    robots: Sequence[int] | None, inprocess: bool,
                    controllers: Sequence[str] | None = None,
                    settings: Sequence[tuple[str, object]] = ()) -> list[str]:
    """The recorded ``python launch.py experiment …`` that reproduces an experiment's results
    (duration [s] written with repr, so that it reads back to the same float; each ``--set``
    as it was understood, quoted for a shell when it needs it)."""
    argv = [*RECORDED, "experiment", name, "--runs", str(runs), "--out", str(out)]
    if duration is not None:
        argv += ["--duration", repr(duration)]
    if robots is not None:
        argv += ["--robots", ",".join(map(str, robots))]
    if controllers is not None:
        argv += ["--controllers", ",".join(controllers)]
    for key, value in settings:
        argv += ["--set", shlex.quote(setting_text(key, value))]
    return argv + _switches(inprocess=inprocess)


def _launch_py(recorded: bool) -> list[str]:
    return list(RECORDED) if recorded else [sys.executable, str(LAUNCH)]


def _switches(**flags: bool) -> list[str]:
    """``--name-with-dashes`` for every true flag, in the order given."""
    return ["--" + name.replace("_", "-") for name, on in flags.items() if on]
