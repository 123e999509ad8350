"""The launcher's live tools: add, kill, stop, list, echo, hz, router (client sessions, one
router).

Every tool is a client of the world (or of a router) at the default endpoint unless told
otherwise, and says so clearly when nothing answers instead of hanging.  Each takes parsed
values (cli parses the flags); what it prints is its output, its return value the exit code.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import defaultdict
from collections.abc import Sequence

import zenoh

from hmpcc.contract import protocol as proto
from hmpcc.transport.zenoh_io import alive_keys, open_session, wait_alive
from hmpcc_launch.children import ROOT, child_env, robot_argv
from hmpcc_launch.endpoints import ZenohFlags


def _client(flags: ZenohFlags):
    try:
        conf = flags.session_config("client", connect_timeout_ms=None)
    except ValueError as e:  # --secure without this role's files
        raise SystemExit(f"error: {e}") from None
    try:
        return open_session(conf)
    except ConnectionError as e:
        raise SystemExit(f"error: {e} — is a run live? (start one with `launch.py run`)") from None


# -- add / kill ------------------------------------------------------------------------------

def add_robot(run_id: str, flags: ZenohFlags, at: Sequence[float] | None, log: str | None,
              verbose: int, robot_id: int | None = None) -> int:
    """Start a robot process that joins the live run at pose `at` (x [m], y [m][, theta [rad]],
    default the scenario's next slot); it logs to the file `log` if given (else to a nameless
    temporary file, gone with it).  A robot that fails to join has its reason printed."""
    keys = proto.keys(run_id)
    with _client(flags) as s:  # say so at once when there is no run to join
        if not wait_alive(s, keys.alive_world, timeout=3.0):
            print(f"error: no world alive in run {run_id!r} at {flags.tool_connect()}",
                  file=sys.stderr)
            return 1
    robot_flags = flags.for_tool_child()  # --secure: the robot shows the robot certificate
    cmd = robot_argv(run_id, robot_flags, at=at, announce=True, verbose=verbose,
                     robot_id=robot_id)
    # The robot outlives this command: its own process group, stdin closed, stdout only for the
    # id, its log in a file (holding our stderr open would keep a caller waiting for EOF).
    log_file = open(log, "ab") if log else tempfile.TemporaryFile()
    with log_file:
        p = subprocess.Popen(cmd, cwd=ROOT, env=child_env(), stdin=subprocess.DEVNULL,
                             stdout=subprocess.PIPE, stderr=log_file, text=True,
                             start_new_session=True)
        line = p.stdout.readline().strip()  # "joined robot <id> pid <pid>", or EOF on failure
        p.stdout.close()
        if not line.startswith("joined robot"):
            code = p.wait()
            log_file.flush()
            log_file.seek(0)
            reason = _failure_reason(log_file.read().decode(errors="replace"))
            where = f"; its log: {log}" if log else ""
            print(f"error: the robot did not join (exit code {code}): {reason}{where}",
                  file=sys.stderr)
            return 1
    print(f"{line}" + (f" log {log}" if log else ""))
    return 0


def _failure_reason(log_text: str) -> str:
    """The reason a robot gave for ending (its ``robot: …`` line), else its last log line."""
    lines = [x.strip() for x in log_text.splitlines() if x.strip()]
    said = [x.removeprefix("robot: ") for x in lines if x.startswith("robot: ")]
    if said:
        return said[-1]
    return lines[-1] if lines else "it said nothing (run `add -v --log FILE` for its log)"


def kill_robot(run_id: str, flags: ZenohFlags, robot: int, hard: bool) -> int:
    """Make robot `robot` leave the live run (`hard`: crash, no goodbye); wait 10 s for it."""
    keys = proto.keys(run_id)
    with _client(flags) as s:
        if not alive_keys(s, keys.alive_robot(robot), timeout=2.0):
            print(f"error: robot {robot} is not alive in run {run_id!r}", file=sys.stderr)
            return 1
        op = "crash" if hard else "leave"
        s.put(keys.robot_control(robot), proto.encode(proto.Control(op=op, robot=robot)))
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            if not alive_keys(s, keys.alive_robot(robot), timeout=0.5):
                print(f"robot {robot} is gone")
                return 0
            time.sleep(0.1)
    print(f"error: robot {robot} did not leave within 10 s", file=sys.stderr)
    return 1


def stop_run(run_id: str, flags: ZenohFlags, timeout: float = 60.0) -> int:
    """Ask the world of run `run_id` to end the run: it writes its summary, withdraws its
    token, and every robot stops when that token goes; wait up to `timeout` [s] for it."""
    keys = proto.keys(run_id)
    last = {}

    def on_metrics(sample):
        try:
            last["step"] = proto.decode_metrics(sample.payload.to_bytes()).step
        except proto.ProtocolError:
            pass

    with _client(flags) as s:
        if not wait_alive(s, keys.alive_world, timeout=3.0):
            print(f"error: no world alive in run {run_id!r} at {flags.tool_connect()}",
                  file=sys.stderr)
            return 1
        sub = s.declare_subscriber(keys.metrics, on_metrics)
        s.put(keys.world_control, proto.encode(proto.Control(op="stop")))
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if not alive_keys(s, keys.alive_world, timeout=0.5):
                sub.undeclare()
                if "step" in last:
                    print(f"run {run_id!r} stopped at step {last['step']}: the world wrote its "
                          "summary and left; its robots stop with it")
                else:  # no step seen while stopping: it may have been waiting for step 0
                    print(f"run {run_id!r} stopped: the world left (one still waiting for its "
                          "robots writes no summary); its robots stop with it")
                return 0
            time.sleep(0.1)
        sub.undeclare()
    print(f"error: the world of run {run_id!r} did not end within {timeout:.0f} s",
          file=sys.stderr)
    return 1


# -- list --------------------------------------------------------------------------------------

def list_run(run_id: str, flags: ZenohFlags) -> int:
    """Print the live world (step, time) and each robot (pose, last solve time)."""
    keys = proto.keys(run_id)
    with _client(flags) as s:
        alive = alive_keys(s, f"{keys.prefix}/alive/**", timeout=2.0)
        if keys.alive_world not in alive:
            print(f"no world alive in run {run_id!r} at {flags.tool_connect()}", file=sys.stderr)
            return 1
        got = threading.Event()
        state = {}

        def on_state(sample):
            try:
                state["s"] = proto.decode_world_state(sample.payload.to_bytes())
                got.set()
            except proto.ProtocolError:
                pass

        sub = s.declare_subscriber(keys.state, on_state)
        got.wait(2.0)
        sub.undeclare()
        ws = state.get("s")
        robots = sorted(r for r in (proto.parse_robot_id(k) for k in alive) if r is not None)
        step = f"step {ws.step}, t = {ws.t:.1f} s" if ws else "waiting for step 0"
        print(f"world  run {run_id!r}  {step}")
        solve = {} if ws is None else {
            r: ms for r, ms in zip(ws.robot_ids.tolist(), ws.solve_ms.tolist(), strict=True)
            if ms >= 0}
        for r in robots:
            pose = ""
            if ws is not None and r in ws.robot_ids:
                i = int(list(ws.robot_ids).index(r))
                pose = "at ({:.2f}, {:.2f})".format(*ws.robot_states[i, :2])
            ms = f"  last solve {solve[r]:.2f} ms" if r in solve else ""
            print(f"robot {r:<4d} {pose}{ms}")
        if ws is not None:
            print(f"humans {len(ws.human_ids)}")
    return 0


# -- echo / hz ---------------------------------------------------------------------------------

def _line(key: str, payload: bytes, full: bool) -> str:
    """One line of `echo`: control characters of the key or the payload escaped (a sender's
    text never drives the terminal)."""
    shown = proto.printable(key)
    try:
        kind, value = proto.decode_any(key, payload)
    except proto.ProtocolError as e:
        return f"{shown} <undecodable: {proto.printable(e, proto.MAX_LOGGED)}>"
    text = proto.printable(json.dumps(value, separators=(",", ":"), default=str))
    if not full and len(text) > 400:
        text = text[:400] + "…"
    return f"{shown} {kind} {text}"


def echo(keyexpr: str, flags: ZenohFlags, count: int, timeout: float, full: bool) -> int:
    """Print the messages on `keyexpr` decoded, one line each; stop after `count` messages or
    `timeout` [s] (0: never); not `full`: long messages shortened."""
    stop = threading.Event()
    seen = [0]

    def on_sample(sample):
        if sample.kind == zenoh.SampleKind.DELETE:
            print(f"{proto.printable(sample.key_expr)} <deleted>", flush=True)
        else:
            print(_line(str(sample.key_expr), sample.payload.to_bytes(), full), flush=True)
        seen[0] += 1
        if count and seen[0] >= count:
            stop.set()

    signal.signal(signal.SIGINT, lambda *a: stop.set())
    with _client(flags) as s:
        if "/alive/" in keyexpr or keyexpr.endswith("/alive"):
            sub = s.liveliness().declare_subscriber(keyexpr, on_sample, history=True)
        else:
            sub = s.declare_subscriber(keyexpr, on_sample)
        stop.wait(timeout if timeout else None)
        sub.undeclare()
    return 0 if seen[0] or not count else 1


def hz(keyexpr: str, flags: ZenohFlags, window: float, windows: int) -> int:
    """Print the message rate of every key under `keyexpr` each `window` [s]; stop after
    `windows` windows (0: never)."""
    stop = threading.Event()
    lock = threading.Lock()
    counts: dict[str, int] = defaultdict(int)

    def on_sample(sample):
        with lock:
            counts[str(sample.key_expr)] += 1

    signal.signal(signal.SIGINT, lambda *a: stop.set())
    with _client(flags) as s:
        sub = s.declare_subscriber(keyexpr, on_sample)
        t0 = time.monotonic()
        done = 0
        while not stop.wait(window):
            with lock:
                snap = dict(counts)
                counts.clear()
            dt = time.monotonic() - t0
            t0 = time.monotonic()
            if not snap:
                print(f"no messages on {keyexpr}", flush=True)
            for key in sorted(snap):
                print(f"{key}: {snap[key] / dt:.1f} Hz ({snap[key]} in {dt:.1f} s)", flush=True)
            done += 1
            if windows and done >= windows:
                break
        sub.undeclare()
    return 0


# -- router ------------------------------------------------------------------------------------

def router(flags: ZenohFlags) -> int:
    """A Zenoh router (listening on the default endpoint unless told) until Ctrl-C or SIGTERM."""
    listen = list(flags.listen or [flags.default_endpoint])
    try:
        conf = dataclasses.replace(flags, listen=tuple(listen)).session_config("router")
    except ValueError as e:  # --secure without the router's files
        raise SystemExit(f"error: {e}") from None
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *a: stop.set())
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    try:
        session = open_session(conf)
    except ConnectionError as e:
        print(f"error: {e} — is another router (or a run) already listening there? Choose "
              "another endpoint with --listen tcp/0.0.0.0:PORT", file=sys.stderr)
        return 1
    with session as s:
        print(f"router {s.info.zid()} on {listen} "
              f"({socket.gethostname()}, pid {os.getpid()}); Ctrl-C to stop", flush=True)
        stop.wait()
    return 0
