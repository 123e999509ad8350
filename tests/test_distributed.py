"""The distributed runtime: a world process and one OS process per robot over real Zenoh."""

import ast
import csv
import json
import os
import pstats
import signal
import threading
import time

import numpy as np
import pytest

from hmpcc.contract import protocol as proto
from hmpcc.contract.scenario import dump_scenario, load_scenario, resolve, with_overrides
from hmpcc_launch.inprocess import run_inprocess

from .distributed_util import (
    ROOT,
    TCP_ESTABLISHED,
    TCP_LISTEN,
    endpoint,
    free_port,
    kill_all,
    launch,
    launch_bg,
    listening,
    robot_pids,
    tcp_sockets,
    wait_for_step,
    wait_until,
    world_pids,
)


def small_crowd(seed=5, duration=2.0, robots=3, humans=2):
    return resolve(with_overrides(load_scenario("crowd"), seed=seed, duration=duration,
                                  robots=robots, humans=humans))


def run_args(run_id, port, out, *extra):
    return ["run", *extra, "--run-id", run_id, "--listen", endpoint(port), "--out", out,
            "--quiet"]


def states_of(out, kind="robot"):
    with open(out / "states.csv") as f:
        return [r for r in csv.DictReader(f) if r["kind"] == kind]


def test_lockstep_run_equals_the_inprocess_run_byte_for_byte(tmp_path):
    s = small_crowd()
    dump_scenario(s, tmp_path / "s.toml")
    run_inprocess(s, tmp_path / "inproc", progress=False)
    # profiled (HMPCC_PROFILE), which must change nothing but write one profile per process
    env = {**os.environ, "HMPCC_PROFILE": str(tmp_path / "prof")}
    r = launch(*run_args("eq", free_port(), tmp_path / "dist", tmp_path / "s.toml"), env=env)
    assert r.returncode == 0, r.stderr
    profiles = sorted(p.name.split("-")[0] for p in (tmp_path / "prof").glob("*.prof"))
    assert profiles == ["robot"] * s.robots.count + ["world"]
    world_profile = next((tmp_path / "prof").glob("world-*.prof"))
    assert any(f[2] == "run" for f in pstats.Stats(str(world_profile)).stats)
    a = (tmp_path / "inproc" / "states.csv").read_bytes()
    b = (tmp_path / "dist" / "states.csv").read_bytes()
    assert a == b
    assert (tmp_path / "inproc" / "metrics.csv").read_bytes() == \
        (tmp_path / "dist" / "metrics.csv").read_bytes()
    summary = json.loads((tmp_path / "dist" / "summary.json").read_text())
    assert summary["mode"] == "lockstep" and summary["steps"] == s.steps
    assert summary["solver"]["missed_commands"] == 0
    inproc = json.loads((tmp_path / "inproc" / "summary.json").read_text())
    assert summary["solver"]["command_sources"] == inproc["solver"]["command_sources"]


def test_a_far_robot_does_not_change_another_robots_trajectory(tmp_path):
    """Robot 1 moved (staying beyond R of robot 0): robot 0's trajectory is the same bytes."""
    base = load_scenario("convex")
    text = """
name = "far"
seed = 1
duration = 1.5
[environment]
boundary = [[-10.0, -5.0], [10.0, -5.0], [10.0, 5.0], [-10.0, 5.0]]
[density]
components = [{weight = 0.5, mean = [-7.0, 0.0], cov = [[1.0, 0.0], [0.0, 1.0]]},
              {weight = 0.5, mean = [7.0, 0.0], cov = [[1.0, 0.0], [0.0, 1.0]]}]
[robots]
count = 2
dynamics = "single_integrator"
initial = [[-6.0, 1.0], [X1, 0.5]]
[humans]
count = 0
"""
    assert base.robots.sensing_range == 5.0
    trajectories = []
    for i, x1 in enumerate(["6.0", "8.0"]):
        path = tmp_path / f"far{i}.toml"
        path.write_text(text.replace("X1", x1))
        out = tmp_path / f"out{i}"
        r = launch(*run_args(f"far{i}", free_port(), out, path))
        assert r.returncode == 0, r.stderr
        rows = states_of(out)
        trajectories.append([(r["step"], r["x"], r["y"]) for r in rows if r["id"] == "0"])
        other = [(float(r["x"]), float(r["y"])) for r in rows if r["id"] == "1"]
        mine = [(float(r["x"]), float(r["y"])) for r in rows if r["id"] == "0"]
        gaps = np.hypot(*(np.array(other) - np.array(mine)).T)
        assert gaps.min() > 5.0  # never within R: nothing about robot 1 may reach robot 0
    assert trajectories[0] == trajectories[1]
    assert trajectories[0][0] != trajectories[0][-1]  # robot 0 did move


def test_kill_9_of_a_robot_mid_run_drops_it_and_the_run_ends_normally(tmp_path):
    run_id, port, out = "k9robot", free_port(), tmp_path / "run"
    s = small_crowd(duration=4.0, robots=3, humans=1)
    dump_scenario(s, tmp_path / "s.toml")
    p = launch_bg(*run_args(run_id, port, out, tmp_path / "s.toml", "--realtime"))
    try:
        assert wait_for_step(port, run_id, 15, 90)  # mid-run (real time)
        victim = robot_pids(run_id)[0]
        kill_all([victim])
        stdout, stderr = p.communicate(timeout=60)
    finally:
        kill_all(robot_pids(run_id) + world_pids(run_id))
    assert p.returncode == 0, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["robots_left"]) == 1
    gone = summary["robots_left"][0]["robot"]
    steps_seen = {int(r["step"]) for r in states_of(out) if int(r["id"]) == gone}
    assert max(steps_seen) < summary["steps"] - 5  # dropped at once, not at the end
    assert summary["steps"] == s.steps


def test_kill_9_of_the_world_stops_every_robot_and_launch_fails(tmp_path):
    run_id, port, out = "k9world", free_port(), tmp_path / "run"
    s = small_crowd(duration=30.0, robots=3, humans=1)
    dump_scenario(s, tmp_path / "s.toml")
    p = launch_bg(*run_args(run_id, port, out, tmp_path / "s.toml", "--realtime"))
    try:
        assert wait_for_step(port, run_id, 10, 90)
        assert len(robot_pids(run_id)) == 3
        kill_all(world_pids(run_id))
        t0 = time.monotonic()
        assert wait_until(lambda: not robot_pids(run_id), 5.0), robot_pids(run_id)
        assert time.monotonic() - t0 < 5.0
        p.communicate(timeout=30)
    finally:
        kill_all(robot_pids(run_id) + world_pids(run_id))
    assert p.returncode != 0


def test_add_during_a_live_run_brings_a_robot_that_covers(tmp_path):
    run_id, port, out = "addlive", free_port(), tmp_path / "run"
    s = small_crowd(duration=15.0, robots=2, humans=0)
    dump_scenario(s, tmp_path / "s.toml")
    p = launch_bg(*run_args(run_id, port, out, tmp_path / "s.toml", "--realtime"))
    try:
        assert wait_for_step(port, run_id, 5, 90)
        r = launch("add", "--run-id", run_id, "--connect", endpoint(port), "--log",
                   tmp_path / "added.log", timeout=60)
        assert r.returncode == 0, r.stderr
        assert r.stdout.startswith("joined robot 2")
        ls = launch("list", "--run-id", run_id, "--connect", endpoint(port), timeout=30)
        assert ls.returncode == 0, ls.stderr
        listed = [line.split()[1] for line in ls.stdout.splitlines() if line.startswith("robot")]
        assert listed == ["0", "1", "2"]
        echo = launch("echo", f"hmpcc/{run_id}/world/metrics", "--connect", endpoint(port),
                      "--count", "2", "--timeout", "10", timeout=30)
        assert echo.returncode == 0, echo.stderr
        lines = echo.stdout.strip().splitlines()
        assert len(lines) == 2 and all(" metrics {" in ln and '"H":' in ln for ln in lines)
        hz = launch("hz", f"hmpcc/{run_id}/world/state", "--connect", endpoint(port),
                    "--window", "2", "--windows", "1", timeout=30)
        rate = float(hz.stdout.split(": ")[1].split(" Hz")[0])
        assert 7.0 < rate < 13.0, hz.stdout  # real time at dt = 0.1 s
        pids_before = set(robot_pids(run_id))
        assert launch("kill", "1", "--run-id", run_id, "--connect", endpoint(port)).returncode == 0
        assert launch("kill", "0", "--hard", "--run-id", run_id, "--connect",
                      endpoint(port)).returncode == 0
        assert wait_until(lambda: len(set(robot_pids(run_id)) & pids_before) == 1, 10)
        _, stderr = p.communicate(timeout=60)
    finally:
        kill_all(robot_pids(run_id) + world_pids(run_id))
    assert p.returncode == 0, stderr
    rows = [r for r in states_of(out) if r["id"] == "2"]
    assert len(rows) > 20
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows])
    assert np.hypot(*(xy[-1] - xy[0])) > 0.2  # it moved to cover its cell
    metrics = list(csv.DictReader(open(out / "metrics.csv")))
    assert {int(m["robots"]) for m in metrics} == {1, 2, 3}  # joined, then two left
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(r["robot"] for r in summary["robots_left"]) == [0, 1]
    assert summary["success"] and summary["steps"] == s.steps


def test_garbage_on_the_keys_is_dropped_and_counted_and_changes_nothing(tmp_path):
    import zenoh

    from hmpcc.transport.zenoh_io import open_session, session_config

    s = small_crowd(duration=3.0, robots=2, humans=1)
    dump_scenario(s, tmp_path / "s.toml")
    run_inprocess(s, tmp_path / "ref", progress=False)
    run_id, port, out = "garbage", free_port(), tmp_path / "run"
    keys = proto.keys(run_id)
    p = launch_bg(*run_args(run_id, port, out, tmp_path / "s.toml", "--start-timeout", "60"))
    rng = np.random.default_rng(0)
    stop = threading.Event()
    sent = [0]

    def spam(session):
        valid = proto.encode(proto.Control(op="leave", robot=0))
        bad = [b"", b"\xc1", b"\x80", valid[:-3], proto.encode(proto.Control(op="stop"))[:5]]
        targets = [keys.cmd(0), keys.cmd(1), keys.sense(0), keys.sense(1), keys.world_control,
                   keys.robot_control(1), keys.state]
        while not stop.is_set():
            for key in targets:
                payload = rng.bytes(int(rng.integers(1, 200))) if rng.random() < 0.7 \
                    else bad[int(rng.integers(len(bad)))]
                session.put(key, payload)
                sent[0] += 1
            time.sleep(0.002)

    try:
        # A client whose first connect finds no listener retries only after 1, 3, 7 s, and
        # may miss the whole run: connect once the world listens (it then waits for robots).
        assert wait_until(lambda: listening(port), 120), "the world never listened"
        conf = session_config("client", [endpoint(port)], connect_timeout_ms=20000)
        with open_session(conf) as session:
            t = threading.Thread(target=spam, args=(session,))
            t.start()
            _, stderr = p.communicate(timeout=180)
            stop.set()
            t.join()
    finally:
        stop.set()
        kill_all(robot_pids(run_id) + world_pids(run_id))
    assert p.returncode == 0, stderr
    assert sent[0] > 100
    assert (out / "states.csv").read_bytes() == (tmp_path / "ref" / "states.csv").read_bytes()
    summary = json.loads((out / "summary.json").read_text())
    assert sum(summary["dropped_messages"]["world"].values()) > 0
    assert zenoh  # the spammer used a real session


def test_robot_processes_subscribe_only_to_their_own_keys():
    from agents.node import subscriptions

    keys = proto.keys("own")
    for rid in (0, 3, 17):
        subs = subscriptions(keys, rid)
        for role, key in subs.items():
            assert "*" not in key, (role, key)
            assert key == keys.alive_world or key.startswith(f"{keys.prefix}/robot/{rid}/"), key
    # and the node declares nothing else: every subscriber it declares takes subs[...]
    tree = ast.parse((ROOT / "agents" / "node.py").read_text())
    declared = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
                and isinstance(n.func, ast.Attribute) and n.func.attr == "declare_subscriber"]
    assert len(declared) == 3
    for call in declared:
        arg = call.args[0]
        assert isinstance(arg, ast.Subscript) and isinstance(arg.value, ast.Name) \
            and arg.value.id == "subs", ast.dump(arg)


def test_robots_neither_listen_nor_link_to_each_other(tmp_path):
    run_id, port, out = "links", free_port(), tmp_path / "run"
    s = small_crowd(duration=20.0, robots=3, humans=0)
    dump_scenario(s, tmp_path / "s.toml")
    p = launch_bg(*run_args(run_id, port, out, tmp_path / "s.toml", "--realtime"))
    try:
        assert wait_for_step(port, run_id, 10, 90)  # every robot has joined and answers
        for pid in robot_pids(run_id):
            socks = tcp_sockets(pid)
            assert not [x for x in socks if x["state"] == TCP_LISTEN], socks
            established = [x for x in socks if x["state"] == TCP_ESTABLISHED]
            assert established and all(x["remote"][1] == port for x in established), socks
    finally:
        for pid in world_pids(run_id):
            os.kill(pid, signal.SIGTERM)
        p.communicate(timeout=60)
        kill_all(robot_pids(run_id) + world_pids(run_id))


@pytest.mark.parametrize("tool", [["list"], ["add"], ["kill", "3"], ["echo", "hmpcc/none/**",
                                                                  "--count", "1"]])
def test_tools_say_clearly_when_no_run_answers(tool):
    port = free_port()  # nobody listens here; the subprocess timeout catches a hang
    r = launch(*tool, "--run-id", "none", "--connect", endpoint(port), timeout=60)
    assert r.returncode != 0
    assert "error" in r.stderr and ("no world" in r.stderr or "is a run live" in r.stderr)
    assert "Traceback" not in r.stderr


def test_an_unbounded_live_run_ends_cleanly_on_ctrl_c(tmp_path):
    run_id, port, out = "unbounded", free_port(), tmp_path / "run"
    s = small_crowd(duration=1.0, robots=2, humans=1)
    dump_scenario(s, tmp_path / "s.toml")
    p = launch_bg(*run_args(run_id, port, out, tmp_path / "s.toml", "--realtime", "--duration",
                            "0"))
    try:
        assert wait_for_step(port, run_id, 20, 90)  # beyond the file's 10 steps: unbounded
        p.proc.send_signal(signal.SIGINT)
        _, stderr = p.communicate(timeout=60)
    finally:
        kill_all(robot_pids(run_id) + world_pids(run_id))
    assert p.returncode == 0, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] and summary["steps"] >= 20
    assert wait_until(lambda: not robot_pids(run_id), 10)
