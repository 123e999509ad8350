"""Helpers for tests that start real processes with real Zenoh sessions on loopback."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = str(ROOT / "launch.py")


def crowd(duration, robots=2, humans=1, seed=3):
    """A small resolved set-C scenario for runs that start processes."""
    from hmpcc.contract.scenario import load_scenario, resolve, with_overrides

    return resolve(with_overrides(load_scenario("crowd"), seed=seed, duration=duration,
                                  robots=robots, humans=humans))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def launch(*args, timeout=300, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, LAUNCH, *map(str, args)], capture_output=True,
                          text=True, cwd=ROOT, timeout=timeout, **kw)


class Background:
    """A launch.py process whose output goes to files (a pipe nobody reads would fill up and
    block the world and robots that inherit it)."""

    def __init__(self, args, **kw):
        self._out = tempfile.TemporaryFile()
        self._err = tempfile.TemporaryFile()
        self.proc = subprocess.Popen([sys.executable, LAUNCH, *map(str, args)], cwd=ROOT,
                                     stdout=self._out, stderr=self._err, **kw)

    @property
    def returncode(self):
        return self.proc.returncode

    def poll(self):
        return self.proc.poll()

    def stderr_so_far(self) -> str:
        """What the process wrote to stderr until now (pread: the child's offset, which it
        shares, stays where it is)."""
        fd = self._err.fileno()
        return os.pread(fd, os.fstat(fd).st_size, 0).decode(errors="replace")

    def stop(self, timeout: float = 60.0) -> None:
        """SIGTERM, then SIGKILL if it has not ended within ``timeout`` [s] (a loaded machine
        can take a router past 30 s to close its links); for cleanups that check nothing."""
        self.proc.terminate()
        try:
            self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def communicate(self, timeout=None) -> tuple[str, str]:
        self.proc.wait(timeout)
        out = []
        for f in (self._out, self._err):
            f.seek(0)
            out.append(f.read().decode(errors="replace"))
        return out[0], out[1]


def launch_bg(*args, **kw) -> Background:
    return Background(args, **kw)


def pids_of(pattern: str) -> list[int]:
    """Pids of processes whose command line contains `pattern` (not this one)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if pattern in cmd:
            out.append(int(d.name))
    return out


def robot_pids(run_id: str) -> list[int]:
    return pids_of(f"-m agents --run-id {run_id} ")


def world_pids(run_id: str) -> list[int]:
    return pids_of(f"--run-id {run_id} --start-timeout")  # the world's command line


def wait_until(predicate, timeout: float, every: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(every)
    return predicate()


def listening(port: int) -> bool:
    """Whether something accepts TCP connections on 127.0.0.1:port now."""
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.5):
            return True
    except OSError:
        return False


def kill_all(pids, sig=signal.SIGKILL) -> None:
    for p in pids:
        try:
            os.kill(p, sig)
        except ProcessLookupError:
            pass


def tcp_sockets(pid: int) -> list[dict]:
    """The TCP sockets a process holds: state, local and remote (host, port)."""
    inodes = set()
    try:
        for fd in (Path("/proc") / str(pid) / "fd").iterdir():
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(target[8:-1])
    except OSError:
        return []
    out = []
    for table in ("tcp", "tcp6"):
        try:
            lines = (Path("/proc") / str(pid) / "net" / table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if f[9] in inodes:
                out.append({"state": f[3], "local": _addr(f[1]), "remote": _addr(f[2])})
    return out


def _addr(hexaddr: str) -> tuple[str, int]:
    host, port = hexaddr.split(":")
    return host, int(port, 16)


TCP_LISTEN = "0A"
TCP_ESTABLISHED = "01"


def wait_for_step(port: int, run_id: str, step: int, timeout: float) -> bool:
    """Watch the run's world/metrics (a real client session) until it reaches `step`."""
    import threading

    from hmpcc.contract import protocol as proto
    from hmpcc.transport.zenoh_io import open_session, session_config

    reached = threading.Event()

    def on_metrics(sample):
        try:
            if proto.decode_metrics(sample.payload.to_bytes()).step >= step:
                reached.set()
        except proto.ProtocolError:
            pass

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            conf = session_config("client", [endpoint(port)])
            with open_session(conf) as session:
                sub = session.declare_subscriber(proto.keys(run_id).metrics, on_metrics)
                ok = reached.wait(max(0.0, deadline - time.monotonic()))
                sub.undeclare()
                return ok
        except ConnectionError:
            time.sleep(0.2)  # the world is not listening yet
    return False
