"""`launch.py run` without --inprocess: the world process and one OS process per robot.

No orphans (docs/design.md §8): SIGTERM and SIGHUP stop the run as Ctrl-C does (the world ends
the run and writes its summary, then the robots are stopped, then the launcher exits), and the
children get SIGTERM from the kernel when the launcher dies, even by SIGKILL
(`children.die_with_parent`).  A world that dies leaves its run folder cut to whole steps with a
summary marked ``"complete": false`` (`salvage.salvage_run`).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from hmpcc.contract.scenario import Scenario, dump_scenario
from hmpcc_launch.children import ROOT, child_env, die_with_parent, robot_argv, world_argv
from hmpcc_launch.endpoints import ZenohFlags
from hmpcc_launch.salvage import salvage_run

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
ROBOT_GRACE = 3.0  # [s] robots told to stop (SIGTERM) are killed after this


@dataclass(frozen=True, slots=True)
class DistributedOptions:
    """How `run_distributed` runs a scenario (the flags of ``launch.py run``)."""

    run_id: str  # key space hmpcc/<run_id>/
    zenoh: ZenohFlags  # the world's endpoints; the robots connect where it listens
    realtime: bool  # tick on the wall clock at dt
    world_only: bool  # start no robot (`launch.py add` brings them)
    start_timeout: float  # [s] step 0 waits this long for the scenario's robots
    step_timeout: float  # [s] lockstep: the world waits this long for a robot's command
    record_plans: bool  # also plans.csv and predictions.csv
    unbounded: bool  # the world runs until stopped
    quiet: bool  # no progress display
    verbose: int  # -v count passed to the children


def _stop(procs, sig, grace: float) -> None:
    for p in procs:
        if p.poll() is None:
            try:
                p.send_signal(sig)
            except ProcessLookupError:
                pass
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _start_world(scenario_file: Path, out: Path, o: DistributedOptions, env: dict):
    argv = world_argv(scenario_file, out, run_id=o.run_id, start_timeout=o.start_timeout,
                      step_timeout=o.step_timeout, zenoh=o.zenoh, realtime=o.realtime,
                      record_plans=o.record_plans, unbounded=o.unbounded, quiet=o.quiet,
                      verbose=o.verbose)
    return subprocess.Popen(argv, cwd=ROOT, env=env, preexec_fn=die_with_parent())


class _StopHandlers:
    """While the run lasts, SIGTERM and SIGHUP raise KeyboardInterrupt as Ctrl-C does, once: a
    second signal during the shutdown is noted, not raised (the shutdown then goes on)."""

    def __enter__(self):
        self.raised = False
        self.old = {sig: signal.signal(sig, self._on_signal) for sig in STOP_SIGNALS}
        return self

    def _on_signal(self, signum, frame):
        if not self.raised:
            self.raised = True
            raise KeyboardInterrupt

    def __exit__(self, *exc):
        for sig, handler in self.old.items():
            signal.signal(sig, handler)
        return False


def _describe(code: int | None) -> str:
    if code is not None and code < 0:
        return f"the world process was killed by {signal.Signals(-code).name}"
    return f"the world process ended with code {code}"


def run_distributed(scenario: Scenario, out: Path, options: DistributedOptions) -> dict | None:
    """Spawn the world and the robots, wait for the end, stop every child; the summary."""
    o = options
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scenario_file = out / "scenario.toml"
    dump_scenario(scenario, scenario_file)
    if (out / "summary.json").exists():
        (out / "summary.json").unlink()
    env = child_env()
    robots: list[subprocess.Popen] = []
    robot_zenoh = ZenohFlags(connect=tuple(o.zenoh.clients_connect()), config=o.zenoh.config)
    code = None
    with _StopHandlers() as handlers:
        world = None
        try:
            world = _start_world(scenario_file, out, o, env)
            if not o.world_only:
                time.sleep(0.3)  # let the world bind its endpoint first (robots retry anyway)
                for _ in range(scenario.robots.count):
                    argv = robot_argv(o.run_id, robot_zenoh, realtime=o.realtime,
                                      verbose=o.verbose)
                    robots.append(subprocess.Popen(argv, cwd=ROOT, env=env,
                                                   preexec_fn=die_with_parent()))
            code = world.wait()
        except KeyboardInterrupt:
            handlers.raised = True  # from here on a signal does not interrupt the shutdown
            if world is not None:
                _stop([world], signal.SIGINT, 15.0)
                code = world.returncode
        finally:
            handlers.raised = True
            if world is not None:
                _stop([world], signal.SIGTERM, 15.0)
                code = world.returncode
            # the world is gone: the robots would stop by themselves; do not wait for it
            _stop(robots, signal.SIGTERM, ROBOT_GRACE)
    if not (out / "summary.json").exists():
        salvage_run(out, scenario, _describe(code), "realtime" if o.realtime else "lockstep")
    summary = json.loads((out / "summary.json").read_text())
    if code != 0 or not summary.get("complete", False):
        print(f"error: {_describe(code)}", file=sys.stderr)
        return None
    return summary
