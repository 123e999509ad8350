"""The launcher's live tools: add, kill, stop, list, echo, hz, keys, router (client sessions, one
router).

Every tool is a client of the world (or of a router) at the default endpoint unless told
otherwise, and says so clearly when nothing answers instead of hanging.  Each takes parsed
values (cli parses the flags); what it prints is its output, its return value the exit code.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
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

# where zenoh's Rust source says it failed ("  at /root/.cargo/…/orchestrator.rs:447."): no
# help to a user, so left out of the messages
_RUST_PLACE = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")


def plain_error(text: str) -> str:
    """A zenoh error without the Rust source path it names."""
    return _RUST_PLACE.sub("", str(text)).strip()


def _client(flags: ZenohFlags):
    try:
        conf = flags.session_config("client", connect_timeout_ms=None)
    except ValueError as e:  # --secure without this role's files
        raise SystemExit(f"error: {e}") from None
    try:
        return open_session(conf)
    except ConnectionError as e:
        where = ", ".join(flags.tool_connect())
        raise SystemExit(f"error: nothing answers at {where}: is a run live there? (start one "
                         "with `hmpcc run`; a run elsewhere: --connect ITS_ENDPOINT)\n"
                         f"({plain_error(e)})") from None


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


# -- echo / hz / keys -------------------------------------------------------------------------

WAIT_FOR_TRAFFIC = 3.0  # [s] echo and hz say so, and fail, when nothing came on the key by then
# every key of a run, relative to hmpcc/<run>/, and what travels on it (docs/design.md §2)
RUN_KEYS = {
    "world/state": "WorldState", "world/metrics": "Metrics", "world/control": "Control",
    "world/map": "RobotSpec (queryable)", "world/join": "JoinRequest -> JoinReply (queryable)",
    "robot/*/sense": "SensedView", "robot/*/cmd": "Command", "robot/*/control": "Control",
    "alive/world": "liveliness token", "alive/robot/*": "liveliness token",
}


def run_key(keyexpr: str, run_id: str) -> str:
    """The key expression `keyexpr` of run `run_id`: relative to ``hmpcc/<run>/``
    (``world/metrics``, ``robot/0/**``) unless it starts with ``hmpcc/`` already.  SystemExit
    (code 2) for a key expression zenoh cannot take, or one that matches no key of a run."""
    prefix = proto.keys(run_id).prefix
    full = keyexpr if keyexpr.split("/", 1)[0] == proto.ROOT else f"{prefix}/{keyexpr.strip('/')}"
    try:
        expr = zenoh.KeyExpr(full)
    except zenoh.ZError as e:
        raise SystemExit(f"error: {keyexpr!r} is not a key expression: {plain_error(e)}") from None
    run_of = full.split("/")[1] if full.count("/") else "*"
    patterns = [f"{proto.ROOT}/{run_of if '*' not in run_of else '*'}/{k}" for k in RUN_KEYS]
    if not any(expr.intersects(zenoh.KeyExpr(p)) for p in patterns):
        known = ", ".join(RUN_KEYS)
        raise SystemExit(f"error: {full} matches no key of a run; the keys (relative to "
                         f"{proto.ROOT}/<run-id>/, as echo and hz take them) are: {known}")
    return full


def _has_liveliness(full: str) -> bool:
    return zenoh.KeyExpr(full).intersects(zenoh.KeyExpr(f"{proto.ROOT}/*/alive/**"))


def _has_data(full: str) -> bool:
    expr = zenoh.KeyExpr(full)
    return any(expr.intersects(zenoh.KeyExpr(f"{proto.ROOT}/*/{k}"))
               for k in RUN_KEYS if not k.startswith("alive"))


def _nothing_on(full: str, run_id: str) -> None:
    print(f"error: nothing on {full} within {WAIT_FOR_TRAFFIC:g} s. Is the run {run_id!r} live "
          "and past step 0? `hmpcc keys` lists the keys that carry messages now, `hmpcc list` "
          "the run.", file=sys.stderr)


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


def echo(keyexpr: str, run_id: str, flags: ZenohFlags, count: int, timeout: float,
         full: bool) -> int:
    """Print the messages on `keyexpr` (relative to the run, `run_key`) decoded, one line each;
    stop after `count` messages or `timeout` [s] (0: never); not `full`: long messages
    shortened.  Nothing within WAIT_FOR_TRAFFIC s: say so, exit code 1."""
    key = run_key(keyexpr, run_id)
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
        subs = []
        if _has_liveliness(key):
            subs.append(s.liveliness().declare_subscriber(key, on_sample, history=True))
        if _has_data(key):
            subs.append(s.declare_subscriber(key, on_sample))
        first = WAIT_FOR_TRAFFIC if not timeout else min(timeout, WAIT_FOR_TRAFFIC)
        stopped = stop.wait(first)
        if not stopped and seen[0] == 0:
            for sub in subs:
                sub.undeclare()
            _nothing_on(key, run_id)
            return 1
        if not stopped:
            stop.wait(None if not timeout else max(0.0, timeout - first))
        for sub in subs:
            sub.undeclare()
    return 0 if seen[0] else 1


def hz(keyexpr: str, run_id: str, flags: ZenohFlags, window: float, windows: int) -> int:
    """Print the message rate of every key under `keyexpr` (relative to the run) each `window`
    [s]; stop after `windows` windows (0: never).  Nothing within WAIT_FOR_TRAFFIC s (or the
    first window, if longer): say so, exit code 1."""
    key = run_key(keyexpr, run_id)
    stop = threading.Event()
    lock = threading.Lock()
    counts: dict[str, int] = defaultdict(int)
    total = [0]

    def on_sample(sample):
        with lock:
            counts[str(sample.key_expr)] += 1
            total[0] += 1

    signal.signal(signal.SIGINT, lambda *a: stop.set())
    with _client(flags) as s:
        sub = s.declare_subscriber(key, on_sample)
        t0 = began = time.monotonic()
        done = 0
        while not stop.wait(window):
            with lock:
                snap = dict(counts)
                counts.clear()
            dt = time.monotonic() - t0
            t0 = time.monotonic()
            if not total[0] and t0 - began >= WAIT_FOR_TRAFFIC:
                sub.undeclare()
                _nothing_on(key, run_id)
                return 1
            if not snap:
                print(f"no messages on {key}", flush=True)
            for k in sorted(snap):
                print(f"{k}: {snap[k] / dt:.1f} Hz ({snap[k]} in {dt:.1f} s)", flush=True)
            done += 1
            if windows and done >= windows:
                break
        sub.undeclare()
    return 0 if total[0] else 1


def _message_type(key: str, payload: bytes) -> str:
    """The class name of the message a sample carries (``?`` if it does not decode)."""
    try:
        name, _ = proto.decode_any(key, payload)
    except proto.ProtocolError:
        return "?"
    cls = proto.MESSAGE_TYPES.get(name)
    return cls.__name__ if cls is not None else name


def list_keys(run_id: str, flags: ZenohFlags, window: float) -> int:
    """Print the live keys of run `run_id` (relative to ``hmpcc/<run>/``) with their message
    types, rates over `window` [s] and mean sizes, as ``ros2 topic list -t`` does; the world's
    queryables and the liveliness tokens too.  Exit code 1 when nothing of the run is live."""
    keys = proto.keys(run_id)
    lock = threading.Lock()
    seen: dict[str, list] = {}  # key -> [count, bytes, type]

    def on_sample(sample):
        key, payload = str(sample.key_expr), sample.payload.to_bytes()
        with lock:
            entry = seen.get(key)
            if entry is None:
                seen[key] = [1, len(payload), _message_type(key, payload)]
            else:
                entry[0] += 1
                entry[1] += len(payload)

    with _client(flags) as s:
        sub = s.declare_subscriber(keys.all, on_sample)
        t0 = time.monotonic()
        alive = alive_keys(s, f"{keys.prefix}/alive/**", timeout=min(window, 2.0))
        time.sleep(max(0.0, window - (time.monotonic() - t0)))
        dt = time.monotonic() - t0
        sub.undeclare()
    if not alive and not seen:
        print(f"error: nothing of run {run_id!r} is live at {', '.join(flags.tool_connect())} "
              "(another run: --run-id ID; another host: --connect ENDPOINT)", file=sys.stderr)
        return 1
    cut = len(keys.prefix) + 1
    rows = [(k[cut:], f"[{t}]", f"{n / dt:.1f} Hz", f"{b / n:.0f} B")
            for k, (n, b, t) in sorted(seen.items())]
    if keys.alive_world in alive:
        rows += [(k, f"[{RUN_KEYS[k].removesuffix(' (queryable)')}]", "queryable", "")
                 for k in ("world/map", "world/join")]
    rows += [(k[cut:], "[liveliness token]", "alive", "") for k in alive]
    width = [max(len(r[i]) for r in rows) for i in range(3)]
    print(f"run {run_id!r}: keys under {keys.prefix}/ (as echo and hz take them), "
          f"over {dt:.1f} s")
    for r in rows:
        print(f"{r[0]:<{width[0]}}  {r[1]:<{width[1]}}  {r[2]:>{width[2]}}  {r[3]}".rstrip())
    if not seen:
        print("(no messages yet: a world waiting for step 0 publishes nothing)")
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
