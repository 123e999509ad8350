"""Several hosts: a router, the world and robots in two network namespaces joined by a veth pair.

Host A runs `launch.py router` and the world (`run --world-only`, a peer connected to the
router); host B runs one `launch.py add` per robot (clients of the router).  Every byte between
the hosts crosses the veth link, so cutting that link is a real network partition.  Needs root
and `ip` (iproute2); skipped with the reason otherwise.

Zenoh 1.10 sets SO_LINGER = 10 s on its TCP links, so closing a link whose peer is unreachable
(unacknowledged bytes in the socket) blocks the closing thread for up to 10 s.  Lease expiries
are handled on the RX runtime, which has 2 worker threads by default: when two robots behind the
cut link expire together, both workers block and the router routes nothing for ~10 s (measured:
a 10.0-10.3 s gap in the world's metrics in 4 of 5 runs; the robot on host A goes silent and
stops).  The project's processes therefore start with ``ZENOH_RUNTIME`` giving the RX runtime
8 workers (no gap in 5 of 5 runs; launch.py, world/__main__.py, agents/__main__.py): this test
runs the shipped configuration and fails if that default is lost.
"""

import csv
import itertools
import json
import os
import re
import selectors
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from hmpcc.contract.scenario import dump_scenario, load_scenario, resolve, with_overrides
from hmpcc_launch.inprocess import run_inprocess

from .distributed_util import LAUNCH, ROOT, TCP_ESTABLISHED, TCP_LISTEN, kill_all, tcp_sockets

PORT = 7447
DT = 0.1  # [s] the scenarios' step
_count = itertools.count()


def _ip(*args, check=True) -> subprocess.CompletedProcess:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if check and r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")
    return r


@dataclass
class Hosts:
    """Two namespaces `a`, `b` joined by veth `veth_a` (10.200.X.1) – `veth_b` (10.200.X.2)."""

    a: str
    b: str
    veth_a: str
    veth_b: str
    addr_a: str
    addr_b: str
    procs: list = field(default_factory=list)  # Popen objects we started
    pids: set = field(default_factory=set)  # detached robot pids (`add` reparents them)

    @property
    def endpoint(self) -> str:
        return f"tcp/{self.addr_a}:{PORT}"

    def launch(self, ns: str, *args, **kw) -> subprocess.Popen:
        """`launch.py ARGS` on host `ns` (same pid and mount space, its own network)."""
        # output into files unless a pipe is asked for and read: a full pipe blocks the writer
        kw.setdefault("stdout", tempfile.TemporaryFile())
        kw.setdefault("stderr", tempfile.TemporaryFile())
        env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}  # the shipped default
        p = subprocess.Popen(
            ["ip", "netns", "exec", ns, sys.executable, LAUNCH, *map(str, args)],
            cwd=ROOT,
            text=True,
            env=env,
            **kw,
        )
        self.procs.append(p)
        return p

    def netns_inode(self, ns: str) -> int:
        return os.stat(f"/run/netns/{ns}").st_ino


def _namespace_pids(ns: str) -> list[int]:
    r = _ip("netns", "pids", ns, check=False)
    return [int(x) for x in r.stdout.split()] if r.returncode == 0 else []


@pytest.fixture
def hosts():
    if shutil.which("ip") is None:
        pytest.skip("`ip` (iproute2) is not installed: cannot create network namespaces")
    if os.geteuid() != 0:
        pytest.skip(f"network namespaces need root (euid {os.geteuid()})")
    n = next(_count)
    tag = f"{os.getpid()}x{n}"
    x = (os.getpid() + n) % 250 + 1
    h = Hosts(
        a=f"hmA{tag}",
        b=f"hmB{tag}",
        veth_a=f"hva{tag}"[:15],
        veth_b=f"hvb{tag}"[:15],
        addr_a=f"10.200.{x}.1",
        addr_b=f"10.200.{x}.2",
    )
    made = []
    try:
        r = _ip("netns", "add", h.a, check=False)
        if r.returncode != 0:
            text = r.stderr.strip()
            if "ermi" in text or "EPERM" in text or "not permitted" in text:
                pytest.skip(f"network namespaces are not permitted here: {text}")
            raise RuntimeError(f"ip netns add {h.a}: {text}")
        made.append(h.a)
        _ip("netns", "add", h.b)
        made.append(h.b)
        _ip("link", "add", h.veth_a, "type", "veth", "peer", "name", h.veth_b)
        _ip("link", "set", h.veth_a, "netns", h.a)
        _ip("link", "set", h.veth_b, "netns", h.b)
        for ns, dev, addr in ((h.a, h.veth_a, h.addr_a), (h.b, h.veth_b, h.addr_b)):
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield h
    finally:
        for p in h.procs:
            if p.poll() is None:
                p.kill()
        for ns in made:  # whatever still runs on our hosts was started by this test
            kill_all(_namespace_pids(ns))
        kill_all(h.pids)
        for p in h.procs:
            try:
                p.communicate(timeout=10)
            except (subprocess.TimeoutExpired, ValueError):
                pass
        for ns in made:
            _ip("netns", "del", ns, check=False)
        _ip("link", "del", h.veth_a, check=False)  # only if it never left the root namespace


def _read_line(p: subprocess.Popen, timeout: float) -> str:
    sel = selectors.DefaultSelector()
    sel.register(p.stdout, selectors.EVENT_READ)
    try:
        if not sel.select(timeout):
            return ""
        return p.stdout.readline()
    finally:
        sel.close()


def _start_router(h: Hosts) -> subprocess.Popen:
    router = h.launch(h.a, "router", "--listen", h.endpoint, stdout=subprocess.PIPE)
    line = _read_line(router, 30)
    if not line.startswith("router "):
        router.kill()
        router.wait(10)
        pytest.fail(f"the router did not start: {line!r} {_text(router.stderr)}")
    return router


def _add_robots(h: Hosts, hosts_of_robots, run_id, logdir: Path) -> dict:
    """Start one `launch.py add` per entry of `hosts_of_robots` at once.

    {robot id: (host, pid, log path)}.  At once, not one after the other: see the report on
    agents/node.py (a real-time robot gives up when step 0 takes more than 10 ticks to come).
    The world must be alive first (`add` waits 3 s for it, and a loaded machine starts a
    world more slowly): `launch.py list` on host A is asked until it sees it.
    """
    _wait_for_world(h, run_id, 90)
    adds = []
    for i, ns in enumerate(hosts_of_robots):
        log = logdir / f"robot{i}.log"
        adds.append(
            (
                log,
                h.launch(
                    ns,
                    "-v",
                    "add",
                    "--connect",
                    h.endpoint,
                    "--run-id",
                    run_id,
                    "--log",
                    log,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                ),
                ns,
            )
        )
    robots = {}
    for log, p, ns in adds:
        out, err = p.communicate(timeout=60)
        m = re.match(r"joined robot (\d+) pid (\d+)", out)
        text = log.read_text()[-2000:] if log.exists() else ""
        assert p.returncode == 0 and m, (out, err, text)
        h.pids.add(int(m[2]))
        robots[int(m[1])] = (ns, int(m[2]), log)
    return robots


def _wait_for_world(h: Hosts, run_id: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while True:
        probe = h.launch(h.a, "list", "--connect", h.endpoint, "--run-id", run_id)
        if probe.wait(60) == 0:
            return
        if time.monotonic() > deadline:
            pytest.fail(f"no world alive in run {run_id!r} after {timeout:.0f} s")
        time.sleep(0.5)


def _text(f) -> str:
    """What a process wrote to its (temporary) output file."""
    f.seek(0)
    return f.read().decode(errors="replace")[-3000:]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _hex_ip(addr: str) -> str:
    """An IPv4 address as /proc/net/tcp writes it (little-endian hex)."""
    return "".join(f"{int(b):02X}" for b in reversed(addr.split(".")))


def _robot_rows(out: Path) -> list[dict]:
    with open(out / "states.csv") as f:
        return [r for r in csv.DictReader(f) if r["kind"] == "robot"]


def _scenario(tmp_path, duration, robots, humans, seed):
    s = resolve(
        with_overrides(
            load_scenario("crowd"), seed=seed, duration=duration, robots=robots, humans=humans
        )
    )
    dump_scenario(s, tmp_path / "s.toml")
    return s


def test_router_world_and_robots_on_two_hosts_reproduce_the_inprocess_run(hosts, tmp_path):
    h, run_id = hosts, "mh-lockstep"
    s = _scenario(tmp_path, duration=2.0, robots=3, humans=2, seed=3)
    run_inprocess(s, tmp_path / "inproc", progress=False)
    _start_router(h)
    world = h.launch(
        h.a,
        "run",
        tmp_path / "s.toml",
        "--world-only",
        "--connect",
        h.endpoint,
        "--run-id",
        run_id,
        "--out",
        tmp_path / "dist",
        "--quiet",
        "--start-timeout",
        "60",
    )
    robots = _add_robots(h, [h.b] * s.robots.count, run_id, tmp_path)
    assert sorted(robots) == list(range(s.robots.count))
    for rid, (_, pid, _) in robots.items():  # the robots really are on host B, linked to A only
        assert os.stat(f"/proc/{pid}/ns/net").st_ino == h.netns_inode(h.b), rid
        socks = tcp_sockets(pid)
        assert not [x for x in socks if x["state"] == TCP_LISTEN], socks
        links = [x for x in socks if x["state"] == TCP_ESTABLISHED]
        assert links and all(x["remote"] == (_hex_ip(h.addr_a), PORT) for x in links), socks
    assert world.wait(timeout=120) == 0, _text(world.stderr)
    a = (tmp_path / "inproc" / "states.csv").read_bytes()
    b = (tmp_path / "dist" / "states.csv").read_bytes()
    assert len(a) > 1000 and a == b
    assert (tmp_path / "inproc" / "metrics.csv").read_bytes() == (
        tmp_path / "dist" / "metrics.csv"
    ).read_bytes()
    summary = json.loads((tmp_path / "dist" / "summary.json").read_text())
    assert summary["mode"] == "lockstep" and summary["steps"] == s.steps
    assert summary["solver"]["missed_commands"] == 0 and summary["robots_left"] == []
    # the world's token went with the world: every robot on host B exits by itself
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and any(_alive(p) for _, p, _ in robots.values()):
        time.sleep(0.05)
    assert not [r for r, (_, p, _) in robots.items() if _alive(p)]


class _Steps:
    """The world's metrics steps as seen on host A (`launch.py echo`), with arrival times."""

    def __init__(self, p: subprocess.Popen):
        self.seen: list[tuple[float, int]] = []  # (time.monotonic(), step)
        self.lock = threading.Lock()
        self.thread = threading.Thread(target=self._read, args=(p,), daemon=True)
        self.thread.start()

    def _read(self, p):
        for line in p.stdout:
            m = re.search(r' metrics \{"step":(\d+)', line)
            if m:
                with self.lock:
                    self.seen.append((time.monotonic(), int(m[1])))

    def last(self) -> tuple[float, int] | None:
        with self.lock:
            return self.seen[-1] if self.seen else None


def test_cutting_the_link_mid_run_stops_the_cut_off_robots_and_the_world_drops_them(
    hosts, tmp_path
):
    h, run_id = hosts, "mh-cut"
    s = _scenario(tmp_path, duration=7.0, robots=3, humans=2, seed=4)
    _start_router(h)
    world = h.launch(
        h.a,
        "run",
        tmp_path / "s.toml",
        "--world-only",
        "--realtime",
        "--connect",
        h.endpoint,
        "--run-id",
        run_id,
        "--out",
        tmp_path / "run",
        "--quiet",
        "--start-timeout",
        "60",
    )
    # one robot on host A (it keeps its link), two on host B (cut off)
    robots = _add_robots(h, [h.a, h.b, h.b], run_id, tmp_path)
    # the steps from here (echo gives up after 3 s without a message: not before the run is on)
    echo = h.launch(
        h.a,
        "echo",
        f"hmpcc/{run_id}/world/metrics",
        "--connect",
        h.endpoint,
        "--timeout",
        "60",
        stdout=subprocess.PIPE,
    )
    steps = _Steps(echo)
    cut_off = sorted(r for r, (ns, _, _) in robots.items() if ns == h.b)
    (kept,) = [r for r, (ns, _, _) in robots.items() if ns == h.a]
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and (steps.last() or (0, 0))[1] < 25:
        time.sleep(0.01)
    assert steps.last() is not None and steps.last()[1] >= 25, "the run did not start"
    _ip("-n", h.b, "link", "set", h.veth_b, "down")
    t_cut = time.monotonic()
    seen_at, cut_step = steps.last()  # the last step the world published before the cut
    assert t_cut - seen_at < DT + 0.05
    gone_after = {}
    while time.monotonic() < t_cut + 8.0 and len(gone_after) < len(cut_off):
        for r in cut_off:
            if r not in gone_after and not _alive(robots[r][1]):
                gone_after[r] = time.monotonic() - t_cut
        time.sleep(0.02)
    assert sorted(gone_after) == cut_off, f"cut-off robots still running after 8 s: {gone_after}"
    assert world.wait(timeout=60) == 0, _text(world.stderr)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["steps"] == s.steps and summary["mode"] == "realtime"
    left = {e["robot"]: e["step"] for e in summary["robots_left"]}
    assert sorted(left) == cut_off
    rows = _robot_rows(tmp_path / "run")
    last_seen = {r: max(int(x["step"]) for x in rows if int(x["id"]) == r) for r in robots}
    # the robot on host A served the whole run, and the router kept routing through the cut
    assert last_seen[kept] == s.steps
    assert summary["solver"]["per_robot"][str(kept)]["steps"] >= s.steps - 2
    assert "no view for" not in robots[kept][2].read_text()
    deadline = time.monotonic() + 5.0  # the echo prints the world's last metrics a bit later
    while time.monotonic() < deadline and steps.last()[1] < s.steps:
        time.sleep(0.02)
    with steps.lock:
        after = [(t, k) for t, k in steps.seen if t >= seen_at]
    gaps = [b[0] - a[0] for a, b in zip(after, after[1:], strict=False)]
    assert after[-1][1] == s.steps and max(gaps) < 1.0, f"metrics stalled {max(gaps):.1f} s"
    report = {
        r: {
            "dropped_after_steps": last_seen[r] - cut_step,
            "robots_left_step": left[r],
            "process_gone_after_s": round(gone_after[r], 2),
        }
        for r in cut_off
    }
    print(f"cut at step {cut_step}: {report}")
    for r in cut_off:
        # not before the cut, and within ~1.5 s of it (lease 1 s, plus a tick or two)
        assert cut_step < last_seen[r] <= cut_step + 17, report
        assert left[r] in (last_seen[r], last_seen[r] + 1), report  # dropped between steps
        assert gone_after[r] < 5.0, report
        log = robots[r][2].read_text()
        assert re.search(rf"robot {r} leaves after \d+ commands", log), log[-2000:]
        assert "no view for" in log or "liveliness token is gone" in log, log[-2000:]
