"""The declarative field specs of the scenario: each dataclass field carries its TOML parser.

A field is declared once, with its default and its check together::

    horizon: int = setting(10, integer(1))  # T

`table(cls)` then parses a TOML table into `cls` from the parsers of its fields: unknown keys
are refused, fields without a default are required, absent ones take the default.  Every
parser takes (dotted key, raw value) and returns the typed value, or raises `Invalid` naming
the key; the caller adds the file.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import MISSING, field, fields

import numpy as np
import shapely

from hmpcc.contract.scenario.plugins import is_reference
from hmpcc.model.tolerances import RELATIVE_EPS

Point = tuple[float, float]
Polygon = tuple[Point, ...]

class Invalid(Exception):
    """A bad value at a dotted key; turned into a ScenarioError that also names the file."""

    def __init__(self, key: str, msg: str):
        super().__init__(key, msg)
        self.key = key
        self.msg = msg


def setting(default=MISSING, parse=None, *, factory=None):
    """A dataclass field and its parser: `default` (or a `factory` dataclass, parsed as a table).

    Without a default the field is required in its table.
    """
    if factory is not None:
        return field(default_factory=factory, metadata={"parse": parse or table(factory)})
    if parse is None:
        raise TypeError("a setting needs a parser")
    return field(default=default, metadata={"parse": parse})


# -- value parsers ---------------------------------------------------------------------------


def _show(v) -> str:
    """A short TOML-like rendering of a raw value for error messages."""
    if isinstance(v, bool | np.bool_):
        return f"{str(bool(v)).lower()} (a bool)"
    if isinstance(v, dict):
        return "a table"
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool | np.bool_)


def _is_real(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool | np.bool_)


def _is_list(v) -> bool:
    return isinstance(v, list | tuple)


def integer(lo: int):
    what = "a non-negative integer" if lo == 0 else f"an integer >= {lo}"

    def parse(key, v):
        if not _is_int(v) or v < lo:
            raise Invalid(key, f"must be {what}, got {_show(v)}")
        return int(v)

    return parse


def number(*, gt: float | None = None, ge: float | None = None, lt: float | None = None):
    if gt == 0 and lt is None:
        what = "a positive number"
    elif ge == 0 and lt is None:
        what = "a non-negative number"
    elif gt is not None and lt is not None:
        what = f"a number in ({gt:g}, {lt:g})"
    elif ge is not None and lt is not None:
        what = f"a number in [{ge:g}, {lt:g})"
    else:
        what = "a finite number"

    def parse(key, v):
        ok = _is_real(v) and math.isfinite(v)
        ok = ok and (gt is None or v > gt) and (ge is None or v >= ge) and (lt is None or v < lt)
        if not ok:
            raise Invalid(key, f"must be {what}, got {_show(v)}")
        return float(v)

    return parse


def flag(key, v) -> bool:
    """A TOML boolean (true / false), nothing else (not 0 / 1)."""
    if not isinstance(v, bool | np.bool_):
        raise Invalid(key, f"must be true or false, got {_show(v)}")
    return bool(v)


def choice(options: tuple[str, ...]):
    def parse(key, v):
        if not isinstance(v, str) or v not in options:
            names = ", ".join(repr(o) for o in options)
            raise Invalid(key, f"must be one of {names}, got {_show(v)}")
        return v

    return parse


def choice_or_reference(options: tuple[str, ...]):
    """One of `options`, or a user's ``package.module:Name`` (its spelling only: it is imported
    where it runs, see `hmpcc.contract.scenario.plugins`)."""

    def parse(key, v):
        if not isinstance(v, str) or not (v in options or is_reference(v)):
            names = ", ".join(repr(o) for o in options)
            raise Invalid(key, f"must be one of {names} or a 'package.module:Name' of your own, "
                               f"got {_show(v)}")
        return v

    return parse


def text(key, v):
    if not isinstance(v, str) or not v:
        raise Invalid(key, f"must be a non-empty string, got {_show(v)}")
    return v


def optional(parse):
    """None stands for "not given" (TOML cannot write it; a dict from code may)."""

    def parse_optional(key, v):
        return None if v is None else parse(key, v)

    return parse_optional


def vector(key, v, what="a list of numbers") -> tuple[float, ...]:
    if not _is_list(v) or not all(_is_real(x) and math.isfinite(x) for x in v):
        raise Invalid(key, f"must be {what}, got {_show(v)}")
    return tuple(float(x) for x in v)


def inputs(key, v) -> tuple[float, ...]:
    out = vector(key, v, "a list of numbers (one per input)")
    if not out:
        raise Invalid(key, "must not be empty")
    return out


def point(key, v) -> Point:
    out = vector(key, v, "[x, y] (2 numbers)")
    if len(out) != 2:
        raise Invalid(key, f"must be [x, y] (2 numbers), got {_show(v)}")
    return out


def polygon(key, v) -> Polygon:
    if not _is_list(v) or len(v) < 3:
        raise Invalid(key, f"must be a polygon, a list of >= 3 [x, y] vertices, got {_show(v)}")
    pts = tuple(point(f"{key}[{i}]", p) for i, p in enumerate(v))
    poly = shapely.Polygon(pts)
    if not shapely.is_valid(poly):
        raise Invalid(key, f"is not a valid polygon ({shapely.is_valid_reason(poly)})")
    if not poly.area > 0.0:
        raise Invalid(key, "has zero area")
    return pts


def cov(key, v) -> tuple[Point, Point]:
    if not _is_list(v) or len(v) != 2:
        raise Invalid(key, f"must be a 2 x 2 matrix [[a, b], [b, c]], got {_show(v)}")
    (a, b), (c, d) = (point(f"{key}[{i}]", row) for i, row in enumerate(v))
    if abs(b - c) > RELATIVE_EPS * (abs(b) + abs(c)):
        raise Invalid(key, f"must be symmetric, got {_show(v)}")
    if not (a > 0.0 and a * d - b * c > 0.0):
        raise Invalid(key, f"must be positive definite, got {_show(v)}")
    return ((a, b), (c, d))


def rows(lengths: tuple[int, ...], what: str):
    def parse(key, v):
        if not _is_list(v):
            raise Invalid(key, f"must be a list of rows {what}, got {_show(v)}")
        out = tuple(vector(f"{key}[{i}]", row, what) for i, row in enumerate(v))
        for i, row in enumerate(out):
            if len(row) not in lengths:
                raise Invalid(f"{key}[{i}]", f"must be {what}, got {_show(v[i])}")
        return out

    return parse


def list_of(parse_item, what: str = "a list"):
    def parse(key, v):
        if not _is_list(v):
            raise Invalid(key, f"must be {what}, got {_show(v)}")
        return tuple(parse_item(f"{key}[{i}]", x) for i, x in enumerate(v))

    return parse


def field_parsers(cls) -> dict:
    """{field name: parser} of a dataclass declared with `setting` (TypeError if one lacks it)."""
    out = {}
    for f in fields(cls):
        if "parse" not in f.metadata:
            raise TypeError(f"{cls.__name__}.{f.name} is not declared with setting()")
        out[f.name] = f.metadata["parse"]
    return out


def table(cls):
    """Parse a TOML table into `cls`; unknown keys are refused, absent keys take the default."""
    spec = field_parsers(cls)
    required = [f.name for f in fields(cls) if MISSING is f.default is f.default_factory]

    def parse(key, v):
        if not isinstance(v, dict):
            raise Invalid(key, f"must be a table, got {_show(v)}")
        prefix = f"{key}." if key else ""
        for k in v:
            if k not in spec:
                known = ", ".join(spec)
                raise Invalid(f"{prefix}{k}", f"unknown key (known keys: {known})")
        for k in required:
            if k not in v:
                raise Invalid(f"{prefix}{k}", "missing")
        return cls(**{k: spec[k](f"{prefix}{k}", x) for k, x in v.items()})

    return parse
