"""The one contract between processes: key expressions and msgpack messages (DESIGN §2).

Every key lives under ``hmpcc/<run>/`` (see `Keys`).  Every message is a msgpack map
``{"v": SCHEMA_VERSION, "type": <message type>, <fields>...}``; the field names are those of the
dataclass it carries.  Arrays travel as maps ``{"dtype": "<f8" | "<i8", "shape": [...],
"data": <raw little-endian bytes>}``: float64 values arrive bit-identical (-0.0, subnormals
included) and an empty array keeps its shape, e.g. no neighbours is a (0, 2) array.

Decoding validates everything (version, type, every field's presence and type, array dtypes and
shapes, finiteness, id ranges, no unknown fields) and raises `ProtocolError` with a short
`reason` (bounded set, for counting) and a `detail`; it never raises anything else, whatever the
bytes.  Encoders trust their (typed) input and only coerce numpy scalars to plain Python values.

This is the only module that imports msgpack.

Examples
--------
>>> k = keys("demo")
>>> k.sense(3)
'hmpcc/demo/robot/3/sense'
>>> parse_robot_id(k.alive_robot(3))
3
>>> decode_control(encode_control(Control("kill", robot=3)))
Control(op='kill', robot=3)
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

from hmpcc.contract.messages import Command, Failure, RobotSpec, SensedView, SolverStats
from hmpcc.contract.scenario import ScenarioError, controller_from_dict

SCHEMA_VERSION = 2

ROOT = "hmpcc"
DEFAULT_RUN = "default"
_RUN_RE = re.compile(r"[A-Za-z0-9_.-]{1,64}")
_MAX_INT = 2**63 - 1
_MAX_DIM = 1_000_000  # no array axis is longer (a forged shape never reaches numpy)
_MAX_STR = 4096  # [characters]

# kill: the world drops `robot`; leave: a robot exits by itself; stop: the world ends the run
CONTROL_OPS = ("kill", "leave", "crash", "stop")


class ProtocolError(ValueError):
    """A payload that is not a valid message.

    ``reason`` is short and drawn from a bounded set (``"cmd.u: not finite"``), fit for counting;
    ``detail`` says what was found.
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason} ({detail})" if detail else reason)


# -- key expressions ---------------------------------------------------------------------------


def _check_id(robot: int) -> int:
    if isinstance(robot, bool) or not isinstance(robot, int | np.integer) or robot < 0:
        raise ValueError(f"a robot id is an int >= 0, got {robot!r}")
    return int(robot)


@dataclass(frozen=True, slots=True)
class Keys:
    """The key expressions of one run; ``run`` is ``[A-Za-z0-9_.-]{1,64}``."""

    run: str = DEFAULT_RUN

    def __post_init__(self) -> None:
        if not isinstance(self.run, str) or not _RUN_RE.fullmatch(self.run):
            raise ValueError(f"run id must match [A-Za-z0-9_.-]{{1,64}}, got {self.run!r}")

    @property
    def prefix(self) -> str:
        return f"{ROOT}/{self.run}"

    @property
    def all(self) -> str:
        """Every key of the run (for echo and recorders)."""
        return f"{self.prefix}/**"

    def sense(self, robot: int) -> str:
        """world → robot: `SensedView`."""
        return f"{self.prefix}/robot/{_check_id(robot)}/sense"

    def cmd(self, robot: int) -> str:
        """robot → world: `Command`."""
        return f"{self.prefix}/robot/{_check_id(robot)}/cmd"

    @property
    def cmd_any(self) -> str:
        """The world's subscription to every robot's command."""
        return f"{self.prefix}/robot/*/cmd"

    def robot_control(self, robot: int) -> str:
        """launcher → robot: `Control` ("leave")."""
        return f"{self.prefix}/robot/{_check_id(robot)}/control"

    @property
    def state(self) -> str:
        """world → anyone: `WorldState`."""
        return f"{self.prefix}/world/state"

    @property
    def metrics(self) -> str:
        """world → anyone: `Metrics`."""
        return f"{self.prefix}/world/metrics"

    @property
    def map(self) -> str:
        """Queryable of the world; the reply is a `RobotSpec` (or an `ErrorReply`)."""
        return f"{self.prefix}/world/map"

    @property
    def join(self) -> str:
        """Queryable of the world; query `JoinRequest`, reply `JoinReply` or `ErrorReply`."""
        return f"{self.prefix}/world/join"

    @property
    def world_control(self) -> str:
        """launcher → world: `Control` ("kill" a robot, "stop" the run)."""
        return f"{self.prefix}/world/control"

    def alive_robot(self, robot: int) -> str:
        """Liveliness token of a robot process."""
        return f"{self.prefix}/alive/robot/{_check_id(robot)}"

    @property
    def alive_robot_any(self) -> str:
        return f"{self.prefix}/alive/robot/*"

    @property
    def alive_world(self) -> str:
        """Liveliness token of the world process."""
        return f"{self.prefix}/alive/world"


def keys(run: str = DEFAULT_RUN) -> Keys:
    """The key expressions of run ``run`` (raises ValueError for an unusable run id)."""
    return Keys(run)


_ROBOT_LEAVES = {"sense": "sense", "cmd": "cmd", "control": "robot_control"}
_WORLD_LEAVES = {
    "state": "state",
    "metrics": "metrics",
    "map": "map",
    "join": "join",
    "control": "world_control",
}


def _parse_key(key: str, run: str | None) -> tuple[str, int | None] | None:
    parts = str(key).split("/")
    if len(parts) < 4 or parts[0] != ROOT or not _RUN_RE.fullmatch(parts[1]):
        return None
    if run is not None and parts[1] != run:
        return None
    rest = parts[2:]
    if len(rest) == 3 and rest[0] == "robot" and rest[2] in _ROBOT_LEAVES:
        rid = _parse_int(rest[1])
        return None if rid is None else (_ROBOT_LEAVES[rest[2]], rid)
    if len(rest) == 3 and rest[:2] == ["alive", "robot"]:
        rid = _parse_int(rest[2])
        return None if rid is None else ("alive_robot", rid)
    if len(rest) == 2 and rest[0] == "world" and rest[1] in _WORLD_LEAVES:
        return _WORLD_LEAVES[rest[1]], None
    if rest == ["alive", "world"]:
        return "alive_world", None
    return None


def _parse_int(text: str) -> int | None:
    # canonical decimal only: "07", "+7", " 7" and "٧" are not ids
    if not text.isascii() or not text.isdigit() or (len(text) > 1 and text[0] == "0"):
        return None
    value = int(text)
    return value if value <= _MAX_INT else None


def parse_robot_id(key: str, run: str | None = None) -> int | None:
    """The robot id in ``robot/<id>/{sense,cmd,control}`` or ``alive/robot/<id>``, else None.

    With ``run``, a key of another run gives None too.
    """
    parsed = _parse_key(key, run)
    return None if parsed is None else parsed[1]


def key_kind(key: str, run: str | None = None) -> str | None:
    """What a concrete key is: "sense", "cmd", "robot_control", "state", "metrics", "map",
    "join", "world_control", "alive_robot", "alive_world"; None for any other key."""
    parsed = _parse_key(key, run)
    return None if parsed is None else parsed[0]


# -- the small messages defined here -----------------------------------------------------------


@dataclass(frozen=True, slots=True)
class JoinRequest:
    """A robot asks the world for an id. ``at``: (2,) [m] or (3,) [m, m, rad], None = any."""

    at: np.ndarray | None = None
    host: str = ""


@dataclass(frozen=True, slots=True)
class JoinReply:
    """The world's answer: the robot's id, its initial state (nx,), and the map."""

    robot: int
    state: np.ndarray
    spec: RobotSpec


@dataclass(frozen=True, slots=True)
class ErrorReply:
    """A query the world refuses (e.g. no free pose), with a reason for humans."""

    error: str


@dataclass(frozen=True, slots=True)
class WorldState:
    """Ground truth after step ``step`` (for viewers, recorders, echo).

    robot_ids:       (N,) int
    robot_states:    (N, nx) [m, m/s, rad]
    human_ids:       (H,) int
    humans:          (H, 2) [m]
    human_headings:  (H,) [rad]
    """

    step: int
    t: float  # [s]
    robot_ids: np.ndarray
    robot_states: np.ndarray
    human_ids: np.ndarray
    humans: np.ndarray
    human_headings: np.ndarray
    solve_ms: np.ndarray | None = None  # (N,) [ms] each robot's last controller step, NaN: none


FailureRecord = Failure  # the name world/node.py knows


@dataclass(frozen=True, slots=True)
class Metrics:
    """Coverage at ``step`` and safety so far (DESIGN §7); distances are running minima [m],
    +inf while there was nothing to measure."""

    step: int
    t: float  # [s]
    H: float
    E: float
    Hr: float = 0.0
    min_robot_robot: float = math.inf  # [m]
    min_robot_human: float = math.inf  # [m]
    min_robot_obstacle: float = math.inf  # [m]
    success: bool = True
    safe: bool = True
    failures: tuple[Failure, ...] = ()


@dataclass(frozen=True, slots=True)
class Control:
    """A launcher request: "kill" (world drops ``robot``), "leave" (a robot exits), "crash" (a
    robot kills itself abruptly, as `kill --hard` across hosts), "stop" (the world ends the run)."""

    op: str
    robot: int | None = None


# -- array and scalar encoding -----------------------------------------------------------------

_F8 = "<f8"
_I8 = "<i8"


def _pack_array(values, dtype: str) -> dict:
    a = np.asarray(values)
    if dtype == _I8 and a.size and a.dtype.kind not in "iu":
        raise ValueError(f"ids must be integers, got dtype {a.dtype}")
    a = np.ascontiguousarray(a, dtype=dtype)
    return {"dtype": dtype, "shape": list(a.shape), "data": a.tobytes()}


def _plain(value):
    """numpy scalars to Python scalars (msgpack packs only the latter)."""
    return value.item() if isinstance(value, np.generic) else value


def _pack(message_type: str, fields: dict) -> bytes:
    return msgpack.packb({"v": SCHEMA_VERSION, "type": message_type, **fields}, use_bin_type=True)


# -- decoding and validation -------------------------------------------------------------------


class _Fields:
    """Typed access to the fields of one decoded map; `done` rejects the fields never read."""

    def __init__(self, m: Any, where: str) -> None:
        if not isinstance(m, dict):
            raise ProtocolError(f"{where}: not a map", type(m).__name__)
        self.m = m
        self.where = where
        self.seen: set[str] = set()

    def fail(self, name: str, problem: str, detail: str = "") -> ProtocolError:
        return ProtocolError(f"{self.where}.{name}: {problem}", detail)

    def raw(self, name: str, optional: bool = False):
        self.seen.add(name)
        if name not in self.m:
            if optional:
                return None
            raise self.fail(name, "missing")
        return self.m[name]

    def done(self) -> None:
        extra = set(self.m) - self.seen
        if extra:
            raise ProtocolError(f"{self.where}: unknown field", ", ".join(sorted(map(str, extra))))

    def integer(self, name: str, low: int = 0, optional: bool = False) -> int | None:
        x = self.raw(name, optional)
        if x is None and optional:
            return None
        if type(x) is not int:
            raise self.fail(name, "wrong type", f"expected int, got {type(x).__name__}")
        if not low <= x <= _MAX_INT:
            raise self.fail(name, "out of range", str(x))
        return x

    def number(
        self, name: str, low: float = -math.inf, allow_inf: bool = False, positive: bool = False
    ) -> float:
        x = self.raw(name)
        if type(x) not in (float, int):  # an int is a float the sender wrote as 0 or 1
            raise self.fail(name, "wrong type", f"expected float, got {type(x).__name__}")
        x = float(x)
        if math.isnan(x) or (math.isinf(x) and not (allow_inf and x > 0)):
            raise self.fail(name, "not finite", repr(x))
        if x < low or (positive and x <= 0.0):
            raise self.fail(name, "out of range", repr(x))
        return x

    def flag(self, name: str) -> bool:
        x = self.raw(name)
        if type(x) is not bool:
            raise self.fail(name, "wrong type", f"expected bool, got {type(x).__name__}")
        return x

    def text(self, name: str, choices: tuple[str, ...] | None = None) -> str:
        x = self.raw(name)
        if type(x) is not str:
            raise self.fail(name, "wrong type", f"expected str, got {type(x).__name__}")
        if len(x) > _MAX_STR:
            raise self.fail(name, "too long", f"{len(x)} characters")
        if choices is not None and x not in choices:
            raise self.fail(name, "unknown value", x[:40])
        return x

    def array(
        self, name: str, shape: tuple[int | None, ...], dtype: str = _F8, optional: bool = False
    ) -> np.ndarray | None:
        """An array whose shape matches ``shape`` (None: any length), finite if float."""
        x = self.raw(name, optional)
        if x is None and optional:
            return None
        return _unpack_array(x, shape, dtype, lambda p, d="": self.fail(name, p, d))

    def ids(self, name: str) -> np.ndarray:
        a = self.array(name, (None,), _I8)
        if a.size and a.min() < 0:
            raise self.fail(name, "out of range", "negative id")
        if len(set(a.tolist())) != len(a):  # faster than np.unique for the few ids sent
            raise self.fail(name, "duplicate ids")
        return a

    def scalars(self, name: str, numbers_only: bool = False) -> dict:
        """A map of str → scalar (numbers_only: finite floats/ints, else also str, bool, None)."""
        x = self.raw(name)
        if not isinstance(x, dict):
            raise self.fail(name, "wrong type", f"expected map, got {type(x).__name__}")
        out = {}
        for k, v in x.items():
            if type(k) is not str:
                raise self.fail(name, "wrong type", "non-str key")
            if numbers_only and type(v) not in (int, float):
                raise self.fail(name, "wrong type", f"{k[:40]}: expected number")
            if type(v) not in (int, float, str, bool, type(None)):
                raise self.fail(name, "wrong type", f"{k[:40]}: {type(v).__name__}")
            if type(v) is float and not math.isfinite(v):
                raise self.fail(name, "not finite", k[:40])
            out[k] = float(v) if numbers_only else v
        return out


def _unpack_array(
    x, shape: tuple[int | None, ...], dtype: str, fail: Callable[..., ProtocolError]
) -> np.ndarray:
    if not isinstance(x, dict) or set(x) != {"dtype", "shape", "data"}:
        raise fail("wrong type", "expected an array map {dtype, shape, data}")
    if x["dtype"] != dtype:
        raise fail("wrong dtype", f"expected {dtype}")
    dims, data = x["shape"], x["data"]
    if not isinstance(dims, list) or not isinstance(data, bytes):
        raise fail("wrong type", "shape must be a list and data bytes")
    if len(dims) != len(shape):
        raise fail("wrong shape", f"expected {len(shape)} axes, got {len(dims)}")
    for got, want in zip(dims, shape, strict=True):
        if type(got) is not int or not 0 <= got <= _MAX_DIM or (want is not None and got != want):
            raise fail("wrong shape", f"expected {shape}, got {dims}")
    if math.prod(dims) * 8 != len(data):
        raise fail("wrong size", f"shape {dims} needs {math.prod(dims) * 8} bytes, got {len(data)}")
    a = np.frombuffer(data, dtype=dtype).reshape(dims)
    a = a.astype(np.float64 if dtype == _F8 else np.int64)  # a native, writeable copy
    if dtype == _F8 and not np.isfinite(a).all():
        raise fail("not finite")
    return a


def _unpack(payload, expected: tuple[str, ...]) -> tuple[str, _Fields]:
    """The message type and fields of a payload whose type is one of ``expected``."""
    if not isinstance(payload, bytes | bytearray | memoryview):
        if not hasattr(type(payload), "__bytes__"):  # zenoh.ZBytes has it, str and int do not
            raise ProtocolError("payload is not bytes", type(payload).__name__)
        try:
            payload = bytes(payload)
        except Exception as e:  # any failure of a foreign object is a bad payload
            raise ProtocolError("payload is not bytes", type(e).__name__) from None
    try:
        m = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as e:  # msgpack raises many kinds on garbage
        raise ProtocolError("not msgpack", type(e).__name__) from None
    if not isinstance(m, dict):
        raise ProtocolError("not a map", type(m).__name__)
    v = m.get("v")
    if type(v) is not int or v != SCHEMA_VERSION:
        raise ProtocolError("wrong schema version", f"expected {SCHEMA_VERSION}, got {v!r:.40}")
    t = m.get("type")
    if type(t) is not str or t not in expected:
        raise ProtocolError("wrong message type", f"expected {'|'.join(expected)}, got {t!r:.40}")
    f = _Fields(m, t)
    f.seen.update(("v", "type"))
    return t, f


def _rows_match(f: _Fields, name: str, a: np.ndarray, n: int, what: str) -> None:
    if len(a) != n:
        raise f.fail(name, "wrong shape", f"{len(a)} rows for {n} {what}")


# -- SensedView ("sense") ----------------------------------------------------------------------


def encode_sense(view: SensedView) -> bytes:
    return _pack(
        "sense",
        {
            "robot": int(view.robot),
            "step": int(view.step),
            "t": float(view.t),
            "state": _pack_array(view.state, _F8),
            "neighbor_ids": _pack_array(view.neighbor_ids, _I8),
            "neighbors": _pack_array(np.reshape(view.neighbors, (-1, 2)), _F8),
            "human_ids": _pack_array(view.human_ids, _I8),
            "humans": _pack_array(np.reshape(view.humans, (-1, 2)), _F8),
            "obstacle_ids": _pack_array(view.obstacle_ids, _I8),
            "obstacles": [_pack_array(o, _F8) for o in view.obstacles],
            "circles": _pack_array(np.reshape(view.circles, (-1, 3)), _F8),
        },
    )


def _read_sense(f: _Fields) -> SensedView:
    robot, step, t = f.integer("robot"), f.integer("step"), f.number("t", low=0.0)
    state = f.array("state", (None,))
    if len(state) == 0:
        raise f.fail("state", "wrong shape", "empty state")
    neighbor_ids, neighbors = f.ids("neighbor_ids"), f.array("neighbors", (None, 2))
    _rows_match(f, "neighbors", neighbors, len(neighbor_ids), "neighbor ids")
    human_ids, humans = f.ids("human_ids"), f.array("humans", (None, 2))
    _rows_match(f, "humans", humans, len(human_ids), "human ids")
    obstacle_ids = f.ids("obstacle_ids")
    raw = f.raw("obstacles")
    if not isinstance(raw, list):
        raise f.fail("obstacles", "wrong type", "expected a list of arrays")
    _rows_match(f, "obstacles", raw, len(obstacle_ids), "obstacle ids")
    obstacles = tuple(
        _unpack_array(o, (None, 2), _F8, lambda p, d="": f.fail("obstacles", p, d)) for o in raw
    )
    if any(len(o) < 3 for o in obstacles):
        raise f.fail("obstacles", "wrong shape", "a polygon needs 3 vertices")
    circles = f.array("circles", (None, 3))
    if circles.size and circles[:, 2].min() <= 0.0:
        raise f.fail("circles", "out of range", "radius <= 0")
    f.done()
    return SensedView(
        robot=robot,
        step=step,
        t=t,
        state=state,
        neighbor_ids=neighbor_ids,
        neighbors=neighbors,
        human_ids=human_ids,
        humans=humans,
        obstacle_ids=obstacle_ids,
        obstacles=obstacles,
        circles=circles,
    )


def decode_sense(payload: bytes) -> SensedView:
    return _read_sense(_unpack(payload, ("sense",))[1])


# -- Command ("cmd") ---------------------------------------------------------------------------


def _stats_fields(s: SolverStats) -> dict:
    return {
        "status": str(s.status),
        "iterations": int(s.iterations),
        "qp_iterations": int(s.qp_iterations),
        "solve_ms": float(s.solve_ms),
        "slack": float(s.slack),
        "fallback": bool(s.fallback),
        "timings": {str(k): float(v) for k, v in s.timings.items()},
    }


def encode_command(cmd: Command) -> bytes:
    return _pack(
        "cmd",
        {
            "robot": int(cmd.robot),
            "step": int(cmd.step),
            "u": _pack_array(cmd.u, _F8),
            "plan": _pack_array(np.reshape(cmd.plan, (-1, 2)), _F8),
            "prediction_ids": _pack_array(cmd.prediction_ids, _I8),
            "prediction_means": _pack_array(cmd.prediction_means, _F8),
            "prediction_covs": _pack_array(cmd.prediction_covs, _F8),
            "stats": _stats_fields(cmd.stats),
        },
    )


def _read_command(f: _Fields) -> Command:
    robot, step = f.integer("robot"), f.integer("step")
    u = f.array("u", (None,))
    if len(u) == 0:
        raise f.fail("u", "wrong shape", "empty input")
    plan = f.array("plan", (None, 2))
    ids = f.ids("prediction_ids")
    means = f.array("prediction_means", (len(ids), None, 2))
    covs = f.array("prediction_covs", (len(ids), means.shape[1], 2, 2))
    s = _Fields(f.raw("stats"), "cmd.stats")
    stats = SolverStats(
        status=s.text("status"),
        iterations=s.integer("iterations"),
        qp_iterations=s.integer("qp_iterations"),
        solve_ms=s.number("solve_ms", low=0.0),
        slack=s.number("slack", low=0.0),
        fallback=s.flag("fallback"),
        timings=s.scalars("timings", numbers_only=True),
    )
    s.done()
    f.done()
    return Command(
        robot=robot,
        step=step,
        u=u,
        plan=plan,
        prediction_ids=ids,
        prediction_means=means,
        prediction_covs=covs,
        stats=stats,
    )


def decode_command(payload: bytes) -> Command:
    return _read_command(_unpack(payload, ("cmd",))[1])


# -- RobotSpec ("map") -------------------------------------------------------------------------


def _spec_fields(spec: RobotSpec) -> dict:
    return {
        "dt": float(spec.dt),
        "boundary": _pack_array(spec.boundary, _F8),
        "density_weights": _pack_array(spec.density_weights, _F8),
        "density_means": _pack_array(spec.density_means, _F8),
        "density_covs": _pack_array(spec.density_covs, _F8),
        "dynamics": str(spec.dynamics),
        "sensing_range": float(spec.sensing_range),
        "radius": float(spec.radius),
        "u_min": _pack_array(spec.u_min, _F8),
        "u_max": _pack_array(spec.u_max, _F8),
        "v_max": float(spec.v_max),
        "realtime": bool(spec.realtime),
        "controller": {
            f.name: _plain(getattr(spec.controller, f.name))
            for f in dataclasses.fields(spec.controller)
        },
    }


def _read_spec(f: _Fields) -> RobotSpec:
    dt = f.number("dt", positive=True)
    boundary = f.array("boundary", (None, 2))
    if len(boundary) < 3:
        raise f.fail("boundary", "wrong shape", "a polygon needs 3 vertices")
    weights = f.array("density_weights", (None,))
    if len(weights) == 0 or weights.min() < 0.0:
        raise f.fail("density_weights", "out of range", "need >= 1 weight, all >= 0")
    means = f.array("density_means", (len(weights), 2))
    covs = f.array("density_covs", (len(weights), 2, 2))
    dynamics = f.text("dynamics")
    sensing_range = f.number("sensing_range", positive=True)
    radius = f.number("radius", positive=True)
    u_min = f.array("u_min", (None,))
    u_max = f.array("u_max", (len(u_min),))
    if len(u_min) == 0 or np.any(u_min > u_max):
        raise f.fail("u_max", "out of range", "need u_min <= u_max, nu >= 1")
    v_max = f.number("v_max", positive=True)
    realtime = f.flag("realtime")
    try:
        controller = controller_from_dict(f.scalars("controller"), f.where, complete=True)
    except ScenarioError as e:
        raise f.fail("controller", "invalid", str(e)) from None
    f.done()
    return RobotSpec(
        dt=dt,
        boundary=boundary,
        density_weights=weights,
        density_means=means,
        density_covs=covs,
        dynamics=dynamics,
        sensing_range=sensing_range,
        radius=radius,
        u_min=u_min,
        u_max=u_max,
        v_max=v_max,
        controller=controller,
        realtime=realtime,
    )


def encode_robot_spec(spec: RobotSpec) -> bytes:
    return _pack("map", _spec_fields(spec))


def decode_robot_spec(payload: bytes) -> RobotSpec:
    return _read_spec(_unpack(payload, ("map",))[1])


# -- errors, join ------------------------------------------------------------------------------


def encode_error(reply: ErrorReply) -> bytes:
    return _pack("error", {"error": str(reply.error)})


def _read_error(f: _Fields) -> ErrorReply:
    error = f.text("error")
    f.done()
    return ErrorReply(error)


def decode_error(payload: bytes) -> ErrorReply:
    return _read_error(_unpack(payload, ("error",))[1])


def encode_join_request(req: JoinRequest) -> bytes:
    at = None if req.at is None else _pack_array(req.at, _F8)
    return _pack("join_request", {"at": at, "host": str(req.host)})


def _read_join_request(f: _Fields) -> JoinRequest:
    if f.raw("at") is None:
        at = None
    else:
        at = f.array("at", (None,))
        if len(at) not in (2, 3):
            raise f.fail("at", "wrong shape", f"expected [x, y] or [x, y, theta], got {len(at)}")
    host = f.text("host")
    f.done()
    return JoinRequest(at=at, host=host)


def decode_join_request(payload: bytes) -> JoinRequest:
    return _read_join_request(_unpack(payload, ("join_request",))[1])


def encode_join_reply(reply: JoinReply | ErrorReply) -> bytes:
    if isinstance(reply, ErrorReply):
        return encode_error(reply)
    return _pack(
        "join_reply",
        {
            "robot": int(reply.robot),
            "state": _pack_array(reply.state, _F8),
            "spec": _spec_fields(reply.spec),
        },
    )


def _read_join_reply(f: _Fields) -> JoinReply:
    robot = f.integer("robot")
    state = f.array("state", (None,))
    if len(state) == 0:
        raise f.fail("state", "wrong shape", "empty state")
    spec = _Fields(f.raw("spec"), "join_reply.spec")
    f.done()
    return JoinReply(robot=robot, state=state, spec=_read_spec(spec))


def decode_join_reply(payload: bytes) -> JoinReply | ErrorReply:
    """The world's answer to a join: a `JoinReply`, or an `ErrorReply` saying why not."""
    t, f = _unpack(payload, ("join_reply", "error"))
    return _read_join_reply(f) if t == "join_reply" else _read_error(f)


# -- WorldState ("state"), Metrics ("metrics"), Control ("control") ----------------------------


def encode_world_state(s: WorldState) -> bytes:
    states = np.asarray(s.robot_states, dtype=float)
    if states.ndim != 2:
        raise ValueError(f"robot_states must be (N, nx), got shape {states.shape}")
    return _pack(
        "state",
        {
            "step": int(s.step),
            "t": float(s.t),
            "robot_ids": _pack_array(s.robot_ids, _I8),
            "robot_states": _pack_array(states, _F8),
            "human_ids": _pack_array(s.human_ids, _I8),
            "humans": _pack_array(np.reshape(s.humans, (-1, 2)), _F8),
            "human_headings": _pack_array(s.human_headings, _F8),
            "solve_ms": _pack_array(
                np.full(len(states), -1.0) if s.solve_ms is None else s.solve_ms, _F8
            ),
        },
    )


def _read_world_state(f: _Fields) -> WorldState:
    step, t = f.integer("step"), f.number("t", low=0.0)
    robot_ids = f.ids("robot_ids")
    robot_states = f.array("robot_states", (len(robot_ids), None))
    human_ids = f.ids("human_ids")
    humans = f.array("humans", (len(human_ids), 2))
    headings = f.array("human_headings", (len(human_ids),))
    solve_ms = f.array("solve_ms", (len(robot_ids),))
    f.done()
    return WorldState(
        step=step,
        t=t,
        robot_ids=robot_ids,
        robot_states=robot_states,
        human_ids=human_ids,
        humans=humans,
        human_headings=headings,
        solve_ms=solve_ms,
    )


def decode_world_state(payload: bytes) -> WorldState:
    return _read_world_state(_unpack(payload, ("state",))[1])


_FAILURE_KINDS = ("obstacle", "human", "robot", "boundary")


def encode_metrics(m: Metrics) -> bytes:
    return _pack(
        "metrics",
        {
            "step": int(m.step),
            "t": float(m.t),
            "H": float(m.H),
            "E": float(m.E),
            "Hr": float(m.Hr),
            "min_robot_robot": float(m.min_robot_robot),
            "min_robot_human": float(m.min_robot_human),
            "min_robot_obstacle": float(m.min_robot_obstacle),
            "success": bool(m.success),
            "safe": bool(m.safe),
            "failures": [
                [int(x.step), int(x.robot), str(x.kind), int(x.other)] for x in m.failures
            ],
        },
    )


def _read_metrics(f: _Fields) -> Metrics:
    step, t = f.integer("step"), f.number("t", low=0.0)
    H, E, Hr = f.number("H"), f.number("E"), f.number("Hr")
    dists = {
        name: f.number(name, low=0.0, allow_inf=True)
        for name in ("min_robot_robot", "min_robot_human", "min_robot_obstacle")
    }
    success, safe = f.flag("success"), f.flag("safe")
    raw = f.raw("failures")
    if not isinstance(raw, list):
        raise f.fail("failures", "wrong type", "expected a list")
    failures = []
    for row in raw:
        ok = (
            isinstance(row, list)
            and len(row) == 4
            and type(row[0]) is int
            and type(row[1]) is int
            and type(row[3]) is int
            and row[2] in _FAILURE_KINDS
        )
        if not ok or not (
            0 <= row[0] <= _MAX_INT and 0 <= row[1] <= _MAX_INT and -1 <= row[3] <= _MAX_INT
        ):
            raise f.fail("failures", "wrong type", "rows are [step, robot, kind, other]")
        failures.append(Failure(*row))
    f.done()
    return Metrics(
        step=step,
        t=t,
        H=H,
        E=E,
        Hr=Hr,
        success=success,
        safe=safe,
        failures=tuple(failures),
        **dists,
    )


def decode_metrics(payload: bytes) -> Metrics:
    return _read_metrics(_unpack(payload, ("metrics",))[1])


def encode_control(c: Control) -> bytes:
    return _pack("control", {"op": str(c.op), "robot": None if c.robot is None else int(c.robot)})


def _read_control(f: _Fields) -> Control:
    op = f.text("op", choices=CONTROL_OPS)
    robot = f.integer("robot", optional=True)
    if op == "kill" and robot is None:
        raise f.fail("robot", "missing", "kill needs a robot id")
    f.done()
    return Control(op=op, robot=robot)


def decode_control(payload: bytes) -> Control:
    return _read_control(_unpack(payload, ("control",))[1])


# -- generic entry points ----------------------------------------------------------------------

_READERS: dict[str, Callable[[_Fields], Any]] = {
    "sense": _read_sense,
    "cmd": _read_command,
    "map": _read_spec,
    "error": _read_error,
    "join_request": _read_join_request,
    "join_reply": _read_join_reply,
    "state": _read_world_state,
    "metrics": _read_metrics,
    "control": _read_control,
}
_ENCODERS: dict[type, Callable[[Any], bytes]] = {
    SensedView: encode_sense,
    Command: encode_command,
    RobotSpec: encode_robot_spec,
    ErrorReply: encode_error,
    JoinRequest: encode_join_request,
    JoinReply: encode_join_reply,
    WorldState: encode_world_state,
    Metrics: encode_metrics,
    Control: encode_control,
}
# which message types may travel on each kind of key
_KEY_TYPES = {
    "sense": ("sense",),
    "cmd": ("cmd",),
    "robot_control": ("control",),
    "world_control": ("control",),
    "state": ("state",),
    "metrics": ("metrics",),
    "map": ("map", "error"),
    "join": ("join_request", "join_reply", "error"),
}


def encode(message) -> bytes:
    """Encode any message of this protocol (dispatch on its class)."""
    try:
        return _ENCODERS[type(message)](message)
    except KeyError:
        raise ValueError(f"not a protocol message: {type(message).__name__}") from None


def decode(payload: bytes, expected: tuple[str, ...] | None = None):
    """Decode any message (``expected``: the message types allowed, default all)."""
    t, f = _unpack(payload, tuple(_READERS) if expected is None else expected)
    return _READERS[t](f)


def readable(value):
    """A message as plain Python values (dicts, lists, numbers, str): json-serializable."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: readable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple | list):
        return [readable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): readable(v) for k, v in value.items()}
    return _plain(value)


def decode_any(key: str, payload: bytes) -> tuple[str, dict]:
    """``(message type, readable dict)`` for a sample on any key of this protocol (for echo).

    Liveliness keys give ``("alive", {"robot": id})`` or ``("alive", {"world": True})`` whatever
    their (empty) payload.  Raises ProtocolError for an unknown key or an invalid payload.
    """
    kind = key_kind(key)
    if kind is None:
        raise ProtocolError("unknown key", str(key)[:80])
    if kind == "alive_robot":
        return "alive", {"robot": parse_robot_id(key)}
    if kind == "alive_world":
        return "alive", {"world": True}
    t, f = _unpack(payload, _KEY_TYPES[kind])
    return t, readable(_READERS[t](f))


# -- counting drops ----------------------------------------------------------------------------


class DropCounter:
    """Counts dropped messages by reason; logs a reason's 1st, (every+1)th, ... occurrence.

    Thread-safe (zenoh callbacks run on their own threads).  Use::

        try:
            cmd = decode_command(sample.payload.to_bytes())
        except ProtocolError as e:
            drops.drop(e, str(sample.key_expr))
    """

    def __init__(self, logger: logging.Logger | None = None, every: int = 100) -> None:
        if type(every) is not int or every < 1:
            raise ValueError(f"every must be an int >= 1, got {every!r}")
        self.logger = logger if logger is not None else logging.getLogger(__name__)
        self.every = every
        self._counts: dict[str, int] = {}
        self._lock = threading.Lock()

    def drop(self, reason: ProtocolError | str, key: str = "") -> int:
        """Count one drop (a ProtocolError counts under its short ``reason``); returns how many
        drops this reason has had."""
        short = reason.reason if isinstance(reason, ProtocolError) else str(reason)
        with self._lock:
            n = self._counts.get(short, 0) + 1
            self._counts[short] = n
        if (n - 1) % self.every == 0:
            self.logger.warning(
                "dropped a message on %s: %s (%d so far for this reason)", key or "?", reason, n
            )
        return n

    @property
    def counts(self) -> dict[str, int]:
        """Drops by reason (a copy)."""
        with self._lock:
            return dict(self._counts)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._counts.values())
