"""The distributed runtime on loopback: Zenoh's share of a robot's round trip, lockstep wall time
against the in-process loop, and the largest team that holds 10 Hz in real time.

Prints numbers, asserts nothing::

    .venv/bin/python benchmarks/bench_distributed.py [--parts a b c] [--teams 5 10 15 20 25 30]
        [--humans 10] [--duration 10] [--env convex] [--patient-robots] [--keep DIR]

a. sense → cmd round trip beyond the controller's own time.  An outside client (this process)
   subscribes to ``hmpcc/<run>/robot/*/sense`` and ``…/cmd`` of a lockstep ``launch.py run`` and
   timestamps both; for each (robot, step): overhead = t(cmd) − t(sense) − cmd.stats.solve_ms.
   The world delivers a sense to the robot and to this client in parallel, and the cmd reaches
   this client through the world, so the overhead is the robot's whole round trip (delivery,
   decode, hand-over to the control loop, encode, publish) plus one forward by the world.
   Run with 1 robot (the transport alone) and with the scenario's team (robots share 2 cores).
b. lockstep wall time per step of ``launch.py run`` against ``run_inprocess`` of the same
   scenario (and whether their states.csv are the same bytes).
c. ``launch.py run convex --realtime --humans 10 --robots N`` for each N: summary.json's
   ``late_commands`` (a robot's command older than the tick it applies to) and
   ``stopped_for_silence`` (ticks a robot was stopped because its command was more than
   ``late_ticks`` old); a team holds 10 Hz when both are 0 and no robot left.  With
   ``--patient-robots`` the world starts alone and the bench starts robots that wait for step 0
   however long the team takes to join: stock real-time robots give up 1 s after joining when
   step 0 has not come (agents/node.py), which loses robots, or the whole start, from ~20 robots
   up on 2 cores.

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


# A robot process whose real-time silence check never fires (`agents.node.SILENT_TICKS`): with
# --patient-robots, robots that joined early do not give up while the rest of the team joins
# (agents/node.py starts its silence clock at join, before step 0 can come).
_PATIENT_ROBOT = (
    "import runpy, sys; import agents.node as n; n.SILENT_TICKS = 10**9; "
    "sys.argv = ['agents', *sys.argv[1:]]; "
    "runpy.run_module('agents', run_name='__main__', alter_sys=True)"
)


def _patient_robots(n: int, run_id: str, endpoint: str, log: Path) -> list[subprocess.Popen]:
    from hmpcc_launch.distributed import child_env

    f = open(log, "w")  # handed to the children
    return [
        subprocess.Popen(
            [sys.executable, "-c", _PATIENT_ROBOT, "--run-id", run_id, "--connect", endpoint],
            cwd=ROOT,
            env=child_env(),
            stdin=subprocess.DEVNULL,
            stdout=f,
            stderr=subprocess.STDOUT,
        )
        for _ in range(n)
    ]


def bench_realtime_capacity(
    tmp: Path, teams, humans: int, duration: float, env: str, patient: bool
) -> None:
    how = "world-only + patient robots" if patient else "launch.py run --realtime"
    print(
        f"\n(c) real time at 10 Hz: {env}, {humans} humans, {duration:.0f} s per team size ({how})"
    )
    print(
        f"  {'robots':>6} {'exit':>4} {'ticks':>5} {'late':>6} {'late %':>7} {'stopped':>7} "
        f"{'left':>4} {'wall s':>6} {'step p50 ms':>11} {'step p99 ms':>11}  holds 10 Hz"
    )
    for n in teams:
        port, out = _free_port(), tmp / f"c{n}"
        t0 = time.perf_counter()
        run_id, ep = f"bench-c-{os.getpid()}-{n}", f"tcp/127.0.0.1:{port}"
        p = _launch(
            [
                "run",
                env,
                "--robots",
                n,
                "--humans",
                humans,
                "--duration",
                duration,
                "--realtime",
                "--run-id",
                run_id,
                "--listen",
                ep,
                "--out",
                out,
                "--quiet",
                "--start-timeout",
                300,
                *(["--world-only"] if patient else []),
            ],
            tmp / f"c{n}.log",
        )
        robots = _patient_robots(n, run_id, ep, tmp / f"c{n}-robots.log") if patient else []
        try:
            code = p.wait(duration + 900)
        finally:
            for r in robots:
                try:
                    r.wait(10)
                except subprocess.TimeoutExpired:
                    r.kill()
        total = time.perf_counter() - t0
        if code != 0 or not (out / "summary.json").exists():
            tail = (tmp / f"c{n}.log").read_text().strip().splitlines()[-2:]
            print(f"  {n:>6} {code:>4}  failed after {total:.0f} s: {' | '.join(tail)}")
            continue
        d = json.loads((out / "summary.json").read_text())
        late, stopped, left = d["late_commands"], d["stopped_for_silence"], len(d["robots_left"])
        ticks = d["steps"]
        holds = late == 0 and stopped == 0 and left == 0
        print(
            f"  {n:>6} {code:>4} {ticks:>5} {late:>6} {100 * late / (n * ticks):>6.2f}% "
            f"{stopped:>7} {left:>4} {d['wall_s']:>6.1f} {d['solver']['step_ms_p50']:>11.2f} "
            f"{d['solver']['step_ms_p99']:>11.2f}  {'yes' if holds else 'no'}"
        )


def main(
    parts, teams, humans: int, duration: float, env: str, keep: str | None, patient: bool
) -> None:
    from importlib.metadata import version

    print(
        f"eclipse-zenoh {version('eclipse-zenoh')}, osqp {version('osqp')}, python "
        f"{sys.version.split()[0]}; {_load()}"
    )
    tmp = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="bench-distributed-"))
    tmp.mkdir(parents=True, exist_ok=True)
    if "a" in parts:
        bench_round_trip(tmp, [1, None], duration)
    if "b" in parts:
        bench_lockstep_vs_inprocess(tmp, duration)
    if "c" in parts:
        bench_realtime_capacity(tmp, teams, humans, duration, env, patient)
    print(f"\n{_load()}; outputs in {tmp}")


if __name__ == "__main__":
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    sys.path.insert(0, str(ROOT))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", nargs="+", default=["a", "b", "c"], choices=["a", "b", "c"])
    parser.add_argument(
        "--teams",
        type=int,
        nargs="+",
        default=[5, 10, 15, 20, 25, 30],
        help="(c) team sizes to try",
    )
    parser.add_argument("--humans", type=int, default=10, help="(c) humans")
    parser.add_argument("--duration", type=float, default=10.0, help="[s] of every run")
    parser.add_argument("--env", default="convex", help="(c) scenario (convex or crowd)")
    parser.add_argument("--keep", help="write the runs here (default: a temporary folder)")
    parser.add_argument(
        "--patient-robots",
        action="store_true",
        help="(c) start the world alone and robots that wait for step 0 however "
        "long the team takes to join (see _PATIENT_ROBOT)",
    )
    a = parser.parse_args()
    main(a.parts, a.teams, a.humans, a.duration, a.env, a.keep, a.patient_robots)
