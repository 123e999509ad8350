"""Hypothesis strategies for fuzzing what the processes receive (tests/test_fuzz.py, and the
longer benchmarks/fuzz_nodes.py): payloads for every decoder, messages that decode but may not
fit their receiver, and scenario files and tables.

The values lean to the edges on purpose: steps 0, 2^62 and 10^12, empty and oversized arrays,
self-intersecting and degenerate polygons, neighbours on top of the robot, coordinates far out.
"""

from __future__ import annotations

import math

import msgpack
import numpy as np
import tomli_w
from hypothesis import strategies as st

from hmpcc.contract import protocol as proto
from hmpcc.contract.messages import Command, SensedView, SolverStats

STEPS = st.one_of(st.integers(0, 50), st.sampled_from([10**12, 2**62, 2**63 - 1]),
                  st.integers(0, 2**63 - 1))
EDGE_FLOATS = [0.0, -0.0, 1e-300, 5e-324, 1e300, -1e300, 1.7976931348623157e308, math.pi]
_PLAIN = st.floats(-20.0, 20.0, allow_nan=False)
COORD = st.one_of(_PLAIN, _PLAIN, _PLAIN, _PLAIN, _PLAIN, st.sampled_from(EDGE_FLOATS))
ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)


@st.composite
def points(draw, n_min=0, n_max=6, near=None) -> np.ndarray:
    """(n, 2) [m]: random points, some on top of `near` or very close to it."""
    n = draw(st.integers(n_min, n_max))
    rows = []
    for _ in range(n):
        if near is not None and draw(st.booleans()):
            d = draw(st.sampled_from([0.0, 1e-12, 1e-9, 1e-6, 1e-5, 1e-3, 0.05, 0.3]))
            rows.append([near[0] + d, near[1] - d])
        else:
            rows.append([draw(COORD), draw(COORD)])
    return np.array(rows, float).reshape(-1, 2)


@st.composite
def polygons(draw) -> np.ndarray:
    """(V, 2): convex pieces, self-intersecting bow ties, collinear and repeated vertices."""
    kind = draw(st.sampled_from(["convex", "bowtie", "collinear", "repeated", "random"]))
    cx, cy = draw(st.floats(-10, 10)), draw(st.floats(-10, 10))
    r = draw(st.sampled_from([1e-9, 0.01, 0.5, 3.0, 1e6]))
    if kind == "convex":
        k = draw(st.integers(3, 12))
        a = np.sort(np.array(draw(st.lists(st.floats(0, 2 * math.pi), min_size=k,
                                            max_size=k))))
        xy = np.stack([cx + r * np.cos(a), cy + r * np.sin(a)], axis=1)
    elif kind == "bowtie":
        xy = np.array([[cx, cy], [cx + r, cy + r], [cx + r, cy], [cx, cy + r]])
    elif kind == "collinear":
        xy = np.array([[cx, cy], [cx + r, cy], [cx + 2 * r, cy]])
    elif kind == "repeated":
        xy = np.array([[cx, cy], [cx, cy], [cx + r, cy], [cx, cy + r]])
    else:
        xy = draw(points(3, 8))
    return np.asarray(xy, float).reshape(-1, 2)


def _ids(n: int, draw) -> np.ndarray:
    return np.array(draw(st.lists(st.integers(0, 2**20), min_size=n, max_size=n, unique=True)),
                    dtype=int)


@st.composite
def views(draw, robot: int, nx: int) -> SensedView:
    """A SensedView that decodes; whether it fits robot `robot` (state size nx) is drawn."""
    state_n = draw(st.sampled_from([nx, nx, nx, 1, 2, 3, 4, 5]))
    state = np.array([draw(COORD) for _ in range(state_n)])
    p = state[:2] if state_n >= 2 else np.zeros(2)
    neighbors = draw(points(0, 6, near=p))
    humans = draw(points(0, 9, near=p))
    obstacles = tuple(draw(st.lists(polygons(), max_size=4)))
    circles = np.array([[draw(COORD), draw(COORD), draw(st.sampled_from([1e-9, 0.2, 2.0, 1e6]))]
                        for _ in range(draw(st.integers(0, 2)))]).reshape(-1, 3)
    return SensedView(
        robot=draw(st.sampled_from([robot, robot, robot, robot + 1, 0])),
        step=draw(STEPS), t=draw(st.floats(0, 1e9)), state=state,
        neighbor_ids=_ids(len(neighbors), draw), neighbors=neighbors,
        human_ids=_ids(len(humans), draw), humans=humans,
        obstacle_ids=_ids(len(obstacles), draw), obstacles=obstacles, circles=circles,
    )


@st.composite
def commands(draw, robots: list[int], step: int, nu: int) -> Command:
    """A Command that decodes; its robot, step and input size may not fit the world's run."""
    u = np.array([draw(COORD) for _ in range(draw(st.sampled_from([nu, nu, 1, 3, 8])))])
    T = draw(st.sampled_from([0, 1, 10, 201]))
    H = draw(st.integers(0, 3))
    return Command(
        robot=draw(st.sampled_from([*robots, 99, 2**40])),
        step=draw(st.one_of(st.just(step), st.just(step + 1), st.just(max(step - 1, 0)), STEPS)),
        u=u, plan=np.zeros((T, 2)), prediction_ids=_ids(H, draw),
        prediction_means=np.zeros((H, T, 2)), prediction_covs=np.zeros((H, T, 2, 2)),
        stats=SolverStats(solve_ms=draw(st.floats(0, 1e6)),
                          dropped=draw(st.dictionaries(st.text(max_size=30),
                                                       st.integers(0, 2**40), max_size=5))),
    )


def msgpack_values():
    """Any msgpack value, maps keyed like the protocol's fields more often than not."""
    names = st.sampled_from(["v", "type", "robot", "step", "t", "state", "u", "op", "dtype",
                             "shape", "data", "obstacles", "stats", "spec", "at", "host"])
    atoms = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), ANY_FLOAT,
                      st.text(max_size=20), st.binary(max_size=40))
    return st.recursive(atoms, lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(names | st.text(max_size=5), inner,
                                                     max_size=5)), max_leaves=20)


@st.composite
def payloads(draw, valid: list[bytes]) -> bytes:
    """Bytes for a decoder: garbage, msgpack of any value with a protocol header, or a valid
    message with bytes flipped, cut or appended."""
    kind = draw(st.sampled_from(["bytes", "value", "mutated"]))
    if kind == "bytes":
        return draw(st.binary(max_size=300))
    if kind == "value":
        v = draw(msgpack_values())
        if isinstance(v, dict) and draw(st.booleans()):
            v = {**v, "v": proto.SCHEMA_VERSION, "type": draw(st.sampled_from(
                list(proto.MESSAGE_TYPES)))}
        return msgpack.packb(v, use_bin_type=True)
    raw = bytearray(draw(st.sampled_from(valid)))
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["flip", "cut", "append"]))
        if op == "flip" and raw:
            raw[draw(st.integers(0, len(raw) - 1))] = draw(st.integers(0, 255))
        elif op == "cut" and raw:
            del raw[draw(st.integers(0, len(raw) - 1)):]
        else:
            raw += draw(st.binary(min_size=1, max_size=8))
    return bytes(raw)


# -- scenarios -------------------------------------------------------------------------------

_LEAVES = st.one_of(
    st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True),
    st.sampled_from([0, 1, -1, 10**6, 10**9, 2**63, 1e-300, 1e308, "", "x", "unicycle"]),
    st.lists(st.floats(-1e9, 1e9), max_size=4),
    st.lists(st.lists(st.floats(-20, 20), min_size=2, max_size=3), max_size=5),
    st.dictionaries(st.text(max_size=8), st.integers(), max_size=2),
)


@st.composite
def scenario_tables(draw, base: dict) -> dict:
    """A TOML-shaped scenario: `base` with a few values (or keys) replaced by odd ones."""
    d = _copy(base)
    for _ in range(draw(st.integers(1, 3))):
        path = _leaf_paths(d)
        if not path:
            break
        where = draw(st.sampled_from(path))
        holder = d
        for k in where[:-1]:
            holder = holder[k]
        key = where[-1]
        if draw(st.integers(0, 9)) == 0 and isinstance(holder, dict):
            key = draw(st.text(min_size=1, max_size=8))
        holder[key] = draw(_LEAVES)
    return d


def _copy(v):
    if isinstance(v, dict):
        return {k: _copy(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_copy(x) for x in v]
    return v


def _leaf_paths(d, prefix=()) -> list[tuple]:
    out = []
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else ()
    for k, v in items:
        out.append((*prefix, k))
        if isinstance(v, dict | list):
            out += _leaf_paths(v, (*prefix, k))
    return out


@st.composite
def scenario_files(draw, base: dict) -> bytes:
    """The bytes of a scenario file: a fuzzed table written as TOML, or TOML text with bytes
    changed (invalid UTF-8 included)."""
    table = draw(scenario_tables(base))
    try:
        text = tomli_w.dumps(table).encode()
    except (TypeError, ValueError):  # None or a non-str key: not writable as TOML
        text = tomli_w.dumps(base).encode()
    if draw(st.booleans()):
        raw = bytearray(text)
        for _ in range(draw(st.integers(1, 5))):
            i = draw(st.integers(0, max(len(raw) - 1, 0)))
            raw[i:i + 1] = draw(st.sampled_from([b"\xff", b"\xc3", b"[", b"]", b"=", b'"', b"\n",
                                                 b"9" * 30, b"", b"\x00"]))
        text = bytes(raw)
    return text


# -- the receivers, built as the processes build them -----------------------------------------


class WorldHarness:
    """A `WorldNode` on a real peer session (listening on loopback, connected to nothing), its
    scenario's team joined through the node's own handlers (join reply, liveliness token)."""

    def __init__(self, session, scenario, out, run_id: str = "fuzz"):
        from world.node import WorldNode

        self.node = node = WorldNode(session, scenario, out, run_id, record_plans=True)
        self.keys = node.keys
        for _ in range(scenario.robots.count):
            reply = proto.decode_join_reply(node.on_join(proto.encode(proto.JoinRequest())))
            node.on_alive(self.keys.alive_robot(reply.robot), True)
        node.handle_events()
        assert node.members.start_if_complete()
        node.rec.record_state()
        self.robots = sorted(node.sim.robots)

    def lockstep_step(self) -> dict[int, Command]:
        """What the world's loop does with the commands queued so far: take those that fit,
        record, advance, record the new state; the commands it applied."""
        node = self.node
        taken: dict[int, Command] = {}
        node.handle_events(taken)
        node.rec.record_commands(node.sim.step, taken)
        node.sim.advance({r: c.u for r, c in taken.items()})
        node.drop_silent_robots()
        node.rec.record_state()
        return taken


def robot_node(scenario, robot: int = 0):
    """A `agents.node.RobotNode` built from the world's map of `scenario`, as on joining."""
    from agents.node import RobotNode
    from world.sim import Simulation

    return RobotNode(robot, Simulation(scenario).spec())


def is_crash(payload: bytes) -> bool:
    """A valid `crash` control: a robot that gets one kills itself (by design); skip it."""
    try:
        return proto.decode_control(payload).op == "crash"
    except proto.ProtocolError:
        return False
