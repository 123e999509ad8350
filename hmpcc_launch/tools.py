"""The launcher's live tools: add, kill, list, echo, hz, router (client sessions, one router).

Every tool is a client of the world (or of a router) at the default endpoint unless told
otherwise, and says so clearly when nothing answers instead of hanging.
"""

from __future__ import annotations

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

import zenoh

from hmpcc.contract import protocol as proto
from hmpcc.transport.zenoh_io import (
    DEFAULT_ENDPOINT,
    add_zenoh_args,
    alive_keys,
    config_from_args,
    open_session,
    session_config,
    wait_alive,
)


def _client(args):
    try:
        return open_session(config_from_args(args, "client", connect_timeout_ms=None))
    except ConnectionError as e:
        raise SystemExit(f"error: {e} — is a run live? (start one with `launch.py run`)") from None


def _endpoints(args) -> list[str]:
    return list(args.connect or [DEFAULT_ENDPOINT])


# -- add / kill ------------------------------------------------------------------------------

def cmd_add(args) -> int:
    from hmpcc_launch.distributed import ROOT, child_env, robot_command

    keys = proto.keys(args.run_id)
    with _client(args) as s:  # say so at once when there is no run to join
        if not wait_alive(s, keys.alive_world, timeout=3.0):
            print(f"error: no world alive in run {args.run_id!r} at {_endpoints(args)}",
                  file=sys.stderr)
            return 1
    cmd = robot_command(args.run_id, _endpoints(args), args.config, False, args.at,
                        announce=True, verbose=args.verbose)
    # The robot outlives this command: its own process group, stdin closed, stdout only for the
    # id, its log in a file (holding our stderr open would keep a caller waiting for EOF).
    log_path = args.log or os.path.join(tempfile.gettempdir(),
                                        f"hmpcc-{args.run_id}-robot-{time.time_ns()}.log")
    with open(log_path, "ab") as log:
        p = subprocess.Popen(cmd, cwd=ROOT, env=child_env(), stdin=subprocess.DEVNULL,
                             stdout=subprocess.PIPE, stderr=log, text=True,
                             start_new_session=True)
    line = p.stdout.readline().strip()  # "joined robot <id> pid <pid>", or EOF on failure
    p.stdout.close()
    if not line.startswith("joined robot"):
        code = p.wait()
        print(f"error: the robot did not join (exit code {code}); its log: {log_path}",
              file=sys.stderr)
        return 1
    print(f"{line} log {log_path}")
    return 0


def cmd_kill(args) -> int:
    keys = proto.keys(args.run_id)
    with _client(args) as s:
        if not alive_keys(s, keys.alive_robot(args.id), timeout=2.0):
            print(f"error: robot {args.id} is not alive in run {args.run_id!r}", file=sys.stderr)
            return 1
        op = "crash" if args.hard else "leave"
        s.put(keys.robot_control(args.id), proto.encode(proto.Control(op=op, robot=args.id)))
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            if not alive_keys(s, keys.alive_robot(args.id), timeout=0.5):
                print(f"robot {args.id} is gone")
                return 0
            time.sleep(0.1)
    print(f"error: robot {args.id} did not leave within 10 s", file=sys.stderr)
    return 1


# -- list --------------------------------------------------------------------------------------

def cmd_list(args) -> int:
    keys = proto.keys(args.run_id)
    with _client(args) as s:
        alive = alive_keys(s, f"{keys.prefix}/alive/**", timeout=2.0)
        if keys.alive_world not in alive:
            print(f"no world alive in run {args.run_id!r} at {_endpoints(args)}", file=sys.stderr)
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
        print(f"world  run {args.run_id!r}  {step}")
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
    try:
        kind, value = proto.decode_any(key, payload)
    except proto.ProtocolError as e:
        return f"{key} <undecodable: {e}>"
    text = json.dumps(value, separators=(",", ":"), default=str)
    if not full and len(text) > 400:
        text = text[:400] + "…"
    return f"{key} {kind} {text}"


def cmd_echo(args) -> int:
    stop = threading.Event()
    count = [0]

    def on_sample(sample):
        if sample.kind == zenoh.SampleKind.DELETE:
            print(f"{sample.key_expr} <deleted>", flush=True)
        else:
            print(_line(str(sample.key_expr), sample.payload.to_bytes(), args.full), flush=True)
        count[0] += 1
        if args.count and count[0] >= args.count:
            stop.set()

    signal.signal(signal.SIGINT, lambda *a: stop.set())
    with _client(args) as s:
        if "/alive/" in args.keyexpr or args.keyexpr.endswith("/alive"):
            sub = s.liveliness().declare_subscriber(args.keyexpr, on_sample, history=True)
        else:
            sub = s.declare_subscriber(args.keyexpr, on_sample)
        stop.wait(args.timeout if args.timeout else None)
        sub.undeclare()
    return 0 if count[0] or not args.count else 1


def cmd_hz(args) -> int:
    stop = threading.Event()
    lock = threading.Lock()
    counts: dict[str, int] = defaultdict(int)

    def on_sample(sample):
        with lock:
            counts[str(sample.key_expr)] += 1

    signal.signal(signal.SIGINT, lambda *a: stop.set())
    with _client(args) as s:
        sub = s.declare_subscriber(args.keyexpr, on_sample)
        t0 = time.monotonic()
        windows = 0
        while not stop.wait(args.window):
            with lock:
                snap = dict(counts)
                counts.clear()
            dt = time.monotonic() - t0
            t0 = time.monotonic()
            if not snap:
                print(f"no messages on {args.keyexpr}", flush=True)
            for key in sorted(snap):
                print(f"{key}: {snap[key] / dt:.1f} Hz ({snap[key]} in {dt:.1f} s)", flush=True)
            windows += 1
            if args.windows and windows >= args.windows:
                break
        sub.undeclare()
    return 0


# -- router ------------------------------------------------------------------------------------

def cmd_router(args) -> int:
    conf = session_config("router", args.connect or (), args.listen or [DEFAULT_ENDPOINT],
                          args.config)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *a: stop.set())
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    with open_session(conf) as s:
        print(f"router {s.info.zid()} on {args.listen or [DEFAULT_ENDPOINT]} "
              f"({socket.gethostname()}, pid {os.getpid()}); Ctrl-C to stop", flush=True)
        stop.wait()
    return 0


def add_tool_parsers(sub) -> None:
    def tool(name, help, func):
        p = sub.add_parser(name, help=help, description=help)
        p.add_argument("--run-id", default="default", help="the run's id (default 'default')")
        add_zenoh_args(p)
        p.set_defaults(func=func)
        return p

    p = tool("add", "start a robot process that joins the live run", cmd_add)
    p.add_argument("--at", type=float, nargs="+", metavar="X Y [THETA]",
                   help="start pose (default: the next scenario slot, or a free pose)")
    p.add_argument("--log", help="the robot's log file (default: one in the temp folder)")
    p = tool("kill", "make robot ID leave the live run", cmd_kill)
    p.add_argument("id", type=int)
    p.add_argument("--hard", action="store_true", help="kill it abruptly (as a crash)")
    tool("list", "the live world and robots, with each robot's last solve time", cmd_list)
    p = tool("echo", "print the messages on KEYEXPR decoded, one line each", cmd_echo)
    p.add_argument("keyexpr", help="absolute key expression, e.g. 'hmpcc/default/**'")
    p.add_argument("--count", type=int, default=0, help="stop after N messages")
    p.add_argument("--timeout", type=float, default=0, help="[s] stop after this long")
    p.add_argument("--full", action="store_true", help="do not shorten long messages")
    p = tool("hz", "message rates on KEYEXPR, per key", cmd_hz)
    p.add_argument("keyexpr")
    p.add_argument("--window", type=float, default=1.0, help="[s] averaging window")
    p.add_argument("--windows", type=int, default=0, help="stop after N windows")
    p = sub.add_parser("router", help="a Zenoh router for a fleet over several hosts",
                       description="A Zenoh session in router mode (Zenoh's own routing).")
    add_zenoh_args(p)
    p.set_defaults(func=cmd_router)
