"""What a viewer costs a live run, and what an MCAP file costs a run folder.

Prints numbers, asserts nothing::

    .venv/bin/python benchmarks/bench_view.py [--parts tick mcap] [--robots 50] [--humans 10]
        [--duration 20] [--keep DIR]

tick. Real time at 10 Hz with N robots (default 50) running the baseline controller (50 HMPCC
   robots do not hold 10 Hz on 2 cores, viewer or not: benchmarks/bench_distributed.py), started
   as ``run --world-only`` plus N robot processes that wait for step 0 however long the team
   takes to join (as bench_distributed.py's --patient-robots).  The same run twice: without a
   viewer, then with ``launch.py view`` and its page open in headless Chromium (an HTTP client
   polling /api/frame like the page when there is no Chromium).  Measured over the run's middle:
   the world's tick interval (world/state arrivals at an outside client), the world's CPU per
   tick (/proc), late commands and robots stopped for silence (summary.json), and the viewer's
   frames built per second, the page's draws per second and their CPU.
mcap. ``write_run_mcap`` of the tick part's run folder and of a default 15 s in-process run:
   time per step and file size, beside the run's own wall time.

Other processes on the machine change every number here; the load average is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = str(ROOT / "launch.py")
sys.path.insert(0, str(ROOT))

# robots that do not give up while the rest of a large team joins (agents/node.py starts its
# silence clock at join, before step 0 can come)
_PATIENT_ROBOT = (
    "import runpy, sys; import agents.node as n; n.SILENT_TICKS = 10**9; "
    "sys.argv = ['agents', *sys.argv[1:]]; "
    "runpy.run_module('agents', run_name='__main__', alter_sys=True)"
)
_TICKS = os.sysconf("SC_CLK_TCK")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} CPUs"


def _tree(pid: int) -> list[int]:
    """pid and all its descendants."""
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        out.append(p)
        try:
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return out


def _cpu_s(pids) -> float:
    """[s] user + system CPU time of processes so far."""
    total = 0
    for p in pids:
        try:
            fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])
        except (OSError, IndexError):
            pass
    return total / _TICKS


class StateClock:
    """An outside client that timestamps every world/state (time.perf_counter [s])."""

    def __init__(self, endpoint: str, run_id: str):
        from hmpcc.contract import protocol as proto
        from hmpcc.transport.zenoh_io import open_session, session_config

        self.proto = proto
        self.arrivals: list[tuple[float, bytes]] = []
        self.session = open_session(session_config("client", [endpoint],
                                                   connect_timeout_ms=60000))
        self.sub = self.session.declare_subscriber(proto.keys(run_id).state, self._on)

    def _on(self, sample) -> None:
        self.arrivals.append((time.perf_counter(), sample.payload.to_bytes()))

    def steps(self) -> list[tuple[float, int]]:
        return [(t, self.proto.decode_world_state(p).step) for t, p in list(self.arrivals)]

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


class Page:
    """The view's page: headless Chromium, or an HTTP client polling like the page."""

    def __init__(self, url: str):
        from tests.browser_util import Browser, find_chromium

        self.url = url
        self.browser = None
        self._stop = threading.Event()
        self.polled = 0
        if find_chromium():
            self.browser = Browser(1280, 720)
            self.browser.goto(url)
            self.kind = "headless Chromium"
        else:
            self._thread = threading.Thread(target=self._poll, daemon=True)
            self._thread.start()
            self.kind = "HTTP poller (no chromium)"

    def _poll(self) -> None:
        seq = 0
        while not self._stop.is_set():
            with urllib.request.urlopen(f"{self.url}api/frame?after={seq}&wait=2") as r:
                body = json.loads(r.read())
            if body:
                seq = body["seq"]
                self.polled += 1

    def draws(self) -> int:
        if self.browser is None:
            return self.polled
        return int(self.browser.evaluate("window.hmpccView ? hmpccView.draws() : 0") or 0)

    def pids(self) -> list[int]:
        return _tree(self.browser.proc.pid) if self.browser else []

    def close(self) -> None:
        self._stop.set()
        if self.browser:
            self.browser.close()


def _launch(args, log: Path) -> subprocess.Popen:
    f = open(log, "w")  # handed to the child
    return subprocess.Popen([sys.executable, LAUNCH, *map(str, args)], cwd=ROOT, stdout=f,
                            stderr=subprocess.STDOUT)


def _patient_robots(n: int, run_id: str, endpoint: str, log: Path) -> list[subprocess.Popen]:
    from hmpcc_launch.distributed import child_env

    f = open(log, "w")
    return [subprocess.Popen([sys.executable, "-c", _PATIENT_ROBOT, "--run-id", run_id,
                              "--connect", endpoint], cwd=ROOT, env=child_env(),
                             stdin=subprocess.DEVNULL, stdout=f, stderr=subprocess.STDOUT)
            for _ in range(n)]


def _view_url(log: Path, timeout: float = 300.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        m = re.search(r"http://127\.0\.0\.1:\d+/", log.read_text())
        if m:
            return m.group(0)
        time.sleep(0.2)
    raise RuntimeError(f"the viewer printed no URL: {log.read_text()}")


def _frames_built(url: str) -> int:
    with urllib.request.urlopen(url + "api/info") as r:
        return int(json.loads(r.read())["frames_built"])


def run_once(tmp: Path, n: int, humans: int, duration: float, viewer: bool) -> dict:
    """One real-time run; the numbers of its middle (from 25 % to 85 % of the duration)."""
    tmp.mkdir(parents=True, exist_ok=True)
    port, run_id = _free_port(), f"bench-view-{os.getpid()}-{int(viewer)}"
    ep, out = f"tcp/127.0.0.1:{port}", tmp / f"run-{'view' if viewer else 'plain'}"
    world = _launch(["run", "convex", "--controller", "baseline", "--robots", n, "--humans",
                     humans, "--duration", duration, "--realtime", "--world-only", "--run-id",
                     run_id, "--listen", ep, "--out", out, "--quiet", "--start-timeout", 600],
                    tmp / f"world-{int(viewer)}.log")
    clock = StateClock(ep, run_id)
    view = page = None
    robots: list[subprocess.Popen] = []
    try:
        if viewer:  # before the robots: it starts faster on a quiet machine
            view = _launch(["view", "--no-browser", "--port", 0, "--connect", ep, "--run-id",
                            run_id], tmp / "view.log")
            page = Page(_view_url(tmp / "view.log"))
        robots = _patient_robots(n, run_id, ep, tmp / f"robots-{int(viewer)}.log")
        while not clock.arrivals:  # step 0: the whole team has joined
            if world.poll() is not None:
                log = (tmp / f"world-{int(viewer)}.log").read_text()
                raise RuntimeError(f"the world ended: {log[-500:]}")
            time.sleep(0.2)
        time.sleep(0.25 * duration)
        world_pids = [p for p in _tree(world.pid) if p != world.pid]
        t0, cpu0 = time.perf_counter(), _cpu_s(world_pids)
        v0 = (_cpu_s([view.pid]), _cpu_s(page.pids()), _frames_built(page.url),
              page.draws()) if viewer else None
        time.sleep(0.6 * duration)
        t1, cpu1 = time.perf_counter(), _cpu_s(world_pids)
        v1 = (_cpu_s([view.pid]), _cpu_s(page.pids()), _frames_built(page.url),
              page.draws()) if viewer else None
        world.wait(duration + 120)
    finally:
        for r in robots:
            try:
                r.wait(15)
            except subprocess.TimeoutExpired:
                r.kill()
        if page:
            page.close()
        if view:
            view.terminate()
            view.wait(20)
        if world.poll() is None:
            world.terminate()
            world.wait(30)
        steps = clock.steps()
        clock.close()
    window = [(t, s) for t, s in steps if t0 <= t <= t1]
    ts = np.array([t for t, _ in window])
    ticks = max(window[-1][1] - window[0][1], 1)
    summary = json.loads((out / "summary.json").read_text())
    res = {"interval_ms": 1e3 * np.diff(ts), "world_cpu_ms_per_tick": 1e3 * (cpu1 - cpu0) / ticks,
           "world_cpu_pct": 100 * (cpu1 - cpu0) / (t1 - t0), "late": summary["late_commands"],
           "stopped": summary["stopped_for_silence"], "left": len(summary["robots_left"]),
           "steps": summary["steps"], "out": out}
    if viewer:
        dt = t1 - t0
        res.update(view_cpu_pct=100 * (v1[0] - v0[0]) / dt, page_cpu_pct=100 * (v1[1] - v0[1]) / dt,
                   frames_per_s=(v1[2] - v0[2]) / dt, draws_per_s=(v1[3] - v0[3]) / dt,
                   page=page.kind)
    return res


def bench_tick(tmp: Path, n: int, humans: int, duration: float, repeat: int) -> Path:
    print(f"\n(tick) real time at 10 Hz: convex, {n} baseline robots, {humans} humans, "
          f"{duration:.0f} s, {repeat} round(s) without then with a viewer; {_load()}")
    print(f"  {'viewer':>6} {'tick p50':>9} {'p99':>7} {'max':>7} {'>150 ms':>7} "
          f"{'world CPU':>9} {'per tick':>9} {'late':>5} {'stopped':>7}")
    runs = {}
    for k, viewer in enumerate([False, True] * repeat):
        r = run_once(tmp / f"round{k // 2}", n, humans, duration, viewer)
        runs[viewer] = r
        iv = r["interval_ms"]
        print(f"  {'yes' if viewer else 'no':>6} {np.percentile(iv, 50):7.1f}ms "
              f"{np.percentile(iv, 99):5.1f}ms {iv.max():5.1f}ms {int((iv > 150).sum()):>7} "
              f"{r['world_cpu_pct']:8.1f}% {r['world_cpu_ms_per_tick']:7.2f}ms "
              f"{r['late']:>5} {r['stopped']:>7}")
        if viewer:
            print(f"         viewer {r['frames_per_s']:.1f} frames built/s, CPU "
                  f"{r['view_cpu_pct']:.0f} % of a core; page ({r['page']}) "
                  f"{r['draws_per_s']:.1f} draws/s, CPU {r['page_cpu_pct']:.0f} %; {_load()}")
    return runs[False]["out"]


def bench_mcap(tmp: Path, run_dirs: list[Path]) -> None:
    from hmpcc_launch.view.mcap_io import write_run_mcap

    print(f"\n(mcap) write_run_mcap of a run folder; {_load()}")
    out = tmp / "default"
    t = time.perf_counter()
    subprocess.run([sys.executable, LAUNCH, "run", "--inprocess", "--record-plans", "--quiet",
                    "--out", out], cwd=ROOT, check=True, capture_output=True)
    print(f"  default scenario in-process with plans: {time.perf_counter() - t:.1f} s (process)")
    for d in [out, *run_dirs]:
        summary = json.loads((d / "summary.json").read_text())
        t = time.perf_counter()
        path = write_run_mcap(d, tmp / f"{d.name}.mcap")
        dt = time.perf_counter() - t
        steps = summary["steps"] + 1
        print(f"  {d.name}: {summary['robots']} robots, {steps} steps, run wall "
              f"{summary['wall_s']:.1f} s -> mcap {dt:.2f} s ({1e3 * dt / steps:.1f} ms/step), "
              f"{path.stat().st_size / 1e6:.2f} MB")


def main(parts, robots: int, humans: int, duration: float, repeat: int, keep: str | None):
    tmp = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="hmpcc-bench-view-"))
    tmp.mkdir(parents=True, exist_ok=True)
    dirs = []
    if "tick" in parts:
        dirs.append(bench_tick(tmp, robots, humans, duration, repeat))
    if "mcap" in parts:
        bench_mcap(tmp, dirs)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--parts", nargs="+", default=["tick", "mcap"], choices=["tick", "mcap"])
    p.add_argument("--robots", type=int, default=50)
    p.add_argument("--humans", type=int, default=10)
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--repeat", type=int, default=1, help="rounds of (without, with) a viewer")
    p.add_argument("--keep", help="keep the runs in this folder")
    a = p.parse_args()
    main(a.parts, a.robots, a.humans, a.duration, a.repeat, a.keep)
