"""`launch.py run` without --inprocess: the world process and one OS process per robot.

No orphans (docs/design.md §8): SIGTERM and SIGHUP stop the run as Ctrl-C does (the world ends
the run and writes its summary, then the robots are stopped, then the launcher exits), and the
children get SIGTERM from the kernel when the launcher dies, even by SIGKILL
(`children.die_with_parent`).  A world that dies leaves its run folder cut to whole steps with a
summary marked ``"complete": false`` (`salvage.salvage_run`).
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from hmpcc.contract.protocol import DEFAULT_RUN, EXIT_NO_CONTROLLER
from hmpcc.contract.scenario import Scenario, dump_scenario
from hmpcc.transport.secure import robot_ids
from hmpcc.transport.zenoh_io import DEFAULT_ENDPOINT
from hmpcc_launch.children import (
    RECORDED,
    ROBOT_NICE,
    ROOT,
    child_env,
    die_with_parent,
    robot_argv,
    world_argv,
)
from hmpcc_launch.endpoints import ZenohFlags
from hmpcc_launch.salvage import salvage_run

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
ROBOT_GRACE = 3.0  # [s] robots told to stop (SIGTERM) are killed after this
POLL = 0.2  # [s] how often the launcher looks at its children while the run lasts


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
    keep_going: bool = False  # a robot's controller error does not end the run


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
                      verbose=o.verbose, keep_going=o.keep_going)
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


def _tcp_port_taken(endpoint: str) -> bool:
    """Whether a ``tcp/HOST:PORT`` (or ``tls/…``) endpoint is already bound by a listener here
    (False for other protocols, or when the check itself cannot bind for another reason)."""
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if proto not in ("tcp", "tls") or not port.isdigit():
        return False
    host = host.strip("[]") or "0.0.0.0"
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as zenoh: TIME_WAIT is free
        try:
            sock.bind((host, int(port)))
        except OSError as e:
            return e.errno == errno.EADDRINUSE
    return False


def check_listen_endpoints(o: DistributedOptions) -> bool:
    """Say what to do, and False, when an endpoint the world would listen on is taken."""
    zenoh = o.zenoh
    listen = list(zenoh.listen) or ([] if zenoh.connect or zenoh.config else [DEFAULT_ENDPOINT])
    taken = [e for e in listen if _tcp_port_taken(e)]
    if not taken:
        return True
    launch = " ".join(RECORDED)
    tools = "" if not zenoh.listen else f" --connect {zenoh.clients_connect()[0]}"
    tools += "" if o.run_id == DEFAULT_RUN else f" --run-id {o.run_id}"
    print(f"error: {taken[0]} is already in use. Another run may be live there: see it with "
          f"`{launch} list{tools}`, end it with `{launch} stop{tools}`. Or run this one beside "
          f"it on its own endpoint and key space: `--listen tcp/127.0.0.1:PORT --run-id NAME` "
          f"(the tools then take `--connect tcp/127.0.0.1:PORT --run-id NAME`).", file=sys.stderr)
    return False


def _wait_listening(world: subprocess.Popen, endpoint: str, timeout: float = 30.0) -> None:
    """Return once a ``tcp/HOST:PORT`` endpoint accepts connections (at once for another
    protocol), the world has exited, or `timeout` [s] has passed."""
    proto, _, addr = endpoint.partition("/")
    host, _, port = addr.rpartition(":")
    if proto != "tcp" or not port.isdigit():
        return
    deadline = time.monotonic() + timeout
    while world.poll() is None and time.monotonic() < deadline:
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=0.5):
                return
        except OSError:
            time.sleep(0.1)


def _say_world_only(scenario: Scenario, o: DistributedOptions, world) -> None:
    """Once the world listens: what it waits for, and the command that brings each robot."""
    n = scenario.robots.count
    endpoint = o.zenoh.clients_connect()[0]
    _wait_listening(world, endpoint)
    if world.poll() is not None:
        return  # it failed to start and says why itself
    flags = f" --connect {endpoint}" if endpoint != DEFAULT_ENDPOINT else ""
    flags += "" if o.run_id == DEFAULT_RUN else f" --run-id {o.run_id}"
    remote = "" if "127.0.0.1" in endpoint else (
        ", here or on another host (with this host's address in --connect)")
    add = f"`{' '.join(RECORDED)} add{flags}`"
    if n == 0:
        print(f"world of run {o.run_id!r} runs with no robot of its own: bring robots with "
              f"{add}{remote}.", file=sys.stderr, flush=True)
        return
    print(f"world of run {o.run_id!r} waits for {n} robot{'s' if n != 1 else ''} (step 0 "
          f"within {o.start_timeout:g} s): start each with {add}{remote}.", file=sys.stderr,
          flush=True)


def step0_recorded(out: Path) -> bool:
    """Whether the world has recorded step 0 of the run in folder `out` (its states.csv holds
    a row: the world writes step 0 as soon as the run starts)."""
    try:
        with open(out / "states.csv", "rb") as f:
            return len(f.read(4096).splitlines()) > 1
    except OSError:
        return False


def _remove_unstarted(out: Path, created: bool) -> None:
    """A run that never reached step 0 leaves no folder holding only its scenario.toml and
    empty files."""
    if created and not (out / "summary.json").exists() and not step0_recorded(out):
        shutil.rmtree(out, ignore_errors=True)


class _Team:
    """The robot processes of `run`.  Before step 0, a robot that ended with an error (it
    could not join in time on a loaded machine, its session failed) is started again, up to
    `count` times in all, since step 0 waits for the whole team."""

    def __init__(self, argvs: list[list[str]], env: dict):
        self.argvs, self.env, self.count = argvs, env, len(argvs)  # one command per robot
        self.procs: list[subprocess.Popen] = []
        self.restarts_left = self.count
        self.no_controller = False  # a robot could not build its controller: the run stops

    def start(self) -> None:
        self.procs += [self._spawn(i) for i in range(self.count)]

    def _spawn(self, i: int) -> subprocess.Popen:
        return subprocess.Popen(self.argvs[i], cwd=ROOT, env=self.env,
                                preexec_fn=die_with_parent(nice=ROBOT_NICE))

    def restart_failed(self) -> None:
        for i, p in enumerate(self.procs):
            code = p.poll()
            if code == EXIT_NO_CONTROLLER:  # another start would fail the same way
                self.no_controller = True
            if code is None or code == 0 or self.restarts_left == 0 or self.no_controller:
                continue
            self.restarts_left -= 1
            print(f"warning: a robot process ended with code {code} before step 0; starting "
                  "another", file=sys.stderr, flush=True)
            self.procs[i] = self._spawn(i)


def _watch(world: subprocess.Popen, out: Path, team: _Team | None) -> int | None:
    """Wait for the world to end; until step 0, replace robots that failed (`_Team`).  None
    (the world still running) when a robot could not build its controller."""
    started = team is None
    while True:
        try:
            return world.wait(POLL)
        except subprocess.TimeoutExpired:
            pass
        if not started:
            started = step0_recorded(out)
            if not started:
                team.restart_failed()
                if team.no_controller:
                    return None


def _add_startup(out: Path, elapsed: float) -> None:
    """summary.json gets ``startup_s``: what the launch took [s] beyond its ``wall_s`` (step 0
    to the end): the processes starting, importing and joining, and the world's exit."""
    path = out / "summary.json"
    summary = json.loads(path.read_text())
    summary["startup_s"] = round(max(0.0, elapsed - summary.get("wall_s", 0.0)), 3)
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    os.replace(tmp, path)


def _own_certificates(zenoh: ZenohFlags, count: int) -> list[int | None]:
    """Robot i's id to join as, with its own certificate, when --secure's folder has
    ``robot-<i>.pem`` and ``.key`` for every robot of the scenario (``certs --robots N``); else
    None for each (the shared robot certificate, any id)."""
    ids = list(range(count))
    if zenoh.secure is not None and set(ids) <= set(robot_ids(zenoh.secure)) and all(
            (Path(zenoh.secure) / f"robot-{i}.key").is_file() for i in ids):
        return ids
    return [None] * count


def run_distributed(scenario: Scenario, out: Path, options: DistributedOptions) -> dict | None:
    """Spawn the world and the robots, wait for the end, stop every child; the summary (None
    when the run failed, after saying why on stderr)."""
    o = options
    out = Path(out).absolute()  # the world starts in ROOT, not in the caller's directory
    if not check_listen_endpoints(o):
        return None
    created = not out.exists()
    scenario_file = out / "scenario.toml"
    try:
        out.mkdir(parents=True, exist_ok=True)
        dump_scenario(scenario, scenario_file)
    except OSError as e:  # a full disk, a folder that cannot be made: one line, no traceback
        print(f"error: cannot write {scenario_file}: {e.strerror}", file=sys.stderr)
        return None
    if (out / "summary.json").exists():
        (out / "summary.json").unlink()
    env = child_env()
    robots: list[subprocess.Popen] = []
    robot_zenoh = o.zenoh.for_clients()  # with --secure each robot shows the robot certificate
    code = None
    launched, elapsed, team = time.monotonic(), None, None
    with _StopHandlers() as handlers:
        world = None
        try:
            world = _start_world(scenario_file, out, o, env)
            if o.world_only:
                _say_world_only(scenario, o, world)
            else:
                time.sleep(0.3)  # let the world bind its endpoint first (robots retry anyway)
                team = _Team([robot_argv(o.run_id, robot_zenoh, realtime=o.realtime,
                                         verbose=o.verbose, robot_id=i)
                              for i in _own_certificates(o.zenoh, scenario.robots.count)], env)
                robots = team.procs
                team.start()
            code = _watch(world, out, None if o.world_only else team)
            elapsed = time.monotonic() - launched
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
    if team is not None and team.no_controller:
        print("error: a robot process could not build its controller (its error is above); "
              "the run was stopped before step 0", file=sys.stderr)
        (out / "summary.json").unlink(missing_ok=True)  # nothing ran
        _remove_unstarted(out, created)
        return None
    if code == 3 and not (out / "summary.json").exists():
        print(f"error: {_describe(code)} before step 0: not every robot joined in time, or it "
              "was stopped", file=sys.stderr)
        _remove_unstarted(out, created)
        return None
    if not (out / "summary.json").exists():
        try:
            salvage_run(out, scenario, _describe(code), "realtime" if o.realtime else "lockstep")
        except OSError as e:  # a full disk
            print(f"error: {_describe(code)}; {e}", file=sys.stderr)
            return None
    if elapsed is not None and code == 0 and not o.world_only:  # world-only: it waits for `add`
        _add_startup(out, elapsed)
    summary = json.loads((out / "summary.json").read_text())
    if code != 0 or not summary.get("complete", False):
        print(f"error: {_describe(code)}", file=sys.stderr)
        return None
    return summary
