"""Reading and writing scenarios: built-in names, TOML files, command-line overrides."""

from __future__ import annotations

import importlib.resources
import os
import re
import tomllib
from pathlib import Path

import tomli_w

from hmpcc.contract.scenario.config import Scenario, ScenarioError
from hmpcc.contract.scenario.limits import MAX_FILE_BYTES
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
    else:
        label = os.fspath(source)
        text = _read_text(label)
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{label}: invalid TOML: {e}") from None
    except RecursionError:
        raise ScenarioError(f"{label}: invalid TOML: arrays or tables nested too deeply") from None
    return scenario_from_dict(d, source=label)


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
) -> Scenario:
    """The command line's overrides applied to `s`, then resolved (None leaves a field alone).

    The rule: overrides apply to `s` as it stands, then `resolve` draws whatever is still
    random.  So pass the scenario as loaded (unresolved): a new `seed` then re-draws exactly
    the parts the file leaves random, and keeps what the file writes out.  A resolved scenario
    (a run's scenario.toml) has nothing random left, so a new seed changes only the human
    motion and noise streams.  A changed `robots` or `humans` count drops an `initial` of the
    wrong length, which is then drawn.  Explicit input bounds stay when `dynamics` changes
    (every model has 2 inputs).  Bad values raise `ScenarioError` naming the key, e.g.
    ``robots.count``.
    """
    d = plain(s)
    if seed is not None:
        d["seed"] = seed
    if duration is not None:
        d["duration"] = duration
    if controller is not None:
        d["controller"]["kind"] = controller
    if dynamics is not None:
        d["robots"]["dynamics"] = dynamics
    for key, count in (("robots", robots), ("humans", humans)):
        if count is None:
            continue
        d[key]["count"] = count
        initial = d[key].get("initial")
        if initial is not None and len(initial) != count:
            del d[key]["initial"]
    return resolve(scenario_from_dict(d, source=f"scenario {s.name!r} with overrides"))
