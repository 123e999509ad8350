"""Results tables as data: one JSON file per table under docs/results/, which
`benchmarks/make_results.py` renders into docs/results.md (the format is described there).

A benchmark that produces a table writes it with `write_table`, so the document is regenerated,
never edited by hand::

    write_table("speed_lockstep", command="benchmarks/bench_distributed.py --parts d",
                machine=MACHINE, columns=["robots", "ms per step"], rows=[[100, 314.0]],
                title="Lockstep at scale", section="speed")
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

RESULTS_DIR = Path(__file__).resolve().parent.parent / "docs" / "results"
MACHINE = "2-core Linux x86_64 VM, Python 3.11"
CURRENT = "the current code"  # `measured` of a table re-run at the state the document describes
SECTIONS = {  # section id -> heading, in the document's order
    "paper": "The paper's experiments",
    "safety": "Safety",
    "speed": "Speed and scale",
}
_NAME = re.compile(r"^[a-z0-9][a-z0-9_]*$")
_REQUIRED = ("title", "section", "command", "machine", "measured", "columns", "rows")
_OPTIONAL = ("order", "notes", "formats", "figures")
_KEYS = ("title", "section", "order", "command", "machine", "measured", "columns", "rows",
         "formats", "figures", "notes")  # the order of a file's keys
_DEFAULTS = {"order": 0, "formats": {}, "figures": [], "notes": []}


class ResultsError(ValueError):
    """A results table that cannot be rendered; the message names the file and the key."""


def write_table(name: str, command: str, machine: str, columns, rows, notes=(), *,
                title: str, section: str, measured: str = CURRENT, order: int = 0,
                formats: dict[str, str] | None = None, figures=(),
                directory: Path | None = None) -> Path:
    """Write table `name` to ``<directory>/<name>.json`` (docs/results/ by default).

    `rows` hold strings, numbers or None (shown as "-"); `notes` are Markdown paragraphs
    shown under the table; `formats` maps a column to
    a format spec for its numbers (``".3f"``); `figures` are ``(path, caption)`` pairs, paths
    relative to the repository.  The file is checked as `read_table` checks it.
    """
    table = {
        "title": title, "section": section, "order": int(order), "command": command,
        "machine": machine, "measured": measured, "columns": list(columns),
        "rows": [list(r) for r in rows], "formats": dict(formats or {}),
        "notes": [notes] if isinstance(notes, str) else list(notes),
        "figures": [{"path": str(p), "caption": c} for p, c in figures],
    }
    path = (directory or RESULTS_DIR) / f"{name}.json"
    check_table(table, path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(dump_table(table), encoding="utf-8")
    return path


def dump_table(table: dict) -> str:
    """The file's text: a fixed key order, one row (and one paragraph of notes) per line, so a
    changed row is a one-line diff."""
    parts = []
    for key in _KEYS:
        value = table.get(key, _DEFAULTS.get(key))
        if key in ("rows", "notes") and value:
            body = ",\n".join(f"    {json.dumps(v, ensure_ascii=False)}" for v in value)
            parts.append(f"  {json.dumps(key)}: [\n{body}\n  ]")
        else:
            parts.append(f"  {json.dumps(key)}: {json.dumps(value, ensure_ascii=False)}")
    return "{\n" + ",\n".join(parts) + "\n}\n"


def read_table(path: Path) -> dict:
    """A table file, checked; a bad one raises ResultsError naming the file and the key."""
    try:
        table = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise ResultsError(f"{path}: cannot read it as JSON ({e})") from None
    check_table(table, Path(path))
    for key, default in _DEFAULTS.items():
        table.setdefault(key, default)
    return table


def check_table(table, path: Path) -> None:
    """Raise ResultsError unless `table` is a well-formed table (see make_results' format)."""
    def bad(key: str, problem: str) -> ResultsError:
        return ResultsError(f"{path}: {key} {problem}")

    if not _NAME.match(path.stem):
        raise bad("(file name)", "must be lowercase letters, digits and _ (it is the table's id)")
    if not isinstance(table, dict):
        raise bad("(top level)", "must be an object")
    for key in table:
        if key not in _REQUIRED + _OPTIONAL:
            raise bad(key, f"is not a key of a table (keys: {', '.join(_REQUIRED + _OPTIONAL)})")
    for key in _REQUIRED:
        if key not in table:
            raise bad(key, "is missing")
    for key in ("title", "command", "machine", "measured"):
        if not isinstance(table[key], str) or not table[key].strip():
            raise bad(key, "must be a non-empty string")
    if table["section"] not in SECTIONS:
        raise bad("section", f"must be one of {', '.join(SECTIONS)}, got {table['section']!r}")
    columns = table["columns"]
    if not (isinstance(columns, list) and columns and all(isinstance(c, str) for c in columns)):
        raise bad("columns", "must be a non-empty list of strings")
    if not isinstance(table["rows"], list):
        raise bad("rows", "must be a list of rows")
    for i, row in enumerate(table["rows"]):
        if not isinstance(row, list) or len(row) != len(columns):
            raise bad(f"rows[{i}]", f"must be a list of {len(columns)} cells, one per column")
        for cell in row:
            if isinstance(cell, bool) or not (cell is None or isinstance(cell, str | int | float)):
                raise bad(f"rows[{i}]", f"has a cell that is not text or a number: {cell!r}")
            if isinstance(cell, float) and not math.isfinite(cell):
                raise bad(f"rows[{i}]", "has a number that is not finite")
    formats = table.get("formats", {})
    if not isinstance(formats, dict) or any(c not in columns for c in formats):
        raise bad("formats", "must map column names to format specs")
    for column, spec in formats.items():
        try:
            format(1.0, spec)
        except (TypeError, ValueError):
            raise bad(f"formats.{column}", f"is not a format spec: {spec!r}") from None
    if not isinstance(table.get("order", 0), int):
        raise bad("order", "must be an integer")
    notes = table.get("notes", [])
    if not isinstance(notes, list) or not all(isinstance(n, str) for n in notes):
        raise bad("notes", "must be a list of Markdown paragraphs (strings)")
    figures = table.get("figures", [])
    if not isinstance(figures, list) or not all(
            isinstance(f, dict) and set(f) == {"path", "caption"} for f in figures):
        raise bad("figures", "must be a list of {\"path\", \"caption\"}")
