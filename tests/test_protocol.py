"""The messages on the wire: round trips are exact, garbage is always a ProtocolError.

Keys and the drop counter: tests/test_protocol_keys.py; the pinned bytes: test_wire_bytes.py.
"""

from __future__ import annotations

import copy
import json
import math
import struct
from dataclasses import dataclass, fields, is_dataclass, replace

import msgpack
import numpy as np
import pytest
import zenoh

from hmpcc.contract import protocol as p
from hmpcc.contract import wire
from hmpcc.contract.messages import Command, RobotSpec, SensedView, SolverStats
from hmpcc.contract.scenario import ControllerConfig

# values that a lossy float path would change: signed zero, subnormals, extremes, non-dyadics
TRICKY = np.array(
    [
        0.0,
        -0.0,
        5e-324,
        2.2250738585072014e-308,
        1.7976931348623157e308,
        -1e300,
        math.pi,
        1.0 / 3.0,
        0.1,
    ]
)


def _floats(rng, shape):
    a = rng.normal(size=shape) * 10.0 ** rng.integers(-8, 8, size=shape)
    flat = a.reshape(-1)
    flat[: min(len(flat), len(TRICKY))] = TRICKY[: len(flat)]
    return a


def _spec(rng) -> RobotSpec:
    return RobotSpec(
        dt=0.1,
        boundary=np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]),
        density_weights=np.array([0.6, 0.4]),
        density_means=_floats(rng, (2, 2)),
        density_covs=np.array([[[1.0, 0.1], [0.1, 1.0]], [[0.5, 0.0], [0.0, 0.5]]]),
        dynamics="unicycle",
        sensing_range=5.0,
        radius=0.1,
        u_min=np.array([-1.0, -2.0]),
        u_max=np.array([1.0, 2.0]),
        v_max=1.5,
        controller=ControllerConfig(horizon=12, alpha=0.05, robot_avoidance="none", late_ticks=4),
    )


def _messages():
    """(name, message) for every message type, with empty and full variants."""
    rng = np.random.default_rng(7)
    spec = _spec(rng)
    full_view = SensedView(
        robot=3,
        step=41,
        t=4.1,
        state=_floats(rng, (4,)),
        neighbor_ids=np.array([0, 5]),
        neighbors=_floats(rng, (2, 2)),
        human_ids=np.array([2, 9, 11]),
        humans=_floats(rng, (3, 2)),
        obstacle_ids=np.array([4, 7]),
        obstacles=(_floats(rng, (4, 2)), _floats(rng, (3, 2))),
        circles=np.array([[7.0, 7.0, 0.3]]),
    )
    empty_view = SensedView(
        robot=0,
        step=0,
        t=0.0,
        state=np.array([1.0, 2.0, -0.0]),
        neighbor_ids=np.zeros(0, int),
        neighbors=np.zeros((0, 2)),
        human_ids=np.zeros(0, int),
        humans=np.zeros((0, 2)),
        obstacle_ids=np.zeros(0, int),
        obstacles=(),
        circles=np.zeros((0, 3)),
    )
    stats = SolverStats(
        status="solved",
        iterations=3,
        qp_iterations=57,
        solve_ms=2.5,
        slack=0.0,
        fallback=False,
        timings={"cell": 0.3, "qp": 1.25},
    )
    full_cmd = Command(
        robot=3,
        step=41,
        u=_floats(rng, (2,)),
        plan=_floats(rng, (10, 2)),
        prediction_ids=np.array([2, 9]),
        prediction_means=_floats(rng, (2, 10, 2)),
        prediction_covs=_floats(rng, (2, 10, 2, 2)),
        stats=stats,
    )
    baseline_cmd = Command(
        robot=1,
        step=0,
        u=np.array([0.0, -0.0]),
        plan=np.zeros((0, 2)),
        prediction_ids=np.zeros(0, int),
        prediction_means=np.zeros((0, 0, 2)),
        prediction_covs=np.zeros((0, 0, 2, 2)),
        stats=SolverStats(status="closed_form", fallback=True),
    )
    state = p.WorldState(
        step=12,
        t=1.2,
        robot_ids=np.array([0, 1, 4]),
        robot_states=_floats(rng, (3, 4)),
        human_ids=np.array([0, 1]),
        humans=_floats(rng, (2, 2)),
        human_headings=np.array([math.pi, -0.5]),
        solve_ms=np.array([1.25, -1.0, 3.5]),
    )
    empty_state = p.WorldState(
        step=0,
        t=0.0,
        robot_ids=np.zeros(0, int),
        robot_states=np.zeros((0, 3)),
        human_ids=np.zeros(0, int),
        humans=np.zeros((0, 2)),
        human_headings=np.zeros(0),
        solve_ms=np.zeros(0),
    )
    metrics = p.Metrics(
        step=12,
        t=1.2,
        H=-3.25,
        E=0.875,
        Hr=-4.0,
        min_robot_robot=0.5,
        min_robot_human=0.31,
        min_robot_obstacle=0.05,
        success=False,
        safe=False,
        failures=(p.FailureRecord(3, 1, "obstacle", -1), p.FailureRecord(7, 2, "human", 4)),
    )
    return [
        ("sense", full_view),
        ("sense_empty", empty_view),
        ("cmd", full_cmd),
        ("cmd_baseline", baseline_cmd),
        ("map", spec),
        ("join_request_any", p.JoinRequest(at=None, host="")),
        ("join_request_xy", p.JoinRequest(at=np.array([1.5, 2.5]), host="host-a")),
        ("join_request_pose", p.JoinRequest(at=np.array([1.5, 2.5, -0.0]), host="b")),
        ("join_reply", p.JoinReply(robot=6, state=_floats(rng, (3,)), spec=spec)),
        ("error", p.ErrorReply("no free pose within 100 tries")),
        ("state", state),
        ("state_empty", empty_state),
        ("metrics", metrics),
        ("metrics_start", p.Metrics(step=0, t=0.0, H=0.0, E=0.0)),
        ("control_kill", p.Control("kill", robot=4)),
        ("control_leave", p.Control("leave")),
        ("control_stop", p.Control("stop")),
    ]


MESSAGES = _messages()
DECODERS = {
    SensedView: p.decode_sense,
    Command: p.decode_command,
    RobotSpec: p.decode_robot_spec,
    p.JoinRequest: p.decode_join_request,
    p.JoinReply: p.decode_join_reply,
    p.ErrorReply: p.decode_error,
    p.WorldState: p.decode_world_state,
    p.Metrics: p.decode_metrics,
    p.Control: p.decode_control,
}
ALL_DECODERS = [*DECODERS.values(), p.decode]
K = p.keys("t1")
KEY_OF = {  # a key each message type travels on
    SensedView: K.sense(3),
    Command: K.cmd(3),
    RobotSpec: K.map,
    p.JoinRequest: K.join,
    p.JoinReply: K.join,
    p.ErrorReply: K.join,
    p.WorldState: K.state,
    p.Metrics: K.metrics,
    p.Control: K.world_control,
}


def assert_same(a, b, path="msg"):
    """Equal values, same types; arrays float64/int64 of the same shape and identical bits."""
    assert type(a) is type(b), f"{path}: {type(a).__name__} vs {type(b).__name__}"
    if is_dataclass(a):
        for f in fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.dtype in (np.float64, np.int64), f"{path}: {b.dtype}"
        assert a.shape == b.shape, f"{path}: shape {a.shape} vs {b.shape}"
        assert a.tobytes() == b.tobytes(), f"{path}: bits differ"
    elif isinstance(a, float):
        assert struct.pack("<d", a) == struct.pack("<d", b), f"{path}: {a!r} vs {b!r}"
    elif isinstance(a, tuple | list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            assert_same(a[k], b[k], f"{path}[{k!r}]")
    else:
        assert a == b, f"{path}: {a!r} vs {b!r}"


def _canonical(msg):
    """The message as the decoder builds it (ids as int64, shapes as given)."""
    return p.decode(p.encode(msg))


# -- round trips -------------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "msg"), MESSAGES, ids=[n for n, _ in MESSAGES])
def test_round_trip_is_exact(name, msg):
    payload = p.encode(msg)
    assert isinstance(payload, bytes)
    back = DECODERS[type(msg)](payload)
    assert_same(msg, back)
    assert_same(msg, p.decode(payload))  # the generic decoder agrees
    assert p.encode(back) == payload  # and re-encodes byte for byte
    for variant in (bytearray(payload), memoryview(payload), zenoh.ZBytes(payload)):
        assert_same(msg, DECODERS[type(msg)](variant))


def test_round_trip_keeps_tricky_float_bits():
    view = dict(MESSAGES)["sense"]
    back = p.decode_sense(p.encode_sense(view))
    bits = back.state.view(np.uint64)
    assert bits[1] == np.uint64(1) << np.uint64(63)  # -0.0 keeps its sign
    assert back.state[2] == 5e-324 and back.state[2] > 0.0  # the smallest subnormal survives
    big = back.obstacles[0].reshape(-1)
    assert big[0] == 0.0 and big[4] == 1.7976931348623157e308


def test_decoded_arrays_are_native_and_writeable():
    cmd = p.decode_command(p.encode_command(dict(MESSAGES)["cmd"]))
    for a in (cmd.u, cmd.plan, cmd.prediction_covs, cmd.prediction_ids):
        assert a.dtype.isnative and a.flags.writeable and a.flags.c_contiguous
    assert cmd.prediction_means.shape == (2, 10, 2) and cmd.prediction_covs.shape == (2, 10, 2, 2)


def test_encoders_accept_numpy_scalars_and_lists():
    spec = dict(MESSAGES)["map"]
    ctrl = replace(spec.controller, horizon=np.int64(12), alpha=np.float64(0.2))
    spec2 = RobotSpec(
        **{f.name: getattr(spec, f.name) for f in fields(spec)}
        | {"controller": ctrl, "dt": np.float64(0.1)}
    )
    back = p.decode_robot_spec(p.encode_robot_spec(spec2))
    assert back.controller.horizon == 12 and type(back.controller.horizon) is int
    assert back.controller.alpha == 0.2 and back.dt == 0.1
    view = p.decode_sense(
        p.encode_sense(
            SensedView(
                robot=np.int64(2),
                step=1,
                t=0.1,
                state=[1, 2],
                neighbor_ids=[4],
                neighbors=[[1, 1]],
                human_ids=[],
                humans=[],
                obstacle_ids=[],
                obstacles=(),
                circles=[],
            )
        )
    )
    assert view.robot == 2 and view.neighbors.shape == (1, 2) and view.humans.shape == (0, 2)
    assert view.state.dtype == np.float64 and view.circles.shape == (0, 3)
    with pytest.raises(ValueError, match="ids must be integers"):
        p.encode_sense(
            SensedView(
                robot=0,
                step=0,
                t=0.0,
                state=[1.0, 2.0],
                neighbor_ids=[1.5],
                neighbors=[[0, 0]],
                human_ids=[],
                humans=[],
                obstacle_ids=[],
                obstacles=(),
                circles=[],
            )
        )
    with pytest.raises(ValueError, match="not a protocol message"):
        p.encode({"op": "kill"})


# -- garbage -----------------------------------------------------------------------------------


def _all_decoders_reject(payload, *, allow_valid=False):
    """Every decoder either raises ProtocolError or (allow_valid) returns a valid message."""
    ok = 0
    for decode in ALL_DECODERS:
        try:
            decode(payload)
            ok += 1
        except p.ProtocolError:
            pass
    for key in (K.sense(1), K.cmd(1), K.join, K.map, K.state, K.metrics, K.world_control):
        try:
            p.decode_any(key, payload)
            ok += 1
        except p.ProtocolError:
            pass
    if not allow_valid:
        assert ok == 0, f"accepted garbage {payload[:40]!r}"
    return ok


def test_random_bytes_are_rejected_with_protocol_error_only():
    rng = np.random.default_rng(0)
    unpackable = 0
    for i in range(10_000):
        n = int(rng.integers(0, 120))
        payload = rng.integers(0, 256, size=n, dtype=np.uint8).tobytes()
        if i % 2:  # half start like a small map, to reach the field checks more often
            payload = bytes([0x80 | int(rng.integers(1, 16))]) + payload
        try:
            msgpack.unpackb(payload, raw=False, strict_map_key=False)
            unpackable += 1
        except Exception:
            pass
        _all_decoders_reject(payload)
    assert unpackable > 10  # some garbage was valid msgpack, so the validation path was hit


def test_random_msgpack_values_are_rejected():
    rng = np.random.default_rng(1)
    atoms = [None, True, 0, -1, 2**64 - 1, 1.5, math.nan, "x", b"\x00" * 8, [], {}]

    def value(depth=0):
        if depth > 3 or rng.random() < 0.4:
            return atoms[int(rng.integers(len(atoms)))]
        if rng.random() < 0.5:
            return [value(depth + 1) for _ in range(int(rng.integers(0, 4)))]
        names = ["v", "type", "robot", "step", "t", "state", "dtype", "shape", "data", "u", "op"]
        return {
            names[int(rng.integers(len(names)))]: value(depth + 1)
            for _ in range(int(rng.integers(0, 5)))
        }

    for _ in range(2000):
        m = value()
        if isinstance(m, dict):
            m.update({"v": p.SCHEMA_VERSION, "type": str(rng.choice(list(p.MESSAGE_TYPES)))})
        _all_decoders_reject(msgpack.packb(m, use_bin_type=True))


def _mutations(m, path=()):
    """(description, mutated map, must_reject) for every field of a decoded message map."""
    for name, value in m.items():
        here = (*path, name)
        where = "/".join(map(str, here))
        top_level_header = not path and name in ("v", "type")
        if not top_level_header:  # a nullable field (Control.robot, at) is present as nil
            yield f"missing {where}", _without(m, name), True
        if isinstance(value, dict) and set(value) == {"dtype", "shape", "data"}:
            yield from _array_mutations(m, name, value, where)
        elif isinstance(value, dict) and name in ("stats", "spec"):
            for desc, sub, must in _mutations(value, here):
                yield desc, {**m, name: sub}, must
        elif isinstance(value, list) and value and isinstance(value[0], dict):  # obstacles
            yield from _array_mutations(
                m, name, value[0], where, wrap=lambda x, v=value: [x, *v[1:]]
            )
        elif isinstance(value, float):
            yield f"nan {where}", {**m, name: math.nan}, True
            yield f"-inf {where}", {**m, name: -math.inf}, True
            yield f"str {where}", {**m, name: "1.0"}, True
        elif isinstance(value, bool):
            yield f"int for bool {where}", {**m, name: int(value)}, True
        elif isinstance(value, int) and not top_level_header:
            yield f"negative {where}", {**m, name: -1}, name not in ("other",)
            yield f"float for int {where}", {**m, name: float(value)}, True
            yield f"bool for int {where}", {**m, name: True}, True
            yield f"huge {where}", {**m, name: 2**64 - 1}, True
        elif isinstance(value, str) and not top_level_header:
            yield f"bytes for str {where}", {**m, name: value.encode()}, True
        for junk in (None, [], {}, b"", "x"):
            yield f"{junk!r} for {where}", {**m, name: junk}, False  # may be valid (at=None)
    if not path:
        yield "unknown field", {**m, "extra": 1}, True
        for v in (0, p.SCHEMA_VERSION + 1, "1", float(p.SCHEMA_VERSION), True, None):
            yield f"version {v!r}", {**m, "v": v}, True
        for t in ("", "Sense", "nope", 1, None):
            yield f"type {t!r}", {**m, "type": t}, True


def _without(m, name):
    return {k: v for k, v in m.items() if k != name}


FREE_LAST_AXIS = ("state", "u", "at", "robot_states")


def _array_mutations(m, name, arr, where, wrap=lambda x: x):
    shape, data = arr["shape"], arr["data"]
    if arr["dtype"] == "<f8" and data:
        for bad in (math.nan, math.inf, -math.inf):
            raw = bytearray(data)
            raw[-8:] = struct.pack("<d", bad)
            yield f"{bad} in {where}", {**m, name: wrap({**arr, "data": bytes(raw)})}, True
    other = "<i8" if arr["dtype"] == "<f8" else "<f8"
    yield f"dtype {where}", {**m, name: wrap({**arr, "dtype": other})}, True
    yield f"short data {where}", {**m, name: wrap({**arr, "data": data[:-1] + b""})}, bool(data)
    yield f"extra axis {where}", {**m, name: wrap({**arr, "shape": [*shape, 1]})}, True
    yield f"lost axis {where}", {**m, name: wrap({**arr, "shape": shape[:-1]})}, True
    # one more column: valid only where the last axis is free (state, u, at, robot_states)
    wider = [*shape[:-1], shape[-1] + 1]
    grown = {**arr, "shape": wider, "data": data + b"\0" * 8 * math.prod(shape[:-1])}
    yield f"wider {where}", {**m, name: wrap(grown)}, name not in FREE_LAST_AXIS
    yield (
        f"list for array {where}",
        {**m, name: wrap(np.frombuffer(data, arr["dtype"]).tolist())},
        True,
    )
    yield f"no shape {where}", {**m, name: wrap(_without(arr, "shape"))}, True


@pytest.mark.parametrize(("name", "msg"), MESSAGES, ids=[n for n, _ in MESSAGES])
def test_mutated_messages_are_rejected(name, msg):
    payload = p.encode(msg)
    decode = DECODERS[type(msg)]
    m = msgpack.unpackb(payload, raw=False)
    checked = 0
    for desc, mutated, must_reject in _mutations(copy.deepcopy(m)):
        blob = msgpack.packb(mutated, use_bin_type=True)
        try:
            decode(blob)
            accepted = True
        except p.ProtocolError as e:
            accepted = False
            assert e.reason and isinstance(e.reason, str)
        assert not (must_reject and accepted), f"{name}: accepted {desc}"
        checked += must_reject
    assert checked >= 8
    # every strict prefix is invalid, and so is trailing junk
    for n in range(len(payload)):
        with pytest.raises(p.ProtocolError):
            decode(payload[:n])
    with pytest.raises(p.ProtocolError):
        decode(payload + b"\x00")
    # single-byte corruption: rejected or still a valid message, never another exception
    rng = np.random.default_rng(len(payload))
    for _ in range(300):
        raw = bytearray(payload)
        raw[int(rng.integers(len(raw)))] = int(rng.integers(256))
        try:
            decode(bytes(raw))
        except p.ProtocolError:
            pass


def test_nan_input_command_is_rejected_with_reason():
    cmd = dict(MESSAGES)["cmd"]
    bad = Command(
        **{f.name: getattr(cmd, f.name) for f in fields(cmd)} | {"u": np.array([math.nan, 0.0])}
    )
    with pytest.raises(p.ProtocolError) as e:
        p.decode_command(p.encode_command(bad))
    assert e.value.reason == "cmd.u: not finite"


def test_semantic_checks():
    view = dict(MESSAGES)["sense"]
    cases = {
        "neighbors rows": SensedView(**_fields(view) | {"neighbors": np.zeros((3, 2))}),
        "duplicate ids": SensedView(**_fields(view) | {"human_ids": np.array([2, 2, 3])}),
        "negative id": SensedView(**_fields(view) | {"neighbor_ids": np.array([-1, 5])}),
        "circle radius": SensedView(**_fields(view) | {"circles": np.array([[1, 1, 0.0]])}),
        "two-vertex obstacle": SensedView(
            **_fields(view) | {"obstacles": (np.zeros((2, 2)), np.zeros((3, 2)))}
        ),
        "empty state": SensedView(**_fields(view) | {"state": np.zeros(0)}),
    }
    for what, bad in cases.items():
        with pytest.raises(p.ProtocolError):
            p.decode_sense(p.encode_sense(bad))
            pytest.fail(what)
    spec = dict(MESSAGES)["map"]
    for change in (
        {"u_min": np.array([2.0, 0.0])},
        {"dt": 0.0},
        {"radius": -1.0},
        {"density_weights": np.array([0.5, -0.5])},
        {"boundary": np.zeros((2, 2))},
    ):
        with pytest.raises(p.ProtocolError):
            p.decode_robot_spec(p.encode_robot_spec(RobotSpec(**_fields(spec) | change)))
    with pytest.raises(p.ProtocolError):
        p.decode_join_request(p.encode_join_request(p.JoinRequest(at=np.zeros(4))))
    with pytest.raises(p.ProtocolError, match="kill needs a robot"):
        p.decode_control(p.encode_control(p.Control("kill")))
    with pytest.raises(p.ProtocolError, match="unknown value"):
        p.decode_control(p.encode_control(p.Control("explode")))
    # +inf is a legal running minimum (nothing measured yet), NaN is not
    m = p.decode_metrics(p.encode_metrics(p.Metrics(step=0, t=0.0, H=0.0, E=0.0)))
    assert m.min_robot_human == math.inf
    with pytest.raises(p.ProtocolError):
        p.decode_metrics(p.encode_metrics(p.Metrics(step=0, t=0.0, H=math.nan, E=0.0)))
    with pytest.raises(p.ProtocolError):
        p.decode_metrics(
            p.encode_metrics(
                p.Metrics(step=0, t=0.0, H=0.0, E=0.0, failures=(p.FailureRecord(0, 1, "meteor"),))
            )
        )


def test_the_map_controller_is_checked_by_the_scenario_rules():
    spec = dict(MESSAGES)["map"]
    m = msgpack.unpackb(p.encode(spec), raw=False)
    assert list(m["controller"]) == [f.name for f in fields(ControllerConfig)]  # every field
    for change, reason in (
        ({"horizon": 0}, "map.controller: invalid"),  # the scenario's rule: horizon >= 1
        ({"alpha": 1.0}, "map.controller: invalid"),
        ({"kind": "pid"}, "map.controller: invalid"),
        ({"x": 1}, "map.controller: invalid"),  # no unknown key
        ({"horizon": 1.5}, "map.controller: invalid"),
        ({"alpha": math.nan}, "map.controller: not finite"),
        ({"x": [1, 2]}, "map.controller: wrong type"),
    ):
        bad = {**m, "controller": {**m["controller"], **change}}
        with pytest.raises(p.ProtocolError) as e:
            p.decode_robot_spec(msgpack.packb(bad, use_bin_type=True))
        assert e.value.reason == reason, change
    missing = {**m, "controller": {k: v for k, v in m["controller"].items() if k != "gain"}}
    with pytest.raises(p.ProtocolError, match="controller.gain: missing"):  # every field given
        p.decode_robot_spec(msgpack.packb(missing, use_bin_type=True))
    back = p.decode_robot_spec(p.encode(spec))
    assert back.controller == spec.controller and type(back.controller) is ControllerConfig


def test_every_field_declares_its_wire_kind_and_lives_in_messages():
    classes = {*p.MESSAGE_TYPES.values(), SolverStats, p.Failure}
    for cls in classes:
        assert cls.__module__ == "hmpcc.contract.messages", cls  # one place per message class
        assert [name for name, _ in wire.schema(cls)] == [f.name for f in fields(cls)]
    assert p.MESSAGE_TYPES == {msgpack.unpackb(p.encode(m))["type"]: type(m) for _, m in MESSAGES}
    assert p.FailureRecord is p.Failure  # the former name still works


def test_an_undeclared_field_is_refused():
    @dataclass(frozen=True)
    class Loose:
        x: int

    with pytest.raises(TypeError, match="Loose.x declares no wire kind"):
        wire.schema(Loose)


def test_shape_rules_follow_earlier_fields():
    cmd = dict(MESSAGES)["cmd"]
    m = msgpack.unpackb(p.encode(cmd), raw=False)
    # the covariances' second axis must match the means' (T = 10), not just any length
    short = _fields(cmd) | {"prediction_covs": np.zeros((2, 9, 2, 2))}
    with pytest.raises(p.ProtocolError) as e:
        p.decode_command(p.encode(Command(**short)))
    assert e.value.reason == "cmd.prediction_covs: wrong shape"
    # a nested message reports its path
    with pytest.raises(p.ProtocolError) as e:
        p.decode_command(msgpack.packb({**m, "stats": {**m["stats"], "slack": -1.0}}))
    assert e.value.reason == "cmd.stats.slack: out of range"
    with pytest.raises(p.ProtocolError) as e:
        p.decode_command(msgpack.packb({**m, "stats": [1]}))
    assert e.value.reason == "cmd.stats: not a map"
    state = p.WorldState(
        step=0,
        t=0.0,
        robot_ids=[3, 1],
        robot_states=np.zeros((2, 3)),
        human_ids=[],
        humans=[],
        human_headings=[],
    )
    back = p.decode_world_state(p.encode(state))  # solve_ms=None travels as -1 per robot
    assert back.solve_ms.tolist() == [-1.0, -1.0] and back.humans.shape == (0, 2)
    with pytest.raises(ValueError, match="WorldState.robot_states: expected an array with 2"):
        p.encode(replace(state, robot_states=np.zeros(3)))
    with pytest.raises(ValueError, match="expected SensedView, got Command"):
        p.encode_sense(cmd)


def _fields(obj):
    return {f.name: getattr(obj, f.name) for f in fields(obj)}


def test_wrong_message_type_for_the_decoder():
    payload = p.encode(dict(MESSAGES)["cmd"])
    with pytest.raises(p.ProtocolError) as e:
        p.decode_sense(payload)
    assert e.value.reason == "wrong message type"
    assert isinstance(p.decode_join_reply(p.encode(p.ErrorReply("full"))), p.ErrorReply)
    for not_bytes in ("a string", 17, None, 1.5, [1, 2]):
        with pytest.raises(p.ProtocolError, match="payload is not bytes"):
            p.decode_command(not_bytes)


# -- decode_any --------------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "msg"), MESSAGES, ids=[n for n, _ in MESSAGES])
def test_decode_any_is_readable(name, msg):
    kind, d = p.decode_any(KEY_OF[type(msg)], p.encode(msg))
    assert kind == msgpack.unpackb(p.encode(msg))["type"]
    line = json.dumps(d)  # plain values only
    assert "\n" not in line
    assert json.loads(line.replace("Infinity", "1e999")) == json.loads(
        json.dumps(p.readable(_canonical(msg))).replace("Infinity", "1e999")
    )
    if isinstance(msg, Command):
        assert d["u"] == msg.u.tolist() and d["stats"]["qp_iterations"] == msg.stats.qp_iterations


def test_decode_any_checks_the_key():
    assert p.decode_any(K.alive_robot(3), b"") == ("alive", {"robot": 3})
    assert p.decode_any(K.alive_world, b"") == ("alive", {"world": True})
    with pytest.raises(p.ProtocolError, match="wrong message type"):
        p.decode_any(K.cmd(1), p.encode(dict(MESSAGES)["sense"]))
    with pytest.raises(p.ProtocolError, match="unknown key"):
        p.decode_any("hmpcc/t1/robot/1/secret", p.encode(dict(MESSAGES)["sense"]))
    assert p.decode_any(K.robot_control(2), p.encode(p.Control("leave")))[1] == {
        "op": "leave",
        "robot": None,
    }
