"""`launch.py run` without --inprocess: the world process and one OS process per robot."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from hmpcc.contract.scenario import Scenario, dump_scenario
from hmpcc_launch.children import ROOT, child_env, robot_argv, world_argv
from hmpcc_launch.endpoints import ZenohFlags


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
    return subprocess.Popen(argv, cwd=ROOT, env=env)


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
    world = _start_world(scenario_file, out, o, env)
    robots: list[subprocess.Popen] = []
    robot_zenoh = o.zenoh.for_clients()  # with --secure each robot shows the robot certificate
    code = None
    try:
        if not o.world_only:
            time.sleep(0.3)  # let the world bind its endpoint first (robots retry anyway)
            for _ in range(scenario.robots.count):
                argv = robot_argv(o.run_id, robot_zenoh, realtime=o.realtime, verbose=o.verbose)
                robots.append(subprocess.Popen(argv, cwd=ROOT, env=env))
        code = world.wait()
    except KeyboardInterrupt:
        _stop([world], signal.SIGINT, 15.0)
        code = world.returncode
    finally:
        _stop([world], signal.SIGTERM, 15.0)
        # robots stop by themselves when the world's token goes; be firm after 5 s
        deadline = time.monotonic() + 5.0
        for p in robots:
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        _stop(robots, signal.SIGTERM, 3.0)
    if code != 0 or not (out / "summary.json").exists():
        print(f"error: the world process ended with code {code}", file=sys.stderr)
        return None
    return json.loads((out / "summary.json").read_text())
