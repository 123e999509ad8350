"""Property-based fuzzing of what the processes receive (hypothesis, bounded budget).

Every decoder, every key's handler of the world and of a robot (called directly with fuzzed
payloads, as the Zenoh callbacks call them), and the scenario loader: no exception escapes,
every rejection has a reason, nothing that does not fit its receiver is applied.  The same
properties run longer in benchmarks/fuzz_nodes.py (``HMPCC_FUZZ_SCALE`` multiplies the
examples here too).
"""

from __future__ import annotations

import dataclasses
import os
import re
import warnings
from collections import Counter

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hmpcc.contract import protocol as proto
from hmpcc.contract.scenario import (
    ScenarioError,
    load_scenario,
    resolve,
    scenario_from_dict,
    scenario_to_dict,
    with_overrides,
)
from hmpcc.transport.zenoh_io import open_session, session_config

from .distributed_util import endpoint, free_port
from .fuzz_cases import (
    STEPS,
    WorldHarness,
    commands,
    is_crash,
    payloads,
    robot_node,
    scenario_files,
    scenario_tables,
    views,
)
from .test_wire_bytes import CONTROLLER, golden_messages

SCALE = int(os.environ.get("HMPCC_FUZZ_SCALE", "1"))


def fuzz(examples: int):
    return settings(max_examples=examples * SCALE, deadline=None, database=None,
                    suppress_health_check=list(HealthCheck))


VALID = [proto.encode(m) for m in golden_messages(CONTROLLER).values()]
DECODERS = [proto.decode_sense, proto.decode_command, proto.decode_robot_spec,
            proto.decode_error, proto.decode_join_request, proto.decode_join_reply,
            proto.decode_world_state, proto.decode_metrics, proto.decode_control]
KEYS = proto.keys("fuzz")
ANY_KEY = st.one_of(st.sampled_from([KEYS.sense(0), KEYS.cmd(1), KEYS.robot_control(2),
                                     KEYS.state, KEYS.metrics, KEYS.map, KEYS.join,
                                     KEYS.world_control, KEYS.alive_robot(3), KEYS.alive_world,
                                     "hmpcc/fuzz/robot/07/cmd", "hmpcc/fuzz/robot/-1/sense"]),
                    st.text(max_size=40))


def reasons_are_given(counter: proto.DropCounter) -> None:
    for reason, n in counter.counts.items():
        assert isinstance(reason, str) and reason.strip() and n > 0


def decoders_property(payload, key, reasons: Counter) -> None:
    """Every decoder returns a message or raises ProtocolError with a reason (counted)."""
    for decode in DECODERS:
        try:
            decode(payload)
        except proto.ProtocolError as e:
            assert e.reason.strip()
            reasons[e.reason] += 1
    try:
        proto.decode_any(key, payload)
    except proto.ProtocolError as e:
        assert e.reason.strip()
        reasons[e.reason] += 1


@fuzz(400)
@given(payloads(VALID), ANY_KEY)
def test_every_decoder_raises_only_protocol_errors_with_a_reason(payload, key):
    decoders_property(payload, key, Counter())


# -- the world --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def session():
    with open_session(session_config("peer", [], [endpoint(free_port())])) as s:
        yield s


@pytest.fixture(scope="module")
def world(session, tmp_path_factory):
    s = resolve(with_overrides(load_scenario("crowd"), robots=3, humans=2, duration=100.0))
    return WorldHarness(session, s, tmp_path_factory.mktemp("world"))


def world_commands_property(world: WorldHarness, data) -> None:
    """Of fuzzed commands, the world applies only those of its robots, for the current step,
    with the model's number of inputs, this run's instance and the robot's ticket, and one per
    robot; the rest are counted by reason."""
    node = world.node
    step = node.sim.step
    tickets = node.members.tickets
    for _ in range(data.draw(st.integers(1, 6))):
        c = data.draw(commands(world.robots, step, node.nu))
        if data.draw(st.booleans()):  # bound to the run (else a forgery: no instance, no ticket)
            c = dataclasses.replace(c, instance=node.instance, ticket=data.draw(st.sampled_from(
                [tickets.get(c.robot, 0), *tickets.values(), 1])))
        key = data.draw(st.sampled_from([KEYS.cmd(c.robot), KEYS.cmd(0), "hmpcc/fuzz/robot/x/cmd"]))
        node.on_cmd(key, proto.encode(c))
    for c in world.lockstep_step().values():
        assert c.step == step and c.robot in world.robots and len(c.u) == node.nu
        assert c.instance == node.instance and c.ticket == tickets[c.robot]
    assert node.sim.step == step + 1
    reasons_are_given(node.drops)


@fuzz(60)
@given(st.data())
def test_the_world_applies_only_commands_that_fit_the_current_step(world, data):
    world_commands_property(world, data)


def world_handlers_property(world: WorldHarness, payload, key, alive) -> None:
    """Every handler of the world takes any payload on any key; the loop goes on."""
    node = world.node
    node.on_cmd(key, payload)
    node.on_control(key, payload)
    node.on_alive(key, alive)
    reply = proto.decode_join_reply(node.on_join(payload))  # always a valid reply
    assert isinstance(reply, proto.JoinReply | proto.ErrorReply)
    node.stop_requested.clear()  # a fuzzed `stop` is honoured; the fuzzing goes on
    world.lockstep_step()
    reasons_are_given(node.drops)


@fuzz(150)
@given(payloads(VALID), ANY_KEY, st.booleans())
def test_every_world_handler_takes_any_payload(world, payload, key, alive):
    world_handlers_property(world, payload, key, alive)


def test_the_fuzzed_world_still_writes_whole_steps_and_its_summary(world):
    summary = world.node.rec.finish(world.node.runtime_summary(1.0, 1))
    assert summary["complete"] is True and summary["steps"] == world.node.sim.step
    assert all(v.strip() for v in summary["dropped_messages"]["world"])
    lines = (world.node.rec.out / "states.csv").read_text().splitlines()
    assert int(lines[-1].split(",")[0]) == summary["steps"]


# -- a robot ----------------------------------------------------------------------------------


@pytest.fixture(scope="module", params=["crowd", "maze", "convex"])
def robot(request):
    return robot_node(resolve(load_scenario(request.param)))


def robot_views_property(robot, data) -> None:
    """A robot answers only views that fit it, with a command that decodes, and its controller
    never fails on a view its checks let through."""
    from agents.node import StepGate

    robot.gate = StepGate()  # each example starts afresh, so that views reach the controller
    robot.failures = 0
    view = data.draw(views(robot.robot, robot.nx))
    robot.on_sense(KEYS.sense(robot.robot), proto.encode(view))
    taken = robot.views.take(0.0)
    if taken is None:
        return
    assert taken.robot == robot.robot and len(taken.state) == robot.nx
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # overflow in a far-out (but legal) view
        payload = robot.answer(taken)
    if payload is not None:
        cmd = proto.decode_command(payload)  # what the robot sends decodes
        assert cmd.step == view.step and len(cmd.u) == len(robot.spec.u_min)
        assert np.isfinite(cmd.u).all()
    assert robot.failures == 0
    reasons_are_given(robot.drops)


@fuzz(40)
@given(st.data())
def test_a_robot_answers_only_views_that_fit_and_never_fails(robot, data):
    robot_views_property(robot, data)


def robot_handlers_property(robot, payload, key, step) -> None:
    """Every handler of a robot takes any payload on any key (a valid `crash` aside)."""
    robot.on_sense(key, payload)
    if not is_crash(payload):
        robot.on_control(key, payload)
    robot.on_world(bool(step % 2))
    robot.leave.clear(), robot.dropped.clear(), robot.world_lost.clear()
    view = robot.views.take(0.0)
    if view is not None:
        robot.gate.last = None
        robot.answer(view)
    reasons_are_given(robot.drops)


@fuzz(60)
@given(payloads(VALID), ANY_KEY, STEPS)
def test_every_robot_handler_takes_any_payload(robot, payload, key, step):
    robot_handlers_property(robot, payload, key, step)


def test_a_far_future_step_cannot_lock_a_robot_out():
    from agents.node import StepGate

    g = StepGate()
    g.answered(5)
    assert g.refuse(10**12) is not None and g.refuse(6) is None
    g.answered(6)
    assert g.refuse(6) is not None  # each step once
    g.answered(6_000)  # a forgery within the bound was answered: the world's views look stale
    assert g.refuse(7) is not None and g.refuse(8) is None  # two in a row take over
    g.answered(8)
    assert g.refuse(9) is None


# -- the scenario loader ----------------------------------------------------------------------

BASE = scenario_to_dict(load_scenario("crowd"))


def _key_of(error: ScenarioError) -> str:
    """The key an error names (``FILE: key: why``), list indices left out, for counting."""
    parts = str(error).split(": ")
    if "unknown key" in str(error):
        return "(an unknown key)"
    key = parts[1] if len(parts) > 2 else parts[-1]
    return re.sub(r"\[\d+\]", "[i]", re.sub(r" \(byte \d+", "", key))[:60]


def scenario_file_property(folder, data: bytes, reasons: Counter) -> None:
    """A scenario file loads (and a small one resolves) or is refused naming the file."""
    path = folder / "fuzzed.toml"
    path.write_bytes(data)
    try:
        s = load_scenario(path)
    except ScenarioError as e:
        assert "fuzzed.toml: " in str(e)
        reasons[_key_of(e)] += 1
        return
    if s.robots.count + s.humans.count <= 20:
        try:
            resolve(s)
        except ScenarioError as e:
            assert str(e).strip()
            reasons[_key_of(e)] += 1


@fuzz(150)
@given(scenario_files(BASE))
def test_a_scenario_file_loads_or_is_refused_naming_the_file(tmp_path_factory, data):
    scenario_file_property(tmp_path_factory.mktemp("s"), data, Counter())


def scenario_table_property(table: dict, reasons: Counter) -> None:
    try:
        scenario_from_dict(table, source="fuzzed")
    except ScenarioError as e:
        assert str(e).startswith("fuzzed: ")
        reasons[_key_of(e)] += 1


@fuzz(150)
@given(scenario_tables(BASE))
def test_a_scenario_table_is_validated_or_refused_with_a_key(table):
    scenario_table_property(table, Counter())
