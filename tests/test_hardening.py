"""Nothing one client sends can stall, hijack or escape (issue 26, docs/design.md §2, §8).

Each test plays one attack from outside the project's code: a bare Zenoh client that writes its
msgpack by hand (``import zenoh, msgpack``), a crafted run folder, a tiny tmpfs, a hostile
scenario name, and shows that it now holds: the message is dropped and counted, the run equals
the in-process run byte for byte, the view answers at once and refuses what it must, the disk
error is one line with whole CSV rows left.
"""

from __future__ import annotations

import contextlib
import http.client
import json
import logging
import os
import shutil
import subprocess
import threading
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from hmpcc.contract import protocol as proto
from hmpcc.contract.scenario import dump_scenario, with_overrides
from hmpcc_launch.inprocess import run_inprocess

from .distributed_util import (
    LAUNCH,
    crowd,
    endpoint,
    free_port,
    kill_all,
    launch,
    launch_bg,
    listening,
    pids_of,
    wait_until,
)


def run_pids(run_id: str) -> list[int]:
    return pids_of(f"--run-id {run_id} ")


def bare_client(connect: str, **settings) -> zenoh.Session:
    """A Zenoh client as anyone would open it: no project code, scouting off."""
    conf = zenoh.Config()
    for key, value in {"mode": "client", "connect/endpoints": [connect],
                       "scouting/multicast/enabled": False, "connect/timeout_ms": 20000,
                       **settings}.items():
        conf.insert_json5(key, json.dumps(value))
    return zenoh.open(conf)


def packed(m: dict) -> bytes:
    return msgpack.packb(m, use_bin_type=True)


def array(values, dtype="<f8") -> dict:
    a = np.asarray(values, dtype=dtype)
    return {"dtype": dtype, "shape": list(a.shape), "data": a.tobytes()}


def command_map(robot: int, step: int, u, **extra) -> dict:
    """A command written by hand, as the wire format says (v 2)."""
    return {"v": 2, "type": "cmd", "robot": robot, "step": step, "u": array(u),
            "plan": array(np.zeros((0, 2))), "prediction_ids": array([], "<i8"),
            "prediction_means": array(np.zeros((0, 0, 2))),
            "prediction_covs": array(np.zeros((0, 0, 2, 2))),
            "stats": {"status": "solved", "iterations": 0, "qp_iterations": 0, "solve_ms": 0.0,
                      "slack": 0.0, "fallback": False, "timings": {}}, **extra}


# -- 1. limits before decoding ------------------------------------------------------------------


def test_a_wide_or_large_payload_is_refused_before_it_is_decoded(caplog):
    """10**6 keys in stats.timings (17 MB), a map header that claims 2**31 entries in 10
    bytes, a 1 MB command: each is dropped with its reason, from its length or its header."""
    wide = command_map(0, 0, [0.0, 0.0])
    wide["stats"]["timings"] = {f"k{i}": 1.0 for i in range(10**6)}
    with pytest.raises(proto.ProtocolError, match="payload too large"):
        proto.decode_command(packed(wide))
    wide["stats"]["timings"] = {f"k{i}": 1.0 for i in range(1000)}  # small, still too wide
    with pytest.raises(proto.ProtocolError, match="timings: too long"):
        proto.decode_command(packed(wide))
    claim = b"\x8a\xa1v\x02\xa4type\xa3cmd" + b"\xdf\x80\x00\x00\x00"  # a map32 of 2**31
    with pytest.raises(proto.ProtocolError, match="not msgpack"):
        proto.decode_command(claim + b"\x00" * 10)
    big = command_map(0, 0, [0.0, 0.0], plan=array(np.zeros((60_000, 2))))  # ~1 MB
    assert proto.command_limit(10, 1) < len(packed(big)) < proto.MAX_BYTES["cmd"]
    with pytest.raises(proto.ProtocolError, match="payload too large"):
        proto.decode_command(packed(big), proto.command_limit(10, 1))
    assert proto.decode_command(packed(command_map(0, 0, [0.0, 0.0]))).robot == 0


def test_every_session_caps_a_zenoh_message():
    from hmpcc.transport.zenoh_io import ZENOH_MAX_MESSAGE, session_config

    for mode, kw in (("client", {}), ("peer", {"listen": ["tcp/127.0.0.1:1"]})):
        conf = session_config(mode, **kw)
        assert json.loads(conf.get_json("transport/link/rx/max_message_size")) \
            == ZENOH_MAX_MESSAGE
    assert ZENOH_MAX_MESSAGE >= max(proto.MAX_BYTES.values())


# -- 10. logs and echo --------------------------------------------------------------------------


ESC = "\x1b[2J\x1b[31mPWNED\u202e"


def test_a_senders_control_characters_reach_neither_the_log_nor_echo(caplog):
    from hmpcc_launch.tools import _line

    drops = proto.DropCounter(logging.getLogger("hmpcc.test"))
    payload = packed({**command_map(0, 0, [0.0, 0.0]), ESC: 1})  # an unknown field
    with caplog.at_level(logging.WARNING):
        assert drops.decoded(proto.decode_command, payload, f"hmpcc/x/robot/0/cmd{ESC}") is None
    logged = caplog.text
    assert "unknown field" in logged and "PWNED" in logged
    assert "\x1b" not in logged and "\u202e" not in logged and "\\x1b[2J" in logged
    timings = command_map(0, 0, [0.0, 0.0])
    timings["stats"]["timings"] = {ESC: 1.0}
    for key, data in ((f"hmpcc/x/robot/0/cmd{ESC}", payload), ("hmpcc/x/robot/0/cmd", payload),
                      ("hmpcc/x/robot/0/cmd", packed(timings))):
        line = _line(key, data, full=True)
        assert "\x1b" not in line and "\u202e" not in line and "PWNED" in line, line


# -- 7. paths -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["x/../20250101-000000-crowd", "../../../../tmp/hmpcc-escape",
                                  "..", "a\\b", "\x1b[2Jx", "/abs"])
def test_a_scenario_name_never_leaves_runs(name):
    from hmpcc_launch.cli import _default_out

    out = _default_out(with_overrides(crowd(0.2), settings=[("name", name)]))
    assert out.parent == Path("runs") and ".." not in out.parts and len(out.parts) == 2
    assert "/" not in out.name and "\\" not in out.name and "\x1b" not in out.name


def test_run_with_a_climbing_name_writes_inside_runs_only(tmp_path):
    work = tmp_path / "work"
    work.mkdir()
    r = subprocess.run([os.sys.executable, LAUNCH, "run", "crowd", "--inprocess", "--quiet",
                        "--duration", "0.2", "--robots", "1", "--humans", "0",
                        "--set", "name=x/../../../victim"], cwd=work, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    made = [p for p in tmp_path.rglob("states.csv")]
    assert len(made) == 1 and made[0].parent.parent == work / "runs", made


# -- 5, 6. the view -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    run_inprocess(crowd(0.5, robots=2, humans=1), d, progress=False)
    return d


def crafted(run_folder, tmp_path, **edits) -> Path:
    """A copy of a real run folder with files replaced (name -> bytes, or a Path to link)."""
    d = tmp_path / "crafted"
    shutil.copytree(run_folder, d)
    for name, content in edits.items():
        name = name.replace("_", ".", 1) if name.count("_") == 1 else name
        (d / name).unlink()
        if isinstance(content, Path):
            (d / name).symlink_to(content)
        else:
            (d / name).write_bytes(content)
    return d


XSS = "<img src=x onerror=\"document.title='pwned'\">"


@contextlib.contextmanager
def served(folder):
    from hmpcc_launch.view.replay import ReplaySource
    from hmpcc_launch.view.server import ViewServer

    server = ViewServer(ReplaySource(folder), 0)
    server.start()
    try:
        yield server
    finally:
        server.stop()


def get(server, path, headers=None, host=None):
    conn = http.client.HTTPConnection(*server.server_address[:2], timeout=30)
    try:
        conn.putrequest("GET", path, skip_host=True)
        conn.putheader("Host", host or f"127.0.0.1:{server.server_address[1]}")
        for k, v in (headers or {}).items():
            conn.putheader(k, v)
        conn.endheaders()
        r = conn.getresponse()
        return r.status, dict(r.getheaders()), r.read()
    finally:
        conn.close()


def test_the_view_serves_a_hostile_summary_as_text_with_a_token_host_check_and_csp(
        run_folder, tmp_path):
    summary = json.loads((run_folder / "summary.json").read_text())
    summary["failures"] = [{"step": 0, "robot": 0, "kind": XSS, "other": -1}]
    folder = crafted(run_folder, tmp_path, summary_json=json.dumps(summary).encode())
    with served(folder) as server:
        token = {"X-HMPCC-Token": server.token}
        status, headers, page = get(server, "/")
        assert status == 200
        csp = headers["Content-Security-Policy"]
        script = next(p for p in csp.split(";") if p.strip().startswith("script-src"))
        assert script.split() == ["script-src", "'self'"]  # no inline script, no eval
        assert get(server, "/api/series")[0] == 403  # no token
        assert get(server, "/api/series", {"X-HMPCC-Token": "guess"})[0] == 403
        assert get(server, "/api/info", token, host="evil.example:80")[0] == 421  # rebinding
        status, _, body = get(server, "/api/series", token)
        assert status == 200 and XSS in [e["what"] for e in json.loads(body)["events"]]
        assert f"?token={server.token}" in server.url
        app = get(server, "/app.js")[2].decode()
    for sink in ("innerHTML", "outerHTML", "insertAdjacentHTML", "document.write", "eval("):
        assert sink not in app


def test_the_page_writes_a_hostile_event_as_text(run_folder, tmp_path):
    from .browser_util import Browser, find_chromium

    if find_chromium() is None:
        pytest.skip("no chromium (apt-get install chromium)")
    summary = json.loads((run_folder / "summary.json").read_text())
    summary["failures"] = [{"step": 0, "robot": 0, "kind": XSS, "other": -1}]
    folder = crafted(run_folder, tmp_path, summary_json=json.dumps(summary).encode())
    with served(folder) as server, Browser(800, 600) as browser:
        browser.goto(server.url)
        browser.wait_for("(document.getElementById('events') || {textContent: ''})"
                         ".textContent.includes('onerror')")
        assert browser.evaluate("document.querySelectorAll('#events img').length") == 0
        assert browser.evaluate("document.title") != "pwned"


@pytest.mark.parametrize("name", ["summary.json", "states.csv", "scenario.toml"])
def test_a_run_folder_file_that_is_a_symlink_is_refused(run_folder, tmp_path, name):
    from hmpcc_launch.view.runfolder import RunFolderError, load_run_folder

    outside = tmp_path / "outside" / name
    outside.parent.mkdir()
    outside.write_bytes((run_folder / name).read_bytes())
    for i, target in enumerate((Path("/dev/zero"), outside)):
        folder = crafted(run_folder, tmp_path / str(i), **{name: target})
        with pytest.raises(RunFolderError, match=f"{name}.*symlink"):
            load_run_folder(folder)


def test_a_run_folder_with_wrong_types_gets_a_clear_message(run_folder, tmp_path):
    from hmpcc_launch.view.runfolder import RunFolderError, load_run_folder

    states = (run_folder / "states.csv").read_text().splitlines()
    bad_step = "\n".join([states[0], "abc" + states[1][1:], *states[2:]]) + "\n"
    summary = json.loads((run_folder / "summary.json").read_text())
    cases = {
        "states.csv": (bad_step.encode(), "column 'step' holds text"),
        "summary.json": (json.dumps({**summary, "failures": [
            {"step": "0", "robot": 0, "kind": "human", "other": 1}]}).encode(),
            r"failures\[0\].step: expected int, got str"),
        "metrics.csv": (b"step,t,H\n0,0.0,1.0\n", "no column 'E'"),
    }
    for i, (name, (content, message)) in enumerate(cases.items()):
        folder = crafted(run_folder, tmp_path / str(i), **{name: content})
        with pytest.raises(RunFolderError, match=message):
            load_run_folder(folder)
    r = launch("view", folder, "--no-browser", "--port", "0", timeout=60)
    assert r.returncode == 2 and "no column 'E'" in r.stderr and "Traceback" not in r.stderr


def test_a_step_in_a_gap_of_10_15_is_answered_at_once(run_folder, tmp_path):
    states = (run_folder / "states.csv").read_text().splitlines(keepends=True)
    last = [row for row in states[1:] if row.startswith("1,")]
    far = [f"{10**15}," + row.split(",", 1)[1] for row in last]
    folder = crafted(run_folder, tmp_path, states_csv="".join(
        [states[0], *[r for r in states[1:] if r.startswith("0,")], *far]).encode())
    done = []
    with served(folder) as server:
        def ask():
            done.append(get(server, "/api/frame?step=999999999999999",
                            {"X-HMPCC-Token": server.token}))

        t = threading.Thread(target=ask, daemon=True)
        t.start()
        t.join(60)  # a liveness bound, not a timing: the old loop walked 10**15 steps
        assert done, "the view never answered"
    status, _, body = done[0]
    assert status == 200 and json.loads(body)["seq"] == 0  # the last step before the gap's end


# -- 8. a full disk -----------------------------------------------------------------------------


@pytest.fixture
def tiny_disk(tmp_path):
    d = tmp_path / "tiny"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=20k", "tmpfs", str(d)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], capture_output=True)


def assert_whole_rows(folder: Path) -> None:
    for csv_file in folder.glob("*.csv"):
        data = csv_file.read_bytes()
        assert data.endswith(b"\n"), csv_file
        width = data.split(b"\n", 1)[0].count(b",")
        assert all(line.count(b",") == width for line in data.splitlines()), csv_file
    assert not list(folder.glob("*.tmp"))
    if (folder / "summary.json").exists():
        assert json.loads((folder / "summary.json").read_text())["complete"] is False


@pytest.mark.parametrize("inprocess", [True, False])
def test_a_full_disk_is_one_line_whole_rows_and_no_tmp(tiny_disk, tmp_path, inprocess):
    s = crowd(10.0, robots=2, humans=3)  # ~60 kB of states.csv
    dump_scenario(s, tmp_path / "s.toml")
    out = tiny_disk / "run"
    args = ["run", tmp_path / "s.toml", "--out", out, "--quiet"]
    if inprocess:
        args.append("--inprocess")
    else:
        args += ["--run-id", f"full-{os.getpid()}", "--listen", endpoint(free_port())]
    try:
        r = launch(*args, timeout=300)
    finally:
        kill_all(run_pids(f"full-{os.getpid()}"))
    assert r.returncode != 0
    assert "Traceback" not in r.stderr, r.stderr
    errors = [line for line in r.stderr.splitlines() if "No space left on device" in line]
    assert errors and any(".csv" in e or "summary.json" in e for e in errors), r.stderr
    assert_whole_rows(out)


# -- 1, 3, 4. a lockstep run under a bare client's attacks ----------------------------------------


class Attacker:
    """A bare Zenoh client of a lockstep run: on every real view it sends, before the robot
    can answer, forged commands for that step (without, then with the run's instance, never
    with a ticket), the commands
    it recorded in an earlier run for that step, a 2 MB and a 20 MB command; once, a copy of
    a real view 50 steps ahead; every command it sends has a field named with escapes."""

    def __init__(self, port: int, run_id: str, u_max, recorded: dict | None):
        self.prefix, self.u_max, self.recorded = f"hmpcc/{run_id}", list(u_max), recorded
        self.seen: dict[int, list[bytes]] = {}  # step -> real commands (for a later replay)
        self.sent, self.future_sent, self.instance = 0, False, None
        self.port = port
        self.stop = threading.Event()

    def _on_sense(self, sample):
        m = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        step, robot = m["step"], m["robot"]
        if self.instance is None:
            reply = next(iter(self.pub.get(f"{self.prefix}/world/map", timeout=5.0)), None)
            if reply is not None and reply.ok is not None:
                self.instance = msgpack.unpackb(reply.ok.payload.to_bytes(),
                                                raw=False).get("instance", 0)
        key = f"{self.prefix}/robot/{robot}/cmd"
        block = zenoh.CongestionControl.BLOCK  # the forgeries must arrive (the big ones may not)
        if step == 5 and robot == 1 and not self.future_sent:
            self.future_sent = True
            self.pub.put(f"{self.prefix}/robot/1/sense", packed({**m, "step": step + 50}),
                         congestion_control=block)
        forged = command_map(robot, step, self.u_max, instance=self.instance or 0)
        for payload in (packed(command_map(robot, step, self.u_max)),  # as before issue 26
                        packed(forged), *(self.recorded or {}).get((robot, step), []),
                        packed({**forged, ESC: 0})):
            self.pub.put(key, payload, congestion_control=block)
        self.pub.put(key, packed(command_map(robot, step, self.u_max,
                                             plan=array(np.zeros((2**17, 2))))))  # 2 MB
        if step == 3 and robot == 0:
            self.pub.put(key, b"\x00" * (20 * 2**20))  # over zenoh's cap: never reassembled
        self.sent += 6

    def _on_cmd(self, sample):
        m = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
        if m["stats"]["timings"]:  # a robot's (ours have none)
            self.seen.setdefault((m["robot"], m["step"]), []).append(sample.payload.to_bytes())

    def __enter__(self):
        connect = endpoint(self.port)
        self.pub, self.sub = bare_client(connect), bare_client(connect)
        self._subs = [self.sub.declare_subscriber(f"{self.prefix}/robot/*/sense",
                                                  self._on_sense),
                      self.sub.declare_subscriber(f"{self.prefix}/robot/*/cmd", self._on_cmd)]
        return self

    def __exit__(self, *exc):
        for s in self._subs:
            s.undeclare()
        self.sub.close()
        self.pub.close()


def attacked_run(tmp_path, s, run_id, recorded=None, name="run"):
    dump_scenario(s, tmp_path / f"{name}.toml")
    port, out = free_port(), tmp_path / name
    p = launch_bg("run", tmp_path / f"{name}.toml", "--run-id", run_id, "--listen",
                  endpoint(port), "--out", out, "--quiet", "--start-timeout", "60",
                  "--step-timeout", "5")
    try:
        assert wait_until(lambda: listening(port), 60)
        with Attacker(port, run_id, s.robots.u_max, recorded) as attacker:
            _, stderr = p.communicate(timeout=300)
    finally:
        kill_all(run_pids(run_id))
    return p.returncode, stderr, out, attacker


def test_a_lockstep_run_under_a_bare_clients_attacks_equals_the_inprocess_run(tmp_path):
    s = crowd(2.0, robots=2, humans=1)
    run_inprocess(s, tmp_path / "ref", progress=False)
    run_id = f"attacked-{os.getpid()}"
    # an earlier run with the same run id (another seed): its commands are replayed below
    code, stderr, _, first = attacked_run(tmp_path, crowd(2.0, robots=2, humans=1, seed=9),
                                          run_id, name="earlier")
    assert code == 0, stderr
    assert len(first.seen) >= 20
    code, stderr, out, attacker = attacked_run(tmp_path, s, run_id, recorded=first.seen)
    assert code == 0, stderr
    assert (out / "states.csv").read_bytes() == (tmp_path / "ref" / "states.csv").read_bytes()
    assert attacker.sent > 100 and attacker.future_sent and attacker.instance
    drops = json.loads((out / "summary.json").read_text())["dropped_messages"]
    # which of the two a forgery counts as depends on when the attacker's query of the run's
    # instance is answered (late on a loaded machine): each is counted, and together many
    forged = [drops["world"].get(reason, 0) for reason in (
        "cmd: without the ticket of the robot's membership", "cmd: not of this run's instance")]
    assert min(forged) > 0 and sum(forged) > 20, drops
    assert drops["world"].get("payload too large", 0) > 0, drops  # zenoh may drop some first
    assert drops["robots"].get("1", {}).get("sense: not the next step (lockstep)") == 1, \
        json.dumps(drops)
    assert "\x1b" not in stderr and "\u202e" not in stderr


def test_a_lockstep_robot_answers_only_the_next_step_and_resyncs():
    from agents.node import StepGate

    gate = StepGate(lockstep=True)
    assert gate.refuse(7) is None  # the first view: any step (a robot may join mid-run)
    gate.answered(7)
    assert gate.refuse(8) is None
    assert gate.refuse(58) == "sense: not the next step (lockstep)"  # from the future, once
    assert gate.refuse(8) is None  # the world's own view is still taken
    assert gate.refuse(7) == "sense: step already answered"
    gate.answered(8)
    # a robot whose sequence broke (it fell two steps behind): two views in a row take over
    assert gate.refuse(11) == "sense: not the next step (lockstep)"
    assert gate.refuse(12) is None
    realtime = StepGate(lockstep=False)
    realtime.answered(7)
    assert realtime.refuse(58) is None  # real time skips ticks
