"""Zenoh on loopback, as the project uses it: latencies and liveliness loss detection.

Prints numbers, asserts nothing::

    .venv/bin/python benchmarks/bench_zenoh.py [--n 2000] [--default-lease]

1. codec: encode/decode time of a typical `sense` and `cmd` (hmpcc.contract.protocol)
2. ping-pong between two client processes through the listening peer (64-byte payloads)
3. one lockstep exchange: the world (peer) publishes an encoded SensedView, a robot process
   (client) decodes it, answers an encoded Command, the world decodes it
4. a get answered by a queryable on the world (the join/map pattern)
5. how long after a robot process dies (SIGKILL) or hangs (SIGSTOP) its liveliness token is
   dropped, with the project's 1 s lease (and zenoh's 10 s default with --default-lease)
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _sample_view_and_command():
    import numpy as np

    from hmpcc.contract.messages import Command, SensedView, SolverStats

    rng = np.random.default_rng(0)
    view = SensedView(
        robot=0,
        step=10,
        t=1.0,
        state=rng.normal(size=3),
        neighbor_ids=np.arange(1, 6),
        neighbors=rng.normal(size=(5, 2)),
        human_ids=np.arange(3),
        humans=rng.normal(size=(3, 2)),
        obstacle_ids=np.arange(4),
        obstacles=tuple(rng.normal(size=(4, 2)) for _ in range(4)),
        circles=np.array([[7.0, 7.0, 0.3]]),
    )
    cmd = Command(
        robot=0,
        step=10,
        u=rng.normal(size=2),
        plan=rng.normal(size=(10, 2)),
        prediction_ids=np.arange(3),
        prediction_means=rng.normal(size=(3, 10, 2)),
        prediction_covs=rng.normal(size=(3, 10, 2, 2)),
        stats=SolverStats(
            iterations=3, qp_iterations=40, solve_ms=3.0, timings={"cell": 0.3, "qp": 2.0}
        ),
    )
    return view, cmd


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pct(samples_s: list[float]) -> str:
    import numpy as np

    us = np.asarray(samples_s) * 1e6
    p50, p90, p99 = np.percentile(us, [50, 90, 99])
    return f"p50 {p50:7.0f} us   p90 {p90:7.0f} us   p99 {p99:7.0f} us   max {us.max():7.0f} us"


# -- child processes ---------------------------------------------------------------------------


def robot_child(endpoint: str, role: str, lease_ms: int | None) -> None:
    """echo: answer every ping; robot: answer every sense with a Command; token: hold a token."""
    from hmpcc.contract import protocol as p
    from hmpcc.contract.messages import Command
    from hmpcc.transport.zenoh_io import open_session, session_config

    k = p.keys("bench")
    _, cmd = _sample_view_and_command()
    with open_session(session_config("client", connect=[endpoint], lease_ms=lease_ms)) as s:
        if role == "token":
            with s.liveliness().declare_token(k.alive_robot(0)):
                print("ready", flush=True)
                time.sleep(120)
            return
        key_in = "bench/ping" if role == "echo" else k.sense(0)
        key_out = "bench/pong" if role == "echo" else k.cmd(0)
        sub = s.declare_subscriber(key_in)
        pub = s.declare_publisher(key_out)
        with s.liveliness().declare_token(k.alive_robot(0)):
            print("ready", flush=True)
            for sample in sub:
                payload = sample.payload.to_bytes()
                if payload == b"stop":
                    break
                if role == "echo":
                    pub.put(payload)
                else:
                    view = p.decode_sense(payload)
                    reply = Command(
                        **{f: getattr(cmd, f) for f in cmd.__dataclass_fields__}
                        | {"step": view.step}
                    )
                    pub.put(p.encode_command(reply))


def _spawn(endpoint: str, role: str, lease_ms: int | None = 1000) -> subprocess.Popen:
    lease = "none" if lease_ms is None else str(lease_ms)
    child = subprocess.Popen(
        [sys.executable, __file__, "--child", endpoint, role, lease],
        stdout=subprocess.PIPE,
        text=True,
    )
    if child.stdout.readline().strip() != "ready":
        raise RuntimeError(f"child {role} did not start")
    return child


# -- measurements ------------------------------------------------------------------------------


def bench_codec(n: int) -> None:
    from hmpcc.contract import protocol as p

    view, cmd = _sample_view_and_command()
    for name, msg, dec in (("sense", view, p.decode_sense), ("cmd", cmd, p.decode_command)):
        blob = p.encode(msg)
        t0 = time.perf_counter()
        for _ in range(n):
            p.encode(msg)
        t1 = time.perf_counter()
        for _ in range(n):
            dec(blob)
        t2 = time.perf_counter()
        print(
            f"codec {name:5s}: {len(blob):5d} bytes   encode {(t1 - t0) / n * 1e6:6.1f} us   "
            f"decode+validate {(t2 - t1) / n * 1e6:6.1f} us"
        )


def bench_round_trips(n: int) -> None:
    import zenoh

    from hmpcc.contract import protocol as p
    from hmpcc.contract.messages import SensedView
    from hmpcc.transport.zenoh_io import get_one, open_session, session_config, wait_alive

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    k = p.keys("bench")
    view, _ = _sample_view_and_command()
    with (
        open_session(session_config("peer", listen=[endpoint])) as world,
        open_session(session_config("client", connect=[endpoint])) as tool,
    ):
        for role, key_out, key_in, payload in (
            ("echo", "bench/ping", "bench/pong", bytes(64)),
            ("robot", k.sense(0), k.cmd(0), None),
        ):
            child = _spawn(endpoint, role)
            sender = tool if role == "echo" else world
            sub = sender.declare_subscriber(key_in, zenoh.handlers.FifoChannel(16))
            pub = sender.declare_publisher(
                key_out, congestion_control=zenoh.CongestionControl.BLOCK
            )
            wait_alive(sender, k.alive_robot(0), 10.0)
            while sub.try_recv() is None:  # until the child's subscription has arrived
                pub.put(payload if payload is not None else p.encode_sense(view))
                time.sleep(0.01)
            time.sleep(0.1)
            while sub.try_recv() is not None:
                pass
            rtts = []
            for i in range(n):
                t0 = time.perf_counter()
                if payload is None:
                    step_view = SensedView(
                        **{f: getattr(view, f) for f in view.__dataclass_fields__} | {"step": i}
                    )
                    pub.put(p.encode_sense(step_view))
                    answer = p.decode_command(sub.recv().payload.to_bytes())
                    if answer.step != i:
                        raise RuntimeError(f"answer to step {answer.step}, expected {i}")
                else:
                    pub.put(payload)
                    sub.recv()
                rtts.append(time.perf_counter() - t0)
            what = (
                "ping-pong client->peer->client (64 B)"
                if role == "echo"
                else "lockstep sense->cmd world<->robot (with codec)"
            )
            print(f"{what:48s} n={n}: {_pct(rtts)}")
            pub.put(b"stop")
            child.wait(10)
            sub.undeclare()
            pub.undeclare()
        with world.declare_queryable(k.join, lambda q: q.reply(k.join, b"x" * 512)):
            lat = []
            for _ in range(min(n, 1000)):
                t0 = time.perf_counter()
                if get_one(tool, k.join, b"req", timeout=2.0) is None:
                    raise RuntimeError("the queryable did not answer")
                lat.append(time.perf_counter() - t0)
            print(
                f"{'get_one client->world queryable (512 B reply)':48s} n={len(lat)}: {_pct(lat)}"
            )


def bench_liveliness_loss(lease_ms: int | None) -> None:
    import zenoh

    from hmpcc.contract import protocol as p
    from hmpcc.transport.zenoh_io import open_session, session_config

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    k = p.keys("bench")
    with open_session(session_config("peer", listen=[endpoint])) as world:
        events = world.liveliness().declare_subscriber(
            k.alive_robot_any, zenoh.handlers.FifoChannel(16), history=True
        )
        for how, sig in (("SIGKILL", signal.SIGKILL), ("SIGSTOP", signal.SIGSTOP)):
            child = _spawn(endpoint, "token", lease_ms)
            if events.recv().kind != zenoh.SampleKind.PUT:
                raise RuntimeError("expected the token to appear")
            time.sleep(0.5)
            t0 = time.perf_counter()
            os.kill(child.pid, sig)
            sample = events.recv()
            dt = time.perf_counter() - t0
            child.kill()
            child.wait()
            lease = "zenoh default 10000" if lease_ms is None else str(lease_ms)
            print(f"token dropped {dt * 1e3:7.1f} ms after {how} (lease {lease} ms, {sample.kind})")


def main(n: int, default_lease: bool) -> None:
    from importlib.metadata import version

    print(
        f"eclipse-zenoh {version('eclipse-zenoh')}, msgpack {version('msgpack')}, "
        f"numpy {version('numpy')}, {os.cpu_count()} CPUs"
    )
    bench_codec(max(n, 2000))
    bench_round_trips(n)
    bench_liveliness_loss(1000)
    if default_lease:
        bench_liveliness_loss(None)


if __name__ == "__main__":
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    sys.path.insert(0, str(ROOT))
    if len(sys.argv) == 5 and sys.argv[1] == "--child":
        robot_child(sys.argv[2], sys.argv[3], None if sys.argv[4] == "none" else int(sys.argv[4]))
        sys.exit(0)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=2000, help="round trips per measurement")
    parser.add_argument(
        "--default-lease",
        action="store_true",
        help="also time zenoh's default 10 s lease (takes ~10 s)",
    )
    args = parser.parse_args()
    main(args.n, args.default_lease)
