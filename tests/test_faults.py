"""Faults and forged messages against real processes (docs/design.md §3, §8).

No orphans and crash-safe run folders (signals to the launcher, SIGKILL of the launcher or of
the world), robots that come back after SIGSTOP, silent members dropped after missed steps,
robots killed before step 0 started again, mute real-time members counted, the start wait,
tokenless joins before step 0, and a lockstep run under forged messages that equals the
in-process run byte for byte.  Bounded waits only (a run that hangs fails the wait).
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import os
import signal
import threading
import time

import numpy as np
import pytest

from hmpcc.contract import protocol as proto
from hmpcc.contract.scenario import dump_scenario
from hmpcc.transport.zenoh_io import get_one, open_session, session_config
from hmpcc_launch.inprocess import run_inprocess
from hmpcc_launch.salvage import salvage_run

from .distributed_util import (
    crowd,
    endpoint,
    free_port,
    kill_all,
    launch,
    launch_bg,
    listening,
    pids_of,
    robot_pids,
    wait_for_step,
    wait_until,
    world_pids,
)


def run_args(run_id, port, out, scenario_file, *extra):
    return ["run", scenario_file, "--run-id", run_id, "--listen", endpoint(port), "--out", out,
            "--quiet", *extra]


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return False


def run_pids(run_id: str) -> list[int]:
    return [p for p in pids_of(f"--run-id {run_id} ") if alive(p)]


@contextlib.contextmanager
def launched(run_id: str, *args):
    """`launch_bg(*args)`; on leaving, every process of run `run_id` still alive is killed, so a
    failing test leaves none behind."""
    p = launch_bg(*args)
    try:
        yield p
    finally:
        kill_all(run_pids(run_id))


def last_steps(out) -> tuple[int, int, int]:
    """(last step of states.csv, rows it has there, last step of metrics.csv)."""
    states = (out / "states.csv").read_text()
    metrics = (out / "metrics.csv").read_text()
    assert states.endswith("\n") and metrics.endswith("\n")
    rows = [r.split(",") for r in states.splitlines()[1:]]
    last = int(rows[-1][0])
    last_metrics = int(metrics.splitlines()[-1].split(",")[0])
    return last, sum(1 for r in rows if int(r[0]) == last), last_metrics


def client(port):
    return open_session(session_config("client", [endpoint(port)], connect_timeout_ms=20000))


# -- the run folder of a world that died --------------------------------------------------------


def test_salvage_cuts_the_csvs_to_whole_steps_and_marks_the_summary_incomplete(tmp_path):
    s = crowd(1.0, robots=2, humans=1)
    run_inprocess(s, tmp_path, progress=False)
    (tmp_path / "summary.json").unlink()
    states = (tmp_path / "states.csv").read_bytes().splitlines(keepends=True)
    metrics = (tmp_path / "metrics.csv").read_bytes().splitlines(keepends=True)
    # the world died while writing step 7: states of 7 whole, a cut line, no metrics row of 7
    keep = [ln for ln in states if not ln[:1].isdigit() or int(ln.split(b",")[0]) <= 7]
    (tmp_path / "states.csv").write_bytes(b"".join(keep) + b"8,0.8,robot,0,1.2")
    (tmp_path / "metrics.csv").write_bytes(b"".join(metrics[:8]) + metrics[8][:10])  # 0..6
    summary = salvage_run(tmp_path, s, "the world process was killed by SIGKILL", "lockstep")
    assert summary["complete"] is False and summary["steps"] == 6
    assert summary["error"] == "the world process was killed by SIGKILL"
    assert json.loads((tmp_path / "summary.json").read_text()) == summary
    last, rows, last_metrics = last_steps(tmp_path)
    assert (last, rows, last_metrics) == (6, 3, 6)  # 2 robots and 1 human at step 6
    assert summary["final"]["H"] == float(metrics[7].split(b",")[2])


# -- signals to the launcher, death of the world ----------------------------------------------


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGKILL],
                         ids=["SIGTERM", "SIGHUP", "SIGKILL"])
def test_a_signal_to_the_launcher_ends_every_process_of_the_run_and_the_summary_is_written(
        tmp_path, sig):
    run_id, port, out = f"sig{int(sig)}", free_port(), tmp_path / "run"
    dump_scenario(crowd(60.0), tmp_path / "s.toml")
    with launched(run_id, *run_args(run_id, port, out, tmp_path / "s.toml")) as p:
        assert wait_for_step(port, run_id, 10, 120)
        children = world_pids(run_id) + robot_pids(run_id)
        assert len(children) == 3
        p.proc.send_signal(sig)
        assert wait_until(lambda: not any(alive(c) for c in children), 15.0), children
        p.communicate(timeout=30)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is True and summary["interrupted"] is True  # the world wrote it
    last, _, last_metrics = last_steps(out)
    assert last == last_metrics == summary["steps"] >= 10
    if sig != signal.SIGKILL:
        assert p.returncode == 0


def test_sigkill_of_the_world_ends_the_robots_and_leaves_a_folder_cut_to_whole_steps(tmp_path):
    run_id, port, out = "k9w", free_port(), tmp_path / "run"
    s = crowd(60.0, robots=2, humans=2)
    dump_scenario(s, tmp_path / "s.toml")
    with launched(run_id, *run_args(run_id, port, out, tmp_path / "s.toml")) as p:
        assert wait_for_step(port, run_id, 10, 120)
        robots = robot_pids(run_id)
        kill_all(world_pids(run_id))
        assert wait_until(lambda: not any(alive(r) for r in robots), 10.0), robots
        _, stderr = p.communicate(timeout=30)
    assert p.returncode == 1 and "killed by SIGKILL" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] is False and summary["error"].endswith("killed by SIGKILL")
    last, rows, last_metrics = last_steps(out)
    assert last == last_metrics == summary["steps"] >= 10 and rows == 2 + 2
    assert summary["final"]["E"] is not None


# -- members that fail ------------------------------------------------------------------------


def test_a_robot_stopped_and_continued_joins_again_as_a_new_member(tmp_path):
    run_id, port, out = "comeback", free_port(), tmp_path / "run"
    s = crowd(12.0, robots=2, humans=1)
    dump_scenario(s, tmp_path / "s.toml")
    with launched(run_id, *run_args(run_id, port, out, tmp_path / "s.toml", "--realtime")) as p:
        assert wait_for_step(port, run_id, 10, 120)
        victim = robot_pids(run_id)[0]
        os.kill(victim, signal.SIGSTOP)
        time.sleep(3.0)  # beyond the 1 s lease: the world drops it
        os.kill(victim, signal.SIGCONT)
        _, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, stderr
    assert "joining again" in stderr
    summary = json.loads((out / "summary.json").read_text())
    gone = [r["robot"] for r in summary["robots_left"]]
    assert len(gone) == 1 and summary["complete"] and summary["steps"] == s.steps
    with open(out / "states.csv") as f:
        ids = {int(r["id"]) for r in csv.DictReader(f) if r["kind"] == "robot"}
    assert ids == {0, 1, 2}  # the victim came back as robot 2 and served to the end


def _impostor(port, run_id, got: dict, stop: threading.Event):
    """Joins as a robot would, holds its token, never answers; notes the controls it gets."""
    keys = proto.keys(run_id)
    with client(port) as session:
        reply = None
        while reply is None and not stop.is_set():
            for r in session.get(keys.join, payload=proto.encode(proto.JoinRequest()),
                                 timeout=2.0):
                if r.ok is not None:
                    reply = proto.decode_join_reply(r.ok.payload.to_bytes())
        got["robot"] = reply.robot
        sub = session.declare_subscriber(
            keys.robot_control(reply.robot),
            lambda sample: got["ops"].append(proto.decode_control(sample.payload.to_bytes()).op))
        token = session.liveliness().declare_token(keys.alive_robot(reply.robot))
        stop.wait(120)
        token.undeclare()
        sub.undeclare()


@contextlib.contextmanager
def impostor(port, run_id):
    """An `_impostor` on its own thread while the block lasts; yields (got, stop): set stop to
    make it die earlier."""
    got, stop = {"ops": []}, threading.Event()
    t = threading.Thread(target=_impostor, args=(port, run_id, got, stop))
    t.start()
    try:
        yield got, stop
    finally:
        stop.set()
        t.join(30)


def test_a_member_that_never_answers_is_dropped_after_missed_steps_and_told(tmp_path):
    run_id, port, out = "silent", free_port(), tmp_path / "run"
    s = crowd(10.0, robots=2, humans=0)
    dump_scenario(s, tmp_path / "s.toml")
    args = run_args(run_id, port, out, tmp_path / "s.toml", "--step-timeout", "1")
    with launched(run_id, *args) as p:
        assert wait_for_step(port, run_id, 2, 120)
        with impostor(port, run_id) as (got, _):
            _, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == s.steps and summary["complete"]
    assert got["robot"] == 2 and "dropped" in got["ops"]
    assert [e["how"] for e in summary["robots_left"] if e["robot"] == 2] == ["missed_steps"]
    assert summary["solver"]["missed_commands"] >= s.runtime.missed_steps == 3


def test_a_real_time_member_that_never_commands_counts_late_and_stopped_from_step_0(tmp_path):
    run_id, port, out = "mute", free_port(), tmp_path / "run"
    s = crowd(1.0, robots=1, humans=0)
    dump_scenario(s, tmp_path / "s.toml")
    args = run_args(run_id, port, out, tmp_path / "s.toml", "--realtime", "--world-only")
    with launched(run_id, *args) as p:
        assert wait_until(lambda: listening(port), 60)
        with impostor(port, run_id):
            _, stderr = p.communicate(timeout=120)
    assert p.returncode == 0, stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == s.steps == 10 and summary["robot_ticks"] == 10
    # every tick of the run, step 0 included, went without a command: late and stopped
    assert summary["late_commands"] == summary["stopped_for_silence"] == 10


def test_the_start_wait_says_who_is_in_and_ends_once_every_robot_that_joined_is_gone(tmp_path):
    run_id, port, out = "gone", free_port(), tmp_path / "run"
    s = crowd(5.0, robots=2, humans=0)
    dump_scenario(s, tmp_path / "s.toml")
    joined = ("waiting for step 0: 1 of 2 robots joined; robot 1 not started: no robot process "
              "has asked to join for it")
    with launched(run_id, "run", tmp_path / "s.toml", "--run-id", run_id, "--listen",
                  endpoint(port), "--out", out, "--world-only", "--start-timeout", "600") as p:
        assert wait_until(lambda: listening(port), 60)
        with impostor(port, run_id):
            assert wait_until(lambda: joined in p.stderr_so_far(), 60)  # a status line
        # the only robot that joined died before step 0
        _, stderr = p.communicate(timeout=120)  # far less than the start timeout
    assert p.returncode == 1
    assert joined in stderr and "every robot that had joined is gone" in stderr
    assert not out.exists()  # a run that never started leaves no folder


def test_a_robot_killed_before_step_0_is_started_again_by_the_launcher(tmp_path):
    run_id, port, out = "respawn", free_port(), tmp_path / "run"
    s = crowd(1.0, robots=2, humans=0)
    dump_scenario(s, tmp_path / "s.toml")
    with launched(run_id, *run_args(run_id, port, out, tmp_path / "s.toml")) as p:
        # the first robot process, killed while it still imports (long before it can join)
        assert wait_until(lambda: robot_pids(run_id), 60, every=0.01)
        first = robot_pids(run_id)[0]
        os.kill(first, signal.SIGKILL)
        _, stderr = p.communicate(timeout=180)
    assert p.returncode == 0, stderr
    assert "a robot process ended with code -9 before step 0; starting another" in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["robots"] == 2 and summary["robots_left"] == []
    assert summary["steps"] == s.steps


def test_joins_without_a_token_before_step_0_do_not_take_the_robots_slots(tmp_path):
    s = crowd(2.0, robots=2, humans=1)
    dump_scenario(s, tmp_path / "s.toml")
    run_inprocess(s, tmp_path / "ref", progress=False)
    run_id, port, out = "tokenless", free_port(), tmp_path / "run"
    keys = proto.keys(run_id)
    p = launch_bg(*run_args(run_id, port, out, tmp_path / "s.toml", "--world-only",
                            "--start-timeout", "60"))
    try:
        assert wait_until(lambda: listening(port), 60)
        with client(port) as session:
            # the port listens before the world's queryables are declared
            assert wait_until(lambda: get_one(session, keys.map, timeout=1.0) is not None, 60)
            replies = []
            for _ in range(3):
                for r in session.get(keys.join, payload=proto.encode(proto.JoinRequest()),
                                     timeout=5.0):
                    replies.append(proto.decode_join_reply(r.ok.payload.to_bytes()))
        assert [r.robot for r in replies[:2]] == [0, 1]  # both slots reserved, no token follows
        assert isinstance(replies[2], proto.ErrorReply) and replies[2].retry
        for _ in range(2):  # the real robots wait until the reservations expire
            r = launch("add", "--run-id", run_id, "--connect", endpoint(port), "--log",
                       tmp_path / "add.log", timeout=90)
            assert r.returncode == 0, r.stderr
        _, stderr = p.communicate(timeout=120)
    finally:
        kill_all(run_pids(run_id) + robot_pids(run_id))
    assert p.returncode == 0, stderr
    assert (out / "states.csv").read_bytes() == (tmp_path / "ref" / "states.csv").read_bytes()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["dropped_messages"]["world"][
        "join: no liveliness token followed (reservation expired)"] == 2


# -- forged messages --------------------------------------------------------------------------


def _forger(port, run_id, nx, step, stop: threading.Event, sent: list):
    """Sends what decodes but must not be applied: copies of every real command for a far
    step, with 3 or 1 inputs, for a robot not in the run; views for step 10^12, of the wrong
    state size, with a self-intersecting obstacle or a far coordinate; a `leave` to the world."""
    keys = proto.keys(run_id)

    def on_cmd(sample):
        cmd = proto.decode_command(sample.payload.to_bytes())
        if cmd.step > 10**8 or cmd.robot == 77:
            return  # our own
        forged = [dataclasses.replace(cmd, step=cmd.step + 10**9),
                  dataclasses.replace(cmd, u=np.zeros(3)), dataclasses.replace(cmd, u=np.zeros(1))]
        for c in forged:
            session.put(keys.cmd(cmd.robot), proto.encode(c))
        session.put(keys.cmd(77), proto.encode(dataclasses.replace(cmd, robot=77)))
        sent[0] += 4

    def view(rid, **kw):
        base = dict(robot=rid, step=10**12, t=0.0, state=np.ones(nx), neighbor_ids=[],
                    neighbors=[], human_ids=[], humans=[], obstacle_ids=[], obstacles=(),
                    circles=[])
        return proto.encode(proto.SensedView(**{**base, **kw}))

    # two sessions: a callback that puts on keys its own session subscribes to would feed its
    # own (bounded) queue and block for ever
    with client(port) as session, client(port) as listener:
        sub = listener.declare_subscriber(keys.cmd_any, on_cmd)
        bowtie = np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
        while not stop.wait(0.02):
            if step[0] < 2:
                continue  # the robots have answered once: a view of 10^12 is a jump now
            k = step[0] + 1
            for rid in (0, 1):
                for payload in (view(rid), view(rid, step=k, state=np.ones(nx - 1)),
                                view(rid, step=k, obstacle_ids=[9], obstacles=(bowtie,)),
                                view(rid, step=k, state=np.full(nx, 1e300))):
                    session.put(keys.sense(rid), payload)
                    sent[0] += 1
            session.put(keys.world_control, proto.encode(proto.Control(op="leave")))
        sub.undeclare()


def test_a_lockstep_run_under_forged_messages_equals_the_inprocess_run(tmp_path):
    s = crowd(4.0, robots=2, humans=1)
    dump_scenario(s, tmp_path / "s.toml")
    run_inprocess(s, tmp_path / "ref", progress=False)
    run_id, port, out = "forged", free_port(), tmp_path / "run"
    p = launch_bg(*run_args(run_id, port, out, tmp_path / "s.toml", "--start-timeout", "60"))
    step, stop, sent = [0], threading.Event(), [0]

    def on_metrics(sample):
        step[0] = proto.decode_metrics(sample.payload.to_bytes()).step

    try:
        assert wait_until(lambda: listening(port), 60)
        with client(port) as watcher:
            sub = watcher.declare_subscriber(proto.keys(run_id).metrics, on_metrics)
            t = threading.Thread(target=_forger, args=(port, run_id, 3, step, stop, sent))
            t.start()
            _, stderr = p.communicate(timeout=300)
            stop.set()
            t.join(30)
            sub.undeclare()
    finally:
        stop.set()
        kill_all(run_pids(run_id))
    assert p.returncode == 0, stderr
    assert sent[0] > 100
    assert (out / "states.csv").read_bytes() == (tmp_path / "ref" / "states.csv").read_bytes()
    drops = json.loads((out / "summary.json").read_text())["dropped_messages"]
    for reason in ("cmd: not the current step", "cmd.u: not the model's number of inputs",
                   "cmd: robot not in the run", "control: not an op for the world"):
        assert drops["world"].get(reason, 0) > 0, (reason, drops)
    robots = {reason for d in drops["robots"].values() for reason in d}
    assert {"sense: not the next step (lockstep)", "sense.state: not the model's state size",
            "sense.obstacles: not a valid polygon",
            "sense: a value beyond the coordinate limit"} <= robots, drops


def test_a_forged_real_time_command_far_ahead_cannot_hijack_a_robot(tmp_path):
    s = crowd(3.0, robots=2, humans=0)
    dump_scenario(s, tmp_path / "s.toml")
    run_id, port, out = "hijack", free_port(), tmp_path / "run"
    keys = proto.keys(run_id)
    forged = proto.encode(proto.Command(
        robot=0, step=2**62, u=np.array(s.robots.u_max), plan=np.zeros((0, 2)),
        prediction_ids=np.zeros(0, int), prediction_means=np.zeros((0, 0, 2)),
        prediction_covs=np.zeros((0, 0, 2, 2)), stats=proto.SolverStats()))
    with launched(run_id, *run_args(run_id, port, out, tmp_path / "s.toml", "--realtime")) as p:
        assert wait_until(lambda: listening(port), 60)
        with client(port) as session:
            while p.poll() is None:
                session.put(keys.cmd(0), forged)  # full speed ahead, for ever
                time.sleep(0.02)
        _, stderr = p.communicate(timeout=60)
    assert p.returncode == 0, stderr
    summary = json.loads((out / "summary.json").read_text())
    drops = summary["dropped_messages"]["world"]  # it carries neither the instance nor a ticket
    assert drops.get("cmd: not of this run's instance", 0) > 10, drops
    assert summary["success"] and summary["solver"]["per_robot"]["0"]["steps"] > 10


def test_a_robot_asked_to_leave_is_counted_as_left_even_when_its_token_goes_first(tmp_path):
    """The request (robot/<id>/control) and the robot's token going are separate callbacks; on
    a loaded machine the token's end can be handled first. The robot still left because it was
    asked: robots_left says "left" (and "killed" for a crash), a robot gone unasked "lost", and
    a request for a robot long gone does not rewrite how it went."""
    from hmpcc.contract.scenario import load_scenario, resolve, with_overrides
    from world.node import LATE_REQUEST_STEPS

    from .fuzz_cases import WorldHarness

    s = resolve(with_overrides(load_scenario("crowd"), robots=4, humans=1, duration=100.0))
    with open_session(session_config("peer", [], [endpoint(free_port())])) as session:
        world = WorldHarness(session, s, tmp_path, run_id="left-order")
        node = world.node
        for rid in (1, 2, 3):  # three tokens go, then two requests come late
            node.on_alive(world.keys.alive_robot(rid), False)
        world.lockstep_step()
        node.events.put(("asked", (1, "leave")))
        node.events.put(("asked", (2, "crash")))
        world.lockstep_step()
        for _ in range(LATE_REQUEST_STEPS + 1):
            world.lockstep_step()
        node.events.put(("asked", (3, "leave")))  # forged, or far too late: robot 3 was lost
        world.lockstep_step()
        assert {e["robot"]: e["how"] for e in node.left} == {1: "left", 2: "killed", 3: "lost"}
