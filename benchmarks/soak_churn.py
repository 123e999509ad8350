"""Churn soak: a live real-time run where robots are added and killed every second for minutes.

One `launch.py run --realtime --duration 0` (unbounded) world; each second one `launch.py add`
or `launch.py kill ID` (every third kill `--hard`: the robot kills itself, as a crash), keeping
the team between --min-robots and --max-robots; every few seconds `list`, `echo` and `hz`.
Printed: the world's resident memory (RSS) over the soak and its growth, every tool's answer
time (p50, p95, max), the errors, and the orphans — any process of the run still alive 5 s
after SIGTERM to the launcher (robots brought by `add` must stop by themselves when the world
ends).  Exit code 1 on any error or orphan.

    python benchmarks/soak_churn.py                # 10 minutes
    python benchmarks/soak_churn.py --minutes 2    # what the lead's machine can spare
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.distributed_util import (  # noqa: E402
    LAUNCH,
    endpoint,
    free_port,
    listening,
    pids_of,
    wait_until,
)


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


class Soak:
    def __init__(self, run_id: str, port: int, folder: Path):
        self.run_id, self.port, self.folder = run_id, port, folder
        self.times: dict[str, list[float]] = defaultdict(list)
        self.errors: list[str] = []
        self.robots: list[int] = []  # the ids we believe alive
        self.kills = 0

    def tool(self, name: str, *args, timeout: float = 60.0) -> subprocess.CompletedProcess | None:
        """Run `launch.py ARGS` against the run; time it; note a failure as an error."""
        argv = [sys.executable, LAUNCH, *args, "--run-id", self.run_id, "--connect",
                endpoint(self.port)]
        t0 = time.perf_counter()
        try:
            r = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, cwd=ROOT)
        except subprocess.TimeoutExpired:
            self.errors.append(f"{name}: no answer within {timeout:.0f} s")
            return None
        self.times[name].append(time.perf_counter() - t0)
        if r.returncode != 0:
            self.errors.append(f"{name} {' '.join(args)}: exit {r.returncode}: "
                               f"{r.stderr.strip()[-300:]}")
            return None
        return r

    def add(self) -> None:
        r = self.tool("add", "add", "--log", str(self.folder / "robots.log"))
        if r is not None:  # "joined robot <id> pid <pid> log <file>"
            self.robots.append(int(r.stdout.split()[2]))

    def kill(self) -> None:
        rid = self.robots.pop(random.randrange(len(self.robots)))
        self.kills += 1
        hard = self.kills % 3 == 0
        self.tool("kill --hard" if hard else "kill", "kill", str(rid), *(["--hard"] if hard
                                                                         else []))

    def resync(self) -> None:
        """The team as `list` sees it (a robot may have left on its own)."""
        r = self.tool("list", "list")
        if r is not None:
            self.robots = [int(line.split()[1]) for line in r.stdout.splitlines()
                           if line.startswith("robot")]


def _world_pid(run_id: str) -> int | None:
    pids = pids_of(f"--run-id {run_id} --start-timeout")
    return pids[0] if pids else None


def _percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * (len(s) - 1) + 0.5))]


def _report(soak: Soak, rss: list[tuple[float, float]], orphans: list[int], summary: dict,
            minutes: float) -> None:
    print(f"\nchurn soak: {minutes:g} min, run {soak.run_id!r}")
    if rss:
        first, last, peak = rss[0][1], rss[-1][1], max(r for _, r in rss)
        span = (rss[-1][0] - rss[0][0]) / 60.0
        print(f"world RSS: {first:.1f} MB at start, {last:.1f} MB at the end, peak {peak:.1f} MB; "
              f"growth {last - first:+.1f} MB over {span:.1f} min "
              f"({(last - first) / max(span, 1e-9):+.2f} MB/min)")
        every = max(1, len(rss) // 12)
        print("world RSS over the soak [min: MB]: " + ", ".join(
            f"{(t - rss[0][0]) / 60.0:.1f}: {m:.0f}" for t, m in rss[::every]))
    print(f"{'tool':<12} {'calls':>5} {'p50 s':>7} {'p95 s':>7} {'max s':>7}")
    for name in sorted(soak.times):
        t = soak.times[name]
        print(f"{name:<12} {len(t):5d} {_percentile(t, 0.5):7.2f} {_percentile(t, 0.95):7.2f} "
              f"{max(t):7.2f}")
    print(f"errors: {len(soak.errors)}")
    for e in soak.errors[:20]:
        print(f"  {e}")
    print(f"orphans 5 s after SIGTERM to the launcher: {len(orphans)} {orphans or ''}")
    if summary:
        left = summary.get("robots_left", [])
        print(f"world summary: steps {summary.get('steps')}, complete {summary.get('complete')}, "
              f"robots that left {len(left)}, late commands {summary.get('late_commands')}, "
              f"dropped messages {json.dumps(summary.get('dropped_messages'))}")


def main(minutes: float, min_robots: int, max_robots: int, scenario: str) -> int:
    run_id, port = f"soak{os.getpid()}", free_port()
    folder = Path(tempfile.mkdtemp(prefix="hmpcc-soak-"))
    out = folder / "run"
    launcher = subprocess.Popen(
        [sys.executable, LAUNCH, "run", scenario, "--realtime", "--duration", "0", "--robots",
         str(min_robots), "--run-id", run_id, "--listen", endpoint(port), "--out", str(out),
         "--quiet"], cwd=ROOT, stdout=open(folder / "launcher.out", "w"),
        stderr=open(folder / "launcher.err", "w"))
    soak = Soak(run_id, port, folder)
    rss: list[tuple[float, float]] = []
    if not wait_until(lambda: listening(port) and _world_pid(run_id) is not None, 60):
        print("the world never listened", file=sys.stderr)
        return 1
    world = _world_pid(run_id)
    time.sleep(5.0)  # step 0 and the first ticks
    soak.resync()
    t_end = time.monotonic() + 60.0 * minutes
    tick = 0
    try:
        while time.monotonic() < t_end and launcher.poll() is None:
            t0 = time.monotonic()
            if tick % 10 == 0:
                m = _rss_mb(world)
                if m is not None:
                    rss.append((t0, m))
            if len(soak.robots) <= min_robots or (len(soak.robots) < max_robots
                                                  and random.random() < 0.5):
                soak.add()
            else:
                soak.kill()
            if tick % 5 == 4:
                soak.resync()
            if tick % 10 == 7:
                soak.tool("echo", "echo", f"hmpcc/{run_id}/world/metrics", "--count", "1",
                          "--timeout", "10")
            if tick % 15 == 11:
                soak.tool("hz", "hz", f"hmpcc/{run_id}/world/state", "--window", "1",
                          "--windows", "1")
            tick += 1
            time.sleep(max(0.0, 1.0 - (time.monotonic() - t0)))
        m = _rss_mb(world)
        if m is not None:
            rss.append((time.monotonic(), m))
    finally:
        if launcher.poll() is None:
            launcher.send_signal(signal.SIGTERM)
        try:
            launcher.wait(60)
        except subprocess.TimeoutExpired:
            soak.errors.append("the launcher did not end within 60 s of SIGTERM")
        time.sleep(5.0)
        orphans = [p for p in pids_of(f"--run-id {run_id} ") if _alive(p)]
        for p in orphans:
            os.kill(p, signal.SIGKILL)
    if launcher.returncode != 0:
        soak.errors.append(f"launch.py run ended with code {launcher.returncode}: "
                           f"{(folder / 'launcher.err').read_text()[-300:]}")
    summary = {}
    if (out / "summary.json").exists():
        summary = json.loads((out / "summary.json").read_text())
    _report(soak, rss, orphans, summary, minutes)
    print(f"files in {folder}")
    return 1 if soak.errors or orphans else 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--min-robots", type=int, default=2)
    p.add_argument("--max-robots", type=int, default=5)
    p.add_argument("--scenario", default="crowd")
    a = p.parse_args()
    sys.exit(main(a.minutes, a.min_robots, a.max_robots, a.scenario))
