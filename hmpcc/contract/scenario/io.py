"""Reading and writing scenarios: built-in names, TOML files, command-line overrides."""

from __future__ import annotations

import importlib.resources
import json
import os
import re
import tomllib
from collections.abc import Sequence
from pathlib import Path

import tomli_w

from hmpcc.contract.scenario.config import Scenario, ScenarioError
from hmpcc.contract.scenario.limits import MAX_FILE_BYTES
from hmpcc.contract.scenario.replay import absolute_tracks
from hmpcc.contract.scenario.resolve import plain, resolve
from hmpcc.contract.scenario.validate import scenario_from_dict

_SCENARIOS = "scenarios"  # folder of the built-in scenarios, in hmpcc/contract


def scenario_to_dict(s: Scenario) -> dict:
    """The resolved scenario as a TOML-shaped dict: every field, defaults included, no None."""
    return plain(resolve(s))


def dump_scenario(s: Scenario, path: str | os.PathLike) -> None:
    """Write the resolved scenario to `path` as TOML (floats round-trip bit-identically)."""
    d = scenario_to_dict(s)
    header = (
        f"# Scenario {d['name']!r}, resolved: every field written, random parts made explicit.\n"
        "# Running this file reproduces the run it was written for.\n\n"
    )
    Path(path).write_text(header + _compact(tomli_w.dumps(d)), encoding="utf-8")


# An innermost array of numbers as tomli_w writes it: one item per line.  Strings never hold a
# raw newline in tomli_w's output (it escapes them), so only arrays match.
_NUMBER_ARRAY = re.compile(r"\[\n((?:[ ]+[-+0-9.eE]+,\n)+)[ ]*\]")


def _compact(text: str) -> str:
    """tomli_w's output with each innermost array of numbers on one line: [x, y] rows."""

    def one_line(m: re.Match) -> str:
        items = (item.strip() for item in m.group(1).split(",\n"))
        return "[" + ", ".join(item for item in items if item) + "]"

    return _NUMBER_ARRAY.sub(one_line, text)


def _builtin_dir():
    return importlib.resources.files("hmpcc.contract").joinpath(_SCENARIOS)


def builtin_names() -> tuple[str, ...]:
    """The names of the built-in scenarios (hmpcc/contract/scenarios/NAME.toml), sorted."""
    names = (f.name[: -len(".toml")] for f in _builtin_dir().iterdir() if f.name.endswith(".toml"))
    return tuple(sorted(names))


def load_scenario(source: str | os.PathLike) -> Scenario:
    """A validated (unresolved) scenario from a built-in name or a TOML file path.

    A string that is a built-in name (see `builtin_names`) loads hmpcc/contract/scenarios/NAME.toml;
    anything else is a path.  Raises `ScenarioError` for a missing file, bad TOML, unknown keys
    or bad values, naming the file and the dotted key.
    """
    if isinstance(source, str) and source in builtin_names():
        label = f"{source}.toml"
        text = _builtin_dir().joinpath(label).read_text(encoding="utf-8")
        folder = os.fspath(_builtin_dir())  # a built-in scene names its shipped track file
    else:
        label = os.fspath(source)
        text = _read_text(label)
        folder = os.path.dirname(os.path.abspath(label))
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{label}: invalid TOML: {e}") from None
    except RecursionError:
        raise ScenarioError(f"{label}: invalid TOML: arrays or tables nested too deeply") from None
    return scenario_from_dict(absolute_tracks(d, folder), source=label)


def parse_setting(text: str) -> tuple[str, object]:
    """``KEY=VALUE`` of ``--set`` as (dotted key, value): the value read as a TOML value
    (``0.01``, ``true``, ``[1, 2]``, ``"x"``), or else taken as a string (``static``,
    ``examples.lloyd:LloydController``).  Raises `ScenarioError` for a malformed setting.

    >>> parse_setting("controller.alpha=0.01"), parse_setting("controller.predictor=static")
    (('controller.alpha', 0.01), ('controller.predictor', 'static'))
    """
    key, eq, raw = text.partition("=")
    key = key.strip()
    if not eq or not key or not all(_KEY_PART.fullmatch(p) for p in key.split(".")):
        raise ScenarioError(
            f"--set {text!r}: expected KEY=VALUE with a dotted scenario key, "
            "e.g. controller.alpha=0.01"
        )
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key, value


_KEY_PART = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")


def setting_text(key: str, value) -> str:
    """``KEY=VALUE`` with the value written back as a one-line TOML value (inline tables and
    arrays): how a setting was understood; `parse_setting` reads it back to the same pair."""
    return f"{key}={_inline_toml(value)}"


def _inline_toml(v) -> str:
    if isinstance(v, dict):
        items = (f"{k if _KEY_PART.fullmatch(k) else json.dumps(k)} = {_inline_toml(x)}"
                 for k, x in v.items())
        return "{ " + ", ".join(items) + " }" if v else "{}"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_inline_toml(x) for x in v) + "]"
    return tomli_w.dumps({"v": v}).strip()[4:]


def _put(d: dict, key: str, value) -> None:
    """Set dotted `key` of the TOML-shaped dict `d` to `value` (tables made as needed)."""
    *tables, last = key.split(".")
    for i, name in enumerate(tables):
        sub = d.setdefault(name, {})
        if not isinstance(sub, dict):
            where = ".".join(tables[: i + 1])
            raise ScenarioError(f"--set {key}: {where} is not a table, it has no key {last!r}")
        d = sub
    d[last] = value


def _read_text(label: str) -> str:
    """The text of a scenario file: a regular file of at most MAX_FILE_BYTES, in UTF-8."""
    path = Path(label)
    try:
        if path.exists() and not path.is_file():  # a folder, a FIFO (a read that never ends)
            raise ScenarioError(f"{label}: not a regular file")
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ScenarioError(f"{label}: {size} bytes, more than the stated limit of "
                                f"{MAX_FILE_BYTES} bytes for a scenario file")
        data = path.read_bytes()[: MAX_FILE_BYTES + 1]
    except OSError as e:
        known = ", ".join(builtin_names())
        raise ScenarioError(
            f"{label}: cannot read the scenario ({e.strerror}); "
            f"give a built-in name ({known}) or a path to a TOML file"
        ) from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ScenarioError(f"{label}: not UTF-8 text (byte {e.start}: {e.reason}); "
                            "a scenario file is TOML, which is UTF-8") from None


def with_overrides(
    s: Scenario,
    *,
    seed: int | None = None,
    robots: int | None = None,
    humans: int | None = None,
    duration: float | None = None,
    controller: str | None = None,
    dynamics: str | None = None,
    settings: Sequence[tuple[str, object]] = (),
) -> Scenario:
    """The command line's overrides applied to `s`, then resolved (None leaves a field alone).

    `settings` are ``--set`` pairs (dotted key, value, see `parse_setting`), applied first, in
    order; the named overrides then apply over them.  The rule: overrides apply to `s` as it
    stands, then `resolve` draws whatever is still random.  So pass the scenario as loaded
    (unresolved): a new `seed` then re-draws exactly the parts the file leaves random, and
    keeps what the file writes out.  A resolved scenario (a run's scenario.toml) has nothing
    random left, so a new seed changes only the human motion and noise streams.  A changed
    `robots` or `humans` count (also by ``--set robots.count=…``) drops an `initial` of the
    wrong length, which is then drawn.  Explicit input bounds stay when `dynamics` changes
    (every model has 2 inputs).  Bad values raise `ScenarioError` naming the key, e.g.
    ``robots.count``, validated exactly as the file is.
    """
    d = plain(s)
    for key, value in settings:
        _put(d, key, value)
    if seed is not None:
        d["seed"] = seed
    if duration is not None:
        d["duration"] = duration
    def table(name: str) -> dict:  # a --set that made it no table is reported by validation
        t = d.setdefault(name, {})
        return t if isinstance(t, dict) else {}

    if controller is not None:
        table("controller")["kind"] = controller
    if dynamics is not None:
        table("robots")["dynamics"] = dynamics
    set_keys = {k for k, _ in settings}
    for key, count in (("robots", robots), ("humans", humans)):
        if count is not None:
            table(key)["count"] = count
        elif f"{key}.count" not in set_keys:
            continue
        initial = table(key).get("initial")
        if f"{key}.initial" not in set_keys and isinstance(initial, list) \
                and len(initial) != table(key).get("count"):
            del table(key)["initial"]
    source = f"scenario {s.name!r} with overrides"
    if settings:
        source += " (" + ", ".join(f"--set {setting_text(k, v)}" for k, v in settings) + ")"
    return resolve(scenario_from_dict(d, source=source))
