"""`launch.py run` without --inprocess: the world process and one OS process per robot."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from hmpcc.contract.scenario import Scenario, dump_scenario
from hmpcc.transport.zenoh_io import DEFAULT_ENDPOINT, add_zenoh_args

ROOT = Path(__file__).resolve().parents[1]
# Zenoh closes a link to an unreachable peer with a 10 s SO_LINGER on its receive pool (2 threads
# by default): two robots cut off together stalled all routing for 10 s (measured, zenoh 1.10.2).
ZENOH_RUNTIME = "(rx: (worker_threads: 8))"


def add_distributed_run_args(p) -> None:
    p.add_argument("--run-id", default="default", help="key space hmpcc/<run-id>/ (default "
                                                       "'default', which the tools find)")
    p.add_argument("--realtime", action="store_true", help="tick on the wall clock at dt")
    p.add_argument("--world-only", action="store_true",
                   help="start the world alone; `launch.py add` brings the robots")
    p.add_argument("--start-timeout", type=float, default=120.0,
                   help="[s] how long step 0 waits for the scenario's robots")
    p.add_argument("--step-timeout", type=float, default=60.0,
                   help="[s] lockstep: how long the world waits for a robot's command")
    add_zenoh_args(p)


def child_env() -> dict:
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env[var] = "1"
    env.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH")
                                     else "")
    return env


def zenoh_flags(connect=None, listen=None, config=None) -> list[str]:
    flags = []
    for e in connect or ():
        flags += ["--connect", e]
    for e in listen or ():
        flags += ["--listen", e]
    if config:
        flags += ["--config", str(config)]
    return flags


def client_endpoints(args) -> list[str]:
    """Where clients connect: --connect if given, else where the world listens (on loopback)."""
    if args.connect:
        return list(args.connect)
    out = []
    for e in args.listen or [DEFAULT_ENDPOINT]:
        proto, _, addr = e.partition("/")
        host, _, port = addr.rpartition(":")
        if host in ("0.0.0.0", "[::]", ""):
            host = "127.0.0.1"
        out.append(f"{proto}/{host}:{port}")
    return out


def robot_command(run_id: str, endpoints, config=None, realtime=False, at=None,
                  announce=False, verbose=0) -> list[str]:
    cmd = [sys.executable, "-m", "agents", "--run-id", run_id]
    cmd += zenoh_flags(connect=endpoints, config=config)
    if realtime:
        cmd.append("--realtime")
    if at is not None:
        cmd += ["--at", *map(str, at)]
    if announce:
        cmd.append("--announce")
    cmd += ["-v"] * verbose
    return cmd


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


def run_distributed(scenario: Scenario, out: Path, args) -> dict | None:
    """Spawn the world and the robots, wait for the end, stop every child; the summary."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    scenario_file = out / "scenario.toml"
    dump_scenario(scenario, scenario_file)
    if (out / "summary.json").exists():
        (out / "summary.json").unlink()
    env = child_env()
    world_cmd = [sys.executable, "-m", "world", str(scenario_file), "--out", str(out),
                 "--run-id", args.run_id, "--start-timeout", str(args.start_timeout),
                 "--step-timeout", str(args.step_timeout)]
    world_cmd += zenoh_flags(connect=args.connect, listen=args.listen, config=args.config)
    if args.realtime:
        world_cmd.append("--realtime")
    if args.record_plans:
        world_cmd.append("--record-plans")
    if getattr(args, "unbounded", False):
        world_cmd.append("--unbounded")
    if args.quiet:
        world_cmd.append("--quiet")
    world_cmd += ["-v"] * args.verbose
    world = subprocess.Popen(world_cmd, cwd=ROOT, env=env)
    robots: list[subprocess.Popen] = []
    endpoints = client_endpoints(args)
    code = None
    try:
        if not args.world_only:
            time.sleep(0.3)  # let the world bind its endpoint first (robots retry anyway)
            for _ in range(scenario.robots.count):
                robots.append(subprocess.Popen(
                    robot_command(args.run_id, endpoints, args.config, args.realtime,
                                  verbose=args.verbose), cwd=ROOT, env=env))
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
