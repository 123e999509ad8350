"""The field kinds of the messages and the one codec that walks them (docs/design.md §2).

Each field of a message dataclass (`hmpcc.contract.messages`) is declared with one of the
functions below, e.g. ``neighbors: np.ndarray = floats(("neighbor_ids", 2))``; that one
declaration says how the field is laid out on the wire and what a decoder accepts.
`to_wire` turns a message into plain values (dict, list, int, float, str, bool, None, bytes, in
field order) and `from_wire` checks plain values and builds the message; msgpack and the
message envelope are `hmpcc.contract.protocol`'s.

Layout.  Arrays are maps ``{"dtype": "<f8" | "<i8", "shape": [...], "data": <raw
little-endian bytes>}``, so float64 values arrive bit-identical and an empty array keeps its
shape; a nested message is a map of its fields; `records` are lists of positional rows.

Checks.  A decoder rejects a missing or unknown field, a wrong type (a bool is no int, an int
is a float), a value out of range, a non-finite float (+inf only where allowed), an array of
the wrong dtype, shape or size, and ids that are negative or repeated.  An array's shape rule
is a tuple with one entry per axis: an int (that length), None (any length), the name of an
earlier field (as many rows as it has) or ``(name, axis)`` (that axis of an earlier field).
Every rejection is a `ProtocolError` whose ``reason`` names the field: ``"cmd.u: not finite"``.

Growing a message.  A field added to a message after its bytes were fixed is declared with
``omit=True`` and a default: it is left out of the map while it holds its default, so every
message that does not use it keeps its bytes, and a map without it (an older sender) decodes to
the default.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np

F8 = "<f8"
I8 = "<i8"
MAX_INT = 2**63 - 1  # msgpack's int64; larger ints are not ids, steps or counts
MAX_DIM = 1_000_000  # no array axis is longer (a forged shape never reaches numpy)
MAX_STR = 4096  # [characters]
MAX_COUNTS = 64  # entries of a `counts` map (drop reasons: a bounded set)
MAX_KEY = 200  # [characters] of a `counts` key
_WIRE = "wire"  # the dataclass field metadata key of a field's kind
# a check on a decoded value: (value, the fields decoded before it) -> (problem, detail) | None
Check = Callable[[Any, dict], tuple[str, str] | None]


class ProtocolError(ValueError):
    """A payload that is not a valid message.

    ``reason`` is short and drawn from a bounded set (``"cmd.u: not finite"``), fit for counting;
    ``detail`` says what was found.
    """

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason} ({detail})" if detail else reason)


class Where:
    """The field being decoded, ``path`` = ``<message type>[.<field>...]``; calling it makes
    the error of a problem with that field."""

    __slots__ = ("path",)

    def __init__(self, path: str) -> None:
        self.path = path

    def __call__(self, problem: str, detail: str = "") -> ProtocolError:
        return ProtocolError(f"{self.path}: {problem}", detail)


# -- the kinds ---------------------------------------------------------------------------------


class Kind:
    """How one field is encoded (`encode`) and checked and decoded (`decode`)."""

    nullable = False  # None travels as nil
    check: Check | None = None  # a further rule, run after `decode`
    omit = False  # left out of the map while it holds its default (``default()``)
    default: Callable[[], Any] | None = None  # the value of an omitted field

    def encode(self, value, owner) -> Any:
        raise NotImplementedError

    def decode(self, raw, got: dict, fail: Where) -> Any:
        raise NotImplementedError


class _Int(Kind):
    def __init__(self, low: int) -> None:
        self.low = low

    def encode(self, value, owner):
        return int(value)

    def decode(self, raw, got, fail):
        if type(raw) is not int:
            raise fail("wrong type", f"expected int, got {type(raw).__name__}")
        if not self.low <= raw <= MAX_INT:
            raise fail("out of range", str(raw))
        return raw


class _Float(Kind):
    def __init__(self, low: float, positive: bool, allow_inf: bool) -> None:
        self.low, self.positive, self.allow_inf = low, positive, allow_inf

    def encode(self, value, owner):
        return float(value)

    def decode(self, raw, got, fail):
        if type(raw) not in (float, int):  # an int is a float the sender wrote as 0 or 1
            raise fail("wrong type", f"expected float, got {type(raw).__name__}")
        x = float(raw)
        if math.isnan(x) or (math.isinf(x) and not (self.allow_inf and x > 0)):
            raise fail("not finite", repr(x))
        if x < self.low or (self.positive and x <= 0.0):
            raise fail("out of range", repr(x))
        return x


class _Text(Kind):
    def __init__(self, choices: tuple[str, ...] | None) -> None:
        self.choices = choices

    def encode(self, value, owner):
        return str(value)

    def decode(self, raw, got, fail):
        if type(raw) is not str:
            raise fail("wrong type", f"expected str, got {type(raw).__name__}")
        if len(raw) > MAX_STR:
            raise fail("too long", f"{len(raw)} characters")
        if self.choices is not None and raw not in self.choices:
            raise fail("unknown value", raw[:40])
        return raw


class _Flag(Kind):
    def encode(self, value, owner):
        return bool(value)

    def decode(self, raw, got, fail):
        if type(raw) is not bool:
            raise fail("wrong type", f"expected bool, got {type(raw).__name__}")
        return raw


def _pack_array(a: np.ndarray, dtype: str) -> dict:
    a = np.ascontiguousarray(a, dtype=dtype)
    return {"dtype": dtype, "shape": list(a.shape), "data": a.tobytes()}


def _unpack_array(raw, shape: tuple[int | None, ...], dtype: str, fail: Where) -> np.ndarray:
    if not isinstance(raw, dict) or set(raw) != {"dtype", "shape", "data"}:
        raise fail("wrong type", "expected an array map {dtype, shape, data}")
    if raw["dtype"] != dtype:
        raise fail("wrong dtype", f"expected {dtype}")
    dims, data = raw["shape"], raw["data"]
    if not isinstance(dims, list) or not isinstance(data, bytes):
        raise fail("wrong type", "shape must be a list and data bytes")
    if len(dims) != len(shape):
        raise fail("wrong shape", f"expected {len(shape)} axes, got {len(dims)}")
    for n, want in zip(dims, shape, strict=True):
        if type(n) is not int or not 0 <= n <= MAX_DIM or (want is not None and n != want):
            raise fail("wrong shape", f"expected {shape}, got {dims}")
    if math.prod(dims) * 8 != len(data):
        raise fail("wrong size", f"shape {dims} needs {math.prod(dims) * 8} bytes, got {len(data)}")
    a = np.frombuffer(data, dtype=dtype).reshape(dims)
    a = a.astype(np.float64 if dtype == F8 else np.int64)  # a native, writeable copy
    if dtype == F8 and not np.isfinite(a).all():
        raise fail("not finite")
    return a


class _Floats(Kind):
    """A float64 array; see the module docstring for ``shape``."""

    def __init__(self, shape: tuple, min_rows: int = 0, fill: float | None = None,
                 max_rows: int = MAX_DIM) -> None:
        self.shape = shape
        self.fixed = not any(isinstance(d, str | tuple) for d in shape)  # refers to no field
        self.min_rows = min_rows
        self.max_rows = max_rows
        self.fill = fill  # None is sent as this value, one per row of the first-axis field

    def encode(self, value, owner):
        if value is None and self.fill is not None:
            value = np.full(len(getattr(owner, self.shape[0])), self.fill)
        a = np.asarray(value)
        if len(self.shape) == 2 and isinstance(self.shape[1], int):
            a = np.reshape(a, (-1, self.shape[1]))  # so that [] travels as a (0, k) array
        elif a.ndim != len(self.shape):
            raise ValueError(f"expected an array with {len(self.shape)} axes, got {a.shape}")
        return _pack_array(a, F8)

    def decode(self, raw, got, fail):
        dims = self.shape if self.fixed else tuple(_length(d, got) for d in self.shape)
        a = _unpack_array(raw, dims, F8, fail)
        what = "values" if a.ndim == 1 else "rows"
        if len(a) < self.min_rows:
            raise fail("wrong shape", f"needs >= {self.min_rows} {what}, got {len(a)}")
        if len(a) > self.max_rows:
            raise fail("too long", f"needs <= {self.max_rows} {what}, got {len(a)}")
        return a


def _length(dim, got: dict) -> int | None:
    if isinstance(dim, str):
        return len(got[dim])
    if isinstance(dim, tuple):
        name, axis = dim
        return got[name].shape[axis]
    return dim


class _Ids(Kind):
    def encode(self, value, owner):
        a = np.asarray(value)
        if a.size and a.dtype.kind not in "iu":
            raise ValueError(f"ids must be integers, got dtype {a.dtype}")
        if a.ndim != 1:
            raise ValueError(f"ids are a 1-D array, got shape {a.shape}")
        return _pack_array(a, I8)

    def decode(self, raw, got, fail):
        a = _unpack_array(raw, (None,), I8, fail)
        if a.size and a.min() < 0:
            raise fail("out of range", "negative id")
        if len(set(a.tolist())) != len(a):  # faster than np.unique for the few ids sent
            raise fail("duplicate ids")
        return a


class _Arrays(Kind):
    """A tuple of float64 arrays (e.g. polygons), one per row of the field ``count``."""

    def __init__(self, item: _Floats, count: str) -> None:
        self.item, self.count = item, count

    def encode(self, value, owner):
        return [self.item.encode(a, owner) for a in value]

    def decode(self, raw, got, fail):
        if not isinstance(raw, list):
            raise fail("wrong type", "expected a list of arrays")
        if len(raw) != len(got[self.count]):
            raise fail("wrong shape", f"{len(raw)} arrays for {len(got[self.count])} ids")
        return tuple(self.item.decode(a, got, fail) for a in raw)


class _Numbers(Kind):
    """A map of str -> finite number (e.g. timings), decoded as floats."""

    def encode(self, value, owner):
        return {str(k): float(v) for k, v in value.items()}

    def decode(self, raw, got, fail):
        return {k: float(v) for k, v in _scalars(raw, fail, (int, float)).items()}


class _Counts(Kind):
    """A map of str -> int >= 0 (e.g. drops by reason): at most MAX_COUNTS entries, keys of at
    most MAX_KEY characters."""

    def encode(self, value, owner):
        return {str(k): int(v) for k, v in value.items()}

    def decode(self, raw, got, fail):
        if isinstance(raw, dict) and len(raw) > MAX_COUNTS:
            raise fail("too long", f"{len(raw)} entries")
        counts = _scalars(raw, fail, (int,))
        for k, v in counts.items():
            if len(k) > MAX_KEY:
                raise fail("too long", f"a key of {len(k)} characters")
            if not 0 <= v <= MAX_INT:
                raise fail("out of range", f"{k[:40]}: {v}")
        return dict(counts)


def _scalars(raw, fail: Where, types: tuple[type, ...]) -> dict:
    if not isinstance(raw, dict):
        raise fail("wrong type", f"expected map, got {type(raw).__name__}")
    for k, v in raw.items():
        if type(k) is not str:
            raise fail("wrong type", "non-str key")
        if type(v) not in types:
            raise fail("wrong type", f"{k[:40]}: {type(v).__name__}")
        if type(v) is float and not math.isfinite(v):
            raise fail("not finite", k[:40])
    return raw


class _Table(Kind):
    """A dataclass of scalars sent as a map of its fields, decoded by ``parse`` (a function
    that raises ValueError with a reason for a table it refuses)."""

    def __init__(self, parse: Callable[[dict], Any]) -> None:
        self.parse = parse

    def encode(self, value, owner):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}

    def decode(self, raw, got, fail):
        table = _scalars(raw, fail, (int, float, str, bool, type(None)))
        try:
            return self.parse(table)
        except ValueError as e:
            raise fail("invalid", str(e)) from None


class _Nested(Kind):
    def __init__(self, cls: type) -> None:
        self.cls = cls

    def encode(self, value, owner):
        return to_wire(value)

    def decode(self, raw, got, fail):
        return from_wire(self.cls, raw, fail.path)


class _Records(Kind):
    """A tuple of ``cls`` instances, each sent as a list of its fields in order."""

    def __init__(self, cls: type) -> None:
        self.cls = cls

    def encode(self, value, owner):
        return [[k.encode(getattr(x, name), x) for name, k in schema(self.cls)] for x in value]

    def decode(self, raw, got, fail):
        if not isinstance(raw, list):
            raise fail("wrong type", "expected a list")
        cols = schema(self.cls)
        layout = f"rows are [{', '.join(name for name, _ in cols)}]"
        out = []
        for i, row in enumerate(raw):
            if not isinstance(row, list) or len(row) != len(cols):
                raise fail("wrong type", layout)
            values: dict = {}
            for (name, k), x in zip(cols, row, strict=True):
                try:
                    values[name] = _decode_field(k, x, values, Where(f"row {i}.{name}"))
                except ProtocolError as e:
                    raise fail("wrong type", f"{layout}; {e.reason}") from None
            out.append(self.cls(**values))
        return tuple(out)


def plain(value):
    """numpy scalars to Python scalars (msgpack packs only the latter)."""
    return value.item() if isinstance(value, np.generic) else value


# -- declaring fields --------------------------------------------------------------------------

_NO = dataclasses.MISSING  # no default: the field must be given


def _declare(kind: Kind, default, default_factory, nullable: bool, check: Check | None,
             omit: bool = False) -> Any:
    kind.nullable = nullable
    kind.check = check
    if omit:
        if default is _NO and default_factory is _NO:
            raise TypeError("a field left out at its default needs a default")
        kind.omit = True
        kind.default = default_factory if default_factory is not _NO else (lambda: default)
    return dataclasses.field(
        default=default, default_factory=default_factory, metadata={_WIRE: kind}
    )


def integer(low: int = 0, *, default=_NO, nullable: bool = False, check: Check | None = None,
            omit: bool = False):
    """An int in [low, 2**63 - 1]."""
    return _declare(_Int(low), default, _NO, nullable, check, omit)


def number(low: float = -math.inf, *, positive: bool = False, allow_inf: bool = False, default=_NO):
    """A finite float >= low (> 0 if positive; +inf too if allow_inf)."""
    return _declare(_Float(low, positive, allow_inf), default, _NO, False, None)


def text(choices: tuple[str, ...] | None = None, *, default=_NO, omit: bool = False):
    """A str of at most MAX_STR characters (one of ``choices`` if given)."""
    return _declare(_Text(choices), default, _NO, False, None, omit)


def flag(*, default=_NO, omit: bool = False):
    """A bool."""
    return _declare(_Flag(), default, _NO, False, None, omit)


def floats(
    shape: tuple,
    *,
    min_rows: int = 0,
    fill: float | None = None,
    max_rows: int = MAX_DIM,
    default=_NO,
    nullable: bool = False,
    check: Check | None = None,
):
    """A float64 array of ``shape`` with ``min_rows`` to ``max_rows`` rows; with ``fill``, None
    is sent as an array of that value (one per row of the field named by ``shape[0]``)."""
    return _declare(_Floats(shape, min_rows, fill, max_rows), default, _NO, nullable, check)


def ids():
    """An int64 array (N,) of distinct ids >= 0."""
    return _declare(_Ids(), _NO, _NO, False, None)


def arrays(shape: tuple, *, count: str, min_rows: int = 0, max_rows: int = MAX_DIM):
    """A tuple of float64 arrays of ``shape``, as many as the field ``count`` has rows."""
    return _declare(_Arrays(_Floats(shape, min_rows, max_rows=max_rows), count), _NO, _NO, False,
                    None)


def numbers():
    """A dict str -> float (default empty)."""
    return _declare(_Numbers(), _NO, dict, False, None)


def counts(*, omit: bool = False):
    """A dict str -> int >= 0 (default empty), e.g. counts by reason."""
    return _declare(_Counts(), _NO, dict, False, None, omit)


def table(parse: Callable[[dict], Any]):
    """A dataclass of scalars, sent as a map of its fields and decoded by ``parse``."""
    return _declare(_Table(parse), _NO, _NO, False, None)


def nested(cls: type, *, default=_NO):
    """A message of class ``cls``, sent as a map of its fields."""
    return _declare(_Nested(cls), default, _NO, False, None)


def records(cls: type, *, default=()):
    """A tuple of ``cls`` instances, each sent as the list of its fields."""
    return _declare(_Records(cls), default, _NO, False, None)


# -- the codec ---------------------------------------------------------------------------------

_SCHEMAS: dict[type, tuple[tuple[str, Kind], ...]] = {}


def schema(cls: type) -> tuple[tuple[str, Kind], ...]:
    """``(field name, kind)`` of a message class, in wire order (the dataclass field order)."""
    try:
        return _SCHEMAS[cls]
    except KeyError:
        pass
    out = []
    for f in dataclasses.fields(cls):
        if _WIRE not in f.metadata:
            raise TypeError(f"{cls.__name__}.{f.name} declares no wire kind")
        out.append((f.name, f.metadata[_WIRE]))
    _SCHEMAS[cls] = tuple(out)
    return _SCHEMAS[cls]


def to_wire(message) -> dict:
    """The fields of a message as plain values, in wire order (encoders trust their input and
    only coerce: numpy scalars to Python ones, sequences to arrays)."""
    out = {}
    name = ""
    try:
        for name, kind in schema(type(message)):
            value = getattr(message, name)
            if kind.omit and _is_default(value, kind.default()):
                continue
            out[name] = None if value is None and kind.nullable else kind.encode(value, message)
    except ValueError as e:
        raise ValueError(f"{type(message).__name__}.{name}: {e}") from None
    return out


def _is_default(value, default) -> bool:
    if isinstance(value, np.ndarray) or isinstance(default, np.ndarray):
        return False
    return type(value) is type(default) and value == default


def _decode_field(kind: Kind, raw, got: dict, fail: Where):
    value = None if raw is None and kind.nullable else kind.decode(raw, got, fail)
    if kind.check is not None:
        problem = kind.check(value, got)
        if problem is not None:
            raise fail(*problem)
    return value


# (class, path) -> (name, kind, Where) per field; the paths are few (message types, nested names)
_PLANS: dict[tuple[type, str], tuple[tuple[str, Kind, Where], ...]] = {}


def _plan(cls: type, where: str) -> tuple[tuple[str, Kind, Where], ...]:
    plan = _PLANS.get((cls, where))
    if plan is None:
        plan = tuple((name, kind, Where(f"{where}.{name}")) for name, kind in schema(cls))
        _PLANS[(cls, where)] = plan
    return plan


def from_wire(cls: type, m, where: str, header: tuple[str, ...] = ()):
    """A ``cls`` from the map ``m`` of its fields, checked field by field in wire order
    (``where``: the path for error reasons; ``header``: keys of ``m`` that are not fields,
    all present)."""
    if not isinstance(m, dict):
        raise ProtocolError(f"{where}: not a map", type(m).__name__)
    got: dict = {}
    present = 0
    for name, kind, fail in _plan(cls, where):
        if name not in m:
            if not kind.omit:
                raise fail("missing")
            got[name] = kind.default()
            continue
        got[name] = _decode_field(kind, m[name], got, fail)
        present += 1
    if len(m) != present + len(header):
        extra = set(m).difference(got, header)
        raise ProtocolError(f"{where}: unknown field", ", ".join(sorted(map(str, extra))))
    return cls(**got)
