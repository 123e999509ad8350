"""The distributed runtime on loopback: Zenoh's share of a robot's round trip, lockstep wall time
against the in-process loop, the largest team that holds 10 Hz in real time, lockstep at scale.

Prints numbers, asserts nothing::

    .venv/bin/python benchmarks/bench_distributed.py [--parts a b c d] [--teams 10 20 30 40 50 60]
        [--humans 20] [--duration 20] [--env hall] [--lockstep-robots 100] [--keep DIR]

a. sense → cmd round trip beyond the controller's own time.  An outside client (this process)
   subscribes to ``hmpcc/<run>/robot/*/sense`` and ``…/cmd`` of a lockstep ``launch.py run`` and
   timestamps both; for each (robot, step): overhead = t(cmd) − t(sense) − cmd.stats.solve_ms.
   The world delivers a sense to the robot and to this client in parallel, and the cmd reaches
   this client through the world, so the overhead is the robot's whole round trip (delivery,
   decode, hand-over to the control loop, encode, publish) plus one forward by the world.
   Run with 1 robot (the transport alone) and with the scenario's team (robots share 2 cores).
b. lockstep wall time per step of ``launch.py run`` against ``run_inprocess`` of the same
   scenario (and whether their states.csv are the same bytes).
c. ``launch.py run hall --realtime --humans 20 --robots N`` for each N: the seconds to step 0,
   summary.json's ``late_commands`` as a share of ``robot_ticks`` (a robot-tick without a
   command of that tick), ``stopped_for_silence`` (robot-ticks stopped because the robot's
   command was missing or more than ``late_ticks`` old), robots that left, ``wall_s``, the
   world's own work per tick (``world.tick_ms_p50/p99``), and, sampled from /proc while the run
   lasts, the CPU time the robots and the world used per tick and the resident memory of a robot
   process.  A team holds 10 Hz when late <= 1 % of robot-ticks, none is stopped, none left and
   ``wall_s`` <= duration + 10 %.
d. a lockstep run of ``--lockstep-robots`` robots on the same map to its end: wall time per step.

Other processes on the machine change every number here; the load average is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = str(ROOT / "launch.py")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pcts(values, unit: str, scale: float = 1.0) -> str:
    import numpy as np

    v = np.asarray(values, float) * scale
    if v.size == 0:
        return "no samples"
    p50, p99 = np.percentile(v, [50, 99])
    return f"p50 {p50:7.3f} {unit}  p99 {p99:7.3f} {unit}  max {v.max():7.3f} {unit}  (n {v.size})"


def _launch(args, log: Path) -> subprocess.Popen:
    """`launch.py ARGS` with its output in `log` (a pipe nobody reads would block it)."""
    f = open(log, "w")  # handed to the child
    return subprocess.Popen(
        [sys.executable, LAUNCH, *map(str, args)], cwd=ROOT, stdout=f, stderr=subprocess.STDOUT
    )


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min) on {os.cpu_count()} CPUs"


class Monitor:
    """A client that timestamps every sense and cmd of a run (time.perf_counter [s])."""

    def __init__(self, endpoint: str, run_id: str):
        from hmpcc.contract import protocol as proto
        from hmpcc.transport.zenoh_io import open_session, session_config

        self.proto = proto
        self.lock = threading.Lock()
        self.samples: list[tuple[str, float, bytes]] = []  # (kind, arrival, payload)
        self.session = open_session(session_config("client", [endpoint], connect_timeout_ms=30000))
        k = proto.keys(run_id)
        self.subs = [
            self.session.declare_subscriber(f"{k.prefix}/robot/*/sense", self._on("sense")),
            self.session.declare_subscriber(k.cmd_any, self._on("cmd")),
        ]

    def _on(self, kind: str):
        def callback(sample) -> None:  # timestamp first, decode later (off the zenoh thread)
            t = time.perf_counter()
            payload = sample.payload.to_bytes()
            with self.lock:
                self.samples.append((kind, t, payload))

        return callback

    def pairs(self) -> list[tuple[int, float, float]]:
        """(step, round trip [ms], solve time [ms]) of every (robot, step) seen both ways."""
        with self.lock:
            samples = list(self.samples)
        sense, cmd = {}, {}
        for kind, t, payload in samples:
            if kind == "sense":
                v = self.proto.decode_sense(payload)
                sense.setdefault((v.robot, v.step), t)
            else:
                c = self.proto.decode_command(payload)
                cmd.setdefault((c.robot, c.step), (t, c.stats.solve_ms))
        return [(k[1], 1e3 * (cmd[k][0] - sense[k]), cmd[k][1]) for k in cmd if k in sense]

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()
        self.session.close()


def _scenario(name: str, robots: int | None, humans: int | None, duration: float, seed: int):
    from hmpcc.contract.scenario import load_scenario, resolve, with_overrides

    return resolve(
        with_overrides(
            load_scenario(name), seed=seed, robots=robots, humans=humans, duration=duration
        )
    )


def bench_round_trip(tmp: Path, robots_list, duration: float) -> None:
    from hmpcc.contract.scenario import dump_scenario

    print("\n(a) sense -> cmd round trip over Zenoh beyond the controller (lockstep, loopback)")
    for robots in robots_list:
        s = _scenario("crowd", robots, None, duration, seed=0)
        path = tmp / f"a{robots}.toml"
        dump_scenario(s, path)
        port, run_id = _free_port(), f"bench-a-{os.getpid()}-{s.robots.count}"
        ep = f"tcp/127.0.0.1:{port}"
        # the world alone first, then this client, then the robots: every step is seen
        p = _launch(
            [
                "run",
                path,
                "--world-only",
                "--run-id",
                run_id,
                "--listen",
                ep,
                "--out",
                tmp / f"a{robots}",
                "--quiet",
            ],
            tmp / f"a{robots}.log",
        )
        mon = Monitor(ep, run_id)
        adds = []
        try:
            time.sleep(0.5)  # let the world see this client's subscriptions
            adds = [
                _launch(
                    [
                        "add",
                        "--run-id",
                        run_id,
                        "--connect",
                        ep,
                        "--log",
                        tmp / f"a{robots}-robot{i}.log",
                    ],
                    tmp / f"a{robots}-add{i}.log",
                )
                for i in range(s.robots.count)
            ]
            p.wait(600)
        finally:
            mon.close()
            for q in [p, *adds]:
                if q.poll() is None:
                    q.kill()
        pairs = mon.pairs()
        rt = [r for _, r, _ in pairs]
        solve = [ms for _, _, ms in pairs]
        over = [r - ms for _, r, ms in pairs]
        warm = [r - ms for step, r, ms in pairs if step >= 2]
        print(
            f"  crowd, {s.robots.count} robot(s), {s.humans.count} humans, {s.steps} steps "
            f"(exit {p.returncode}):"
        )
        print(f"    round trip   {_pcts(rt, 'ms')}")
        print(f"    solve_ms     {_pcts(solve, 'ms')}")
        print(f"    overhead     {_pcts(over, 'ms')}   <- target p50 <= 1 ms")
        print(f"    from step 2  {_pcts(warm, 'ms')}   (steps 0-1 set up routes and buffers)")


def bench_lockstep_vs_inprocess(tmp: Path, duration: float) -> None:
    from hmpcc.contract.scenario import dump_scenario
    from hmpcc_launch.inprocess import run_inprocess

    print("\n(b) lockstep run vs in-process run of the same scenario (wall time per step)")
    s = _scenario("crowd", None, None, duration, seed=0)
    path = tmp / "b.toml"
    dump_scenario(s, path)
    t0 = time.perf_counter()
    inproc = run_inprocess(s, tmp / "b-inproc", progress=False)
    inproc_total = time.perf_counter() - t0
    port = _free_port()
    t0 = time.perf_counter()
    p = _launch(
        [
            "run",
            path,
            "--run-id",
            f"bench-b-{os.getpid()}",
            "--listen",
            f"tcp/127.0.0.1:{port}",
            "--out",
            tmp / "b-dist",
            "--quiet",
        ],
        tmp / "b.log",
    )
    code = p.wait(900)
    dist_total = time.perf_counter() - t0
    if code != 0:
        print(f"  distributed run failed (exit {code}): {(tmp / 'b.log').read_text()[-500:]}")
        return
    dist = json.loads((tmp / "b-dist" / "summary.json").read_text())
    same = (tmp / "b-inproc" / "states.csv").read_bytes() == (
        tmp / "b-dist" / "states.csv"
    ).read_bytes()
    n = s.steps
    print(
        f"  crowd, {s.robots.count} robots, {s.humans.count} humans, {n} steps; "
        f"states.csv identical: {same}"
    )
    print(
        f"    in-process   {1e3 * inproc['wall_s'] / n:7.2f} ms/step  "
        f"(loop {inproc['wall_s']:.2f} s, whole call {inproc_total:.2f} s)"
    )
    print(
        f"    distributed  {1e3 * dist['wall_s'] / n:7.2f} ms/step  "
        f"(loop {dist['wall_s']:.2f} s, whole launch.py run with process start "
        f"{dist_total:.2f} s)"
    )
    print(
        f"    ratio        {dist['wall_s'] / inproc['wall_s']:7.2f} x   "
        f"(controller step p50 in-process {inproc['solver']['step_ms_p50']:.2f} ms, "
        f"distributed {dist['solver']['step_ms_p50']:.2f} ms)"
    )


class ProcessSampler:
    """CPU time and resident memory of a run's processes, from /proc, sampled every second.

    The world and the robots are told apart by their command lines (``-m world`` / ``-m
    agents``) and picked by the run id they carry; a process's CPU is utime + stime.
    """

    def __init__(self, run_id: str):
        self.run_id = run_id.encode()
        self.cpu: dict[int, float] = {}  # pid -> last seen CPU [s]
        self.first: dict[int, float] = {}  # pid -> CPU [s] when first seen after `start`
        self.kind: dict[int, str] = {}
        self.rss: dict[int, int] = {}  # pid -> largest RSS [kB]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _scan(self) -> None:
        tick = os.sysconf("SC_CLK_TCK")
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
                if self.run_id not in cmd:
                    continue
                kind = "world" if b"-m\0world" in cmd else "robot" if b"-m\0agents" in cmd else None
                if kind is None:
                    continue
                stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
                status = Path(f"/proc/{pid}/status").read_text()
            except OSError:
                continue  # gone meanwhile
            pid_i = int(pid)
            cpu = (int(stat[11]) + int(stat[12])) / tick
            self.kind[pid_i] = kind
            self.first.setdefault(pid_i, cpu)
            self.cpu[pid_i] = cpu
            rss = int(status.split("VmRSS:")[1].split()[0]) if "VmRSS:" in status else 0
            self.rss[pid_i] = max(self.rss.get(pid_i, 0), rss)

    def _run(self) -> None:
        while not self._stop.wait(1.0):
            self._scan()

    def start(self) -> None:
        self.first.clear()
        self._scan()
        self.first = dict(self.cpu)
        if not self._thread.is_alive():
            self._thread.start()

    def stop(self) -> None:
        self._scan()
        self._stop.set()

    def cpu_s(self, kind: str) -> float:
        """CPU [s] the processes of `kind` used since `start` (up to their last sample)."""
        return sum(self.cpu[p] - self.first.get(p, self.cpu[p])
                   for p in self.cpu if self.kind[p] == kind)

    def rss_mb(self, kind: str) -> float:
        """Median of the largest resident memory [MB] of each process of `kind`."""
        import numpy as np

        values = [r / 1024 for p, r in self.rss.items() if self.kind[p] == kind]
        return float(np.median(values)) if values else 0.0


def _wait_for_step0(out: Path, proc: subprocess.Popen, timeout: float) -> bool:
    """Whether the world recorded its step 0 before exiting or `timeout` [s]."""
    from hmpcc_launch.distributed import step0_recorded

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if step0_recorded(out):
            return True
        time.sleep(0.1)
    return False


def bench_realtime_capacity(tmp: Path, teams, humans: int, duration: float, env: str) -> None:
    print(f"\n(c) real time at 10 Hz: `launch.py run {env} --realtime --robots N --humans "
          f"{humans} --duration {duration:g}`, one process per robot")
    print(f"  {'robots':>6} {'exit':>4} {'start s':>7} {'ticks':>5} {'late %':>7} {'stopped':>7} "
          f"{'left':>4} {'wall s':>6} {'tick p50/p99 ms':>15} {'robot CPU ms/tick':>17} "
          f"{'world CPU ms/tick':>17} {'robot RSS MB':>12}  holds 10 Hz")
    for i, n in enumerate(teams):
        port, out = _free_port(), tmp / f"c{i}-{n}"
        run_id, ep = f"bench-c-{os.getpid()}-{n}", f"tcp/127.0.0.1:{port}"
        sampler = ProcessSampler(run_id)
        t0 = time.perf_counter()
        p = _launch(["run", env, "--robots", n, "--humans", humans, "--duration", duration,
                     "--realtime", "--run-id", run_id, "--listen", ep, "--out", out, "--quiet",
                     "--start-timeout", 300], tmp / f"c{n}.log")
        started = _wait_for_step0(out, p, 400)
        start_s = time.perf_counter() - t0
        sampler.start()
        code = p.wait(duration * 3 + 600)
        sampler.stop()
        if code != 0 or not started or not (out / "summary.json").exists():
            tail = (tmp / f"c{n}.log").read_text().strip().splitlines()[-2:]
            print(f"  {n:>6} {code:>4}  failed after {time.perf_counter() - t0:.0f} s: "
                  f"{' | '.join(tail)}")
            continue
        d = json.loads((out / "summary.json").read_text())
        late, stopped, left = d["late_commands"], d["stopped_for_silence"], len(d["robots_left"])
        ticks, robot_ticks = d["steps"], max(d.get("robot_ticks", 0), 1)
        w = d.get("world", {})
        late_pct = 100 * late / robot_ticks
        robot_cpu = 1e3 * sampler.cpu_s("robot") / robot_ticks
        holds = late_pct <= 1.0 and stopped == 0 and left == 0 and d["wall_s"] <= 1.1 * duration
        print(f"  {n:>6} {code:>4} {start_s:>7.1f} {ticks:>5} {late_pct:>6.2f}% {stopped:>7} "
              f"{left:>4} {d['wall_s']:>6.1f} {w.get('tick_ms_p50', 0):>7.1f}/"
              f"{w.get('tick_ms_p99', 0):<7.1f} {robot_cpu:>17.2f} "
              f"{1e3 * sampler.cpu_s('world') / max(ticks, 1):>17.2f} "
              f"{sampler.rss_mb('robot'):>12.0f}  {'yes' if holds else 'no'}", flush=True)


def bench_lockstep_scale(tmp: Path, robots: int, humans: int, duration: float, env: str) -> None:
    print(f"\n(d) lockstep at scale: `launch.py run {env} --robots {robots} --humans {humans} "
          f"--duration {duration:g}`")
    port, out = _free_port(), tmp / f"d{robots}"
    t0 = time.perf_counter()
    p = _launch(["run", env, "--robots", robots, "--humans", humans, "--duration", duration,
                 "--run-id", f"bench-d-{os.getpid()}", "--listen", f"tcp/127.0.0.1:{port}",
                 "--out", out, "--quiet", "--start-timeout", 600], tmp / f"d{robots}.log")
    code = p.wait(7200)
    total = time.perf_counter() - t0
    if code != 0 or not (out / "summary.json").exists():
        print(f"  failed (exit {code}) after {total:.0f} s: "
              f"{(tmp / f'd{robots}.log').read_text()[-300:]}")
        return
    d = json.loads((out / "summary.json").read_text())
    print(f"  {d['robots']} robots, {d['steps']} steps to the end (complete {d['complete']}): "
          f"{1e3 * d['wall_s'] / max(d['steps'], 1):.0f} ms wall per step, "
          f"{d['wall_ms_per_robot_step']:.2f} ms per robot-step; whole launch {total:.0f} s; "
          f"left {len(d['robots_left'])}, missed commands {d['solver']['missed_commands']}")


def main(parts, teams, humans: int, duration: float, env: str, keep: str | None,
         lockstep_robots: int) -> None:
    from importlib.metadata import version

    print(f"eclipse-zenoh {version('eclipse-zenoh')}, osqp {version('osqp')}, python "
          f"{sys.version.split()[0]}; {_load()}")
    tmp = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="bench-distributed-"))
    tmp.mkdir(parents=True, exist_ok=True)
    if "a" in parts:
        bench_round_trip(tmp, [1, None], duration)
    if "b" in parts:
        bench_lockstep_vs_inprocess(tmp, duration)
    if "c" in parts:
        bench_realtime_capacity(tmp, teams, humans, duration, env)
    if "d" in parts:
        bench_lockstep_scale(tmp, lockstep_robots, humans, min(duration, 5.0), env)
    print(f"\n{_load()}; outputs in {tmp}")


if __name__ == "__main__":
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    sys.path.insert(0, str(ROOT))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", nargs="+", default=["a", "b", "c"],
                        choices=["a", "b", "c", "d"])
    parser.add_argument("--teams", type=int, nargs="+", default=[10, 20, 30, 40, 50, 60],
                        help="(c) team sizes to try")
    parser.add_argument("--humans", type=int, default=20, help="(c, d) humans")
    parser.add_argument("--duration", type=float, default=20.0,
                        help="[s] of every run ((d): at most 5 s)")
    parser.add_argument("--env", default="hall", help="(c, d) scenario")
    parser.add_argument("--lockstep-robots", type=int, default=100, help="(d) team size")
    parser.add_argument("--keep", help="write the runs here (default: a temporary folder)")
    a = parser.parse_args()
    main(a.parts, a.teams, a.humans, a.duration, a.env, a.keep, a.lockstep_robots)
