"""The one contract between processes: key expressions and the msgpack envelope (docs/design.md §2).

Every key lives under ``hmpcc/<run>/`` (see `Keys`).  Every message is a msgpack map
``{"v": SCHEMA_VERSION, "type": <message type>, <fields>...}`` whose fields are those of the
dataclass it carries (`hmpcc.contract.messages`, in declaration order), laid out by
`hmpcc.contract.wire`: arrays travel as maps ``{"dtype": "<f8" | "<i8", "shape": [...],
"data": <raw little-endian bytes>}``, so float64 values arrive bit-identical (-0.0, subnormals
included) and an empty array keeps its shape, e.g. no neighbours is a (0, 2) array.

Decoding validates everything (version, type, every field's presence and type, array dtypes and
shapes, finiteness, id ranges, no unknown fields) and raises `ProtocolError` with a short
`reason` (bounded set, for counting) and a `detail`; it never raises anything else, whatever the
bytes.  Encoders trust their (typed) input and only coerce numpy scalars and sequences.

Module layout: the message classes, with one declaration per field that drives both encoding
and decoding, are in `hmpcc.contract.messages` (plain values, no msgpack, imported by the pure
code); the field kinds and the codec that walks them in `hmpcc.contract.wire`; here the keys,
the envelope and msgpack.  This is the only module that imports msgpack.  The message classes
are re-exported here (``proto.Control``, ...).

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
import re
import threading
from dataclasses import dataclass

import msgpack
import numpy as np

from hmpcc.contract.messages import (
    CONTROL_OPS,
    FAILURE_KINDS,
    Command,
    Control,
    ErrorReply,
    Failure,
    JoinReply,
    JoinRequest,
    Metrics,
    RobotSpec,
    SensedView,
    SolverStats,
    WorldState,
)
from hmpcc.contract.wire import MAX_INT, MAX_STR, ProtocolError, from_wire, plain, to_wire

__all__ = [  # the message classes are re-exported, for ``proto.Control(...)``
    "CONTROL_OPS",
    "FAILURE_KINDS",
    "Command",
    "Control",
    "ErrorReply",
    "Failure",
    "FailureRecord",
    "JoinReply",
    "JoinRequest",
    "Metrics",
    "ProtocolError",
    "RobotSpec",
    "SensedView",
    "SolverStats",
    "WorldState",
]

SCHEMA_VERSION = 2

ROOT = "hmpcc"
DEFAULT_RUN = "default"
# the exit code of a robot process whose controller could not be built (its constructor raised,
# or it does not fit the map): `launch.py run` then stops the run instead of starting the robot
# again and waiting for step 0
EXIT_NO_CONTROLLER = 4
_RUN_RE = re.compile(r"[A-Za-z0-9_.-]{1,64}")
FailureRecord = Failure  # its former name (world/node.py)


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

    def join_as(self, robot: int) -> str:
        """Queryable of the world: a join as robot id `robot` only (robot I's certificate may
        ask only here, hmpcc.transport.secure)."""
        return f"{self.prefix}/world/join/{_check_id(robot)}"

    @property
    def join_as_any(self) -> str:
        return f"{self.prefix}/world/join/*"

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
    if len(rest) == 3 and rest[:2] == ["world", "join"]:
        rid = _parse_int(rest[2])
        return None if rid is None else ("join_as", rid)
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
    return value if value <= MAX_INT else None


def parse_robot_id(key: str, run: str | None = None) -> int | None:
    """The robot id in ``robot/<id>/{sense,cmd,control}``, ``alive/robot/<id>`` or
    ``world/join/<id>``, else None.

    With ``run``, a key of another run gives None too.
    """
    parsed = _parse_key(key, run)
    return None if parsed is None else parsed[1]


def key_kind(key: str, run: str | None = None) -> str | None:
    """What a concrete key is: "sense", "cmd", "robot_control", "state", "metrics", "map",
    "join", "join_as", "world_control", "alive_robot", "alive_world"; None for any other key."""
    parsed = _parse_key(key, run)
    return None if parsed is None else parsed[0]


# -- the envelope and msgpack -----------------------------------------------------------------

# message type on the wire -> class; a class's fields are declared in hmpcc.contract.messages
MESSAGE_TYPES: dict[str, type] = {
    "sense": SensedView,
    "cmd": Command,
    "map": RobotSpec,
    "error": ErrorReply,
    "join_request": JoinRequest,
    "join_reply": JoinReply,
    "state": WorldState,
    "metrics": Metrics,
    "control": Control,
}
_TYPE_OF = {cls: name for name, cls in MESSAGE_TYPES.items()}
_HEADER = ("v", "type")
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
    "join_as": ("join_request", "join_reply", "error"),
}


# -- limits checked before anything is decoded ----------------------------------------------
# [bytes] the largest payload of each message type.  Generous for the scenario limits (a
# robot's predictions of 1000 humans over 200 steps are ~9.6 MB); a payload over its limit is
# refused from its length alone, before msgpack builds anything.  Every session also caps a
# whole zenoh message at ZENOH_MAX_MESSAGE (hmpcc.transport.zenoh_io), so nothing larger is
# even reassembled.  The world holds commands to the tighter `command_limit` of its scenario.
MAX_BYTES = {
    "sense": 8 * 2**20, "cmd": 12 * 2**20, "map": 8 * 2**20, "error": 64 * 2**10,
    "join_request": 16 * 2**10, "join_reply": 8 * 2**20, "state": 8 * 2**20,
    "metrics": 12 * 2**20, "control": 2**10,
}
# the widths msgpack may announce (checked as it reads each header, so a forged 10**6-entry map
# costs nothing): no message has a map of more entries (a `counts` or `numbers` map holds at
# most 64) or a list of more items (obstacle pieces, failures so far)
MAX_MAP_LEN = 1024
MAX_ARRAY_LEN = 100_000
_UNPACK_LIMITS = {"max_str_len": 4 * MAX_STR, "max_array_len": MAX_ARRAY_LEN,
                  "max_map_len": MAX_MAP_LEN, "max_ext_len": 0}


def command_limit(horizon: int, humans: int) -> int:
    """[bytes] the largest command a robot of a scenario sends: its plan (T, 2), predictions of
    every human (H, T, 2) + (H, T, 2, 2) and their ids, plus 64 KiB for the rest (the stats
    maps are bounded)."""
    return 64 * 2**10 + 8 * (2 * horizon + humans * (1 + 6 * horizon))


def encode(message) -> bytes:
    """Encode any message of this protocol (dispatch on its class)."""
    try:
        message_type = _TYPE_OF[type(message)]
    except KeyError:
        raise ValueError(f"not a protocol message: {type(message).__name__}") from None
    fields = {"v": SCHEMA_VERSION, "type": message_type, **to_wire(message)}
    return msgpack.packb(fields, use_bin_type=True)


def _unpack(payload, max_bytes: int) -> dict:
    """The msgpack map of a payload (bytes, bytearray, memoryview or zenoh.ZBytes) of at most
    ``max_bytes`` bytes, whose maps, lists and strings are within the `_UNPACK_LIMITS`."""
    if not isinstance(payload, bytes | bytearray | memoryview):
        if not hasattr(type(payload), "__bytes__"):  # zenoh.ZBytes has it, str and int do not
            raise ProtocolError("payload is not bytes", type(payload).__name__)
        try:
            payload = bytes(payload)
        except Exception as e:  # any failure of a foreign object is a bad payload
            raise ProtocolError("payload is not bytes", type(e).__name__) from None
    if len(payload) > max_bytes:
        raise ProtocolError("payload too large", f"{len(payload)} bytes, limit {max_bytes}")
    try:
        m = msgpack.unpackb(payload, raw=False, strict_map_key=True,
                            max_bin_len=max_bytes, **_UNPACK_LIMITS)
    except Exception as e:  # msgpack raises many kinds on garbage
        raise ProtocolError("not msgpack", type(e).__name__) from None
    if not isinstance(m, dict):
        raise ProtocolError("not a map", type(m).__name__)
    return m


def _message_type(m: dict, expected: tuple[str, ...]) -> str:
    v = m.get("v")
    if type(v) is not int or v != SCHEMA_VERSION:
        raise ProtocolError("wrong schema version", f"expected {SCHEMA_VERSION}, got {v!r:.40}")
    t = m.get("type")
    if type(t) is not str or t not in expected:
        raise ProtocolError("wrong message type", f"expected {'|'.join(expected)}, got {t!r:.40}")
    return t


def _limit(types) -> int:
    return max(MAX_BYTES[t] for t in types)


def decode(payload, expected: tuple[str, ...] | None = None, max_bytes: int | None = None):
    """Decode any message (``expected``: the message types allowed, default all; ``max_bytes``:
    a payload limit tighter than theirs in `MAX_BYTES`)."""
    expected = tuple(MESSAGE_TYPES) if expected is None else expected
    limit = _limit(expected) if max_bytes is None else min(max_bytes, _limit(expected))
    m = _unpack(payload, limit)
    t = _message_type(m, expected)
    return from_wire(MESSAGE_TYPES[t], m, t, _HEADER)


def _decoder(*types: str):
    def decode_one(payload, max_bytes: int | None = None):
        return decode(payload, types, max_bytes)

    decode_one.__doc__ = f"Decode a {' or '.join(map(repr, types))} message (else ProtocolError)."
    return decode_one


decode_sense = _decoder("sense")  # -> SensedView
decode_command = _decoder("cmd")  # -> Command
decode_robot_spec = _decoder("map")  # -> RobotSpec
decode_error = _decoder("error")  # -> ErrorReply
decode_join_request = _decoder("join_request")  # -> JoinRequest
decode_join_reply = _decoder("join_reply", "error")  # -> JoinReply | ErrorReply (why not)
decode_world_state = _decoder("state")  # -> WorldState
decode_metrics = _decoder("metrics")  # -> Metrics
decode_control = _decoder("control")  # -> Control


def _encoder(*classes: type):
    names = " or ".join(c.__name__ for c in classes)

    def encode_one(message) -> bytes:
        if type(message) not in classes:
            raise ValueError(f"expected {names}, got {type(message).__name__}")
        return encode(message)

    encode_one.__doc__ = f"Encode a {names} (see `encode`)."
    return encode_one


encode_sense = _encoder(SensedView)
encode_command = _encoder(Command)
encode_robot_spec = _encoder(RobotSpec)
encode_error = _encoder(ErrorReply)
encode_join_request = _encoder(JoinRequest)
encode_join_reply = _encoder(JoinReply, ErrorReply)
encode_world_state = _encoder(WorldState)
encode_metrics = _encoder(Metrics)
encode_control = _encoder(Control)


# -- readable values -----------------------------------------------------------------------------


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
    return plain(value)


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
    m = _unpack(payload, _limit(_KEY_TYPES[kind]))
    t = _message_type(m, _KEY_TYPES[kind])
    return t, readable(from_wire(MESSAGE_TYPES[t], m, t, _HEADER))


# -- text for a terminal ------------------------------------------------------------------------

# control characters (C0, DEL, C1) and the invisible marks that reorder a line
_UNPRINTABLE = re.compile("[\x00-\x1f\x7f-\x9f\u061c\u200e\u200f\u2028\u2029"
                          "\u202a-\u202e\u2066-\u2069]")
MAX_LOGGED = 500  # [characters] of a message's text in one log line


def printable(text, limit: int | None = None) -> str:
    """`text` safe for a terminal or a log: every control character written as an escape
    (``\\x1b``, ``\\u202e``), so a key or a field cannot move the cursor, recolour or rewrite
    the line; cut to `limit` characters if given."""
    def escape(m: re.Match) -> str:
        c = ord(m.group())
        return f"\\x{c:02x}" if c < 0x100 else f"\\u{c:04x}"

    out = _UNPRINTABLE.sub(escape, str(text))
    return out if limit is None or len(out) <= limit else out[:limit] + "…"


# -- counting drops ----------------------------------------------------------------------------


class DropCounter:
    """Counts dropped messages by reason; logs a reason's 1st, (every+1)th, ... occurrence.

    Thread-safe (zenoh callbacks run on their own threads).  Use::

        cmd = drops.decoded(decode_command, sample.payload.to_bytes(), str(sample.key_expr))
        if cmd is None:
            return  # counted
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
        if (n - 1) % self.every == 0:  # what a sender wrote is escaped and cut (its key too)
            self.logger.warning("dropped a message on %s: %s (%d so far for this reason)",
                                printable(key or "?", 200), printable(reason, MAX_LOGGED), n)
        return n

    def decoded(self, decode, payload, key: str = ""):
        """``decode(payload)``, or None when it raises ProtocolError (then counted as a drop)."""
        try:
            return decode(payload)
        except ProtocolError as e:
            self.drop(e, key)
            return None

    @property
    def counts(self) -> dict[str, int]:
        """Drops by reason (a copy)."""
        with self._lock:
            return dict(self._counts)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self._counts.values())
