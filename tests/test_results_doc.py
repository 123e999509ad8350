"""docs/results.md is generated from docs/results/*.json (benchmarks/make_results.py): it is
the generator's output, the generator is deterministic, and a table file is checked."""

from __future__ import annotations

import importlib.util
import json
import re
import subprocess
import sys

import pytest

from hmpcc_launch.results_io import MACHINE, ResultsError, read_table, write_table

from .conftest import ROOT


def _generator():
    spec = importlib.util.spec_from_file_location("make_results",
                                                  ROOT / "benchmarks" / "make_results.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_results_md_is_the_generators_output():
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "make_results.py"), "--check"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr  # else: run `make results`


def test_rendering_twice_gives_the_same_text():
    gen = _generator()
    assert gen.render(gen.load_tables()) == gen.render(gen.load_tables())


def test_every_table_names_its_command_and_machine():
    tables = _generator().load_tables()
    assert len(tables) >= 15
    for name, t in tables:
        assert t["command"].strip() and t["machine"].strip() and t["measured"].strip(), name
        assert all(len(row) == len(t["columns"]) for row in t["rows"]), name


def test_the_targets_table_quotes_the_tables_it_names():
    """The targets table is compiled by hand: each of its counts (a/b) and numbers must be in
    the tables its last column names, so a re-measured table cannot leave it stale."""
    results = ROOT / "docs" / "results"
    targets = read_table(results / "safety_targets.json")
    assert len(targets["rows"]) >= 10
    for row in targets["rows"]:
        sources = [results / f"{name.strip()}.json" for name in row[-1].split(";")]
        text = re.sub(r"(\d+) of (\d+)", r"\1/\2",
                      " ".join(path.read_text(encoding="utf-8") for path in sources))
        figures = re.findall(r"\d+/\d+|\d+(?:\.\d+)?", row[2])
        assert figures, row
        for figure in figures:
            assert figure in text, (figure, row[0], row[-1])


def test_a_table_written_by_a_benchmark_renders(tmp_path):
    def write():
        return write_table("speed_tiny", command="benchmarks/bench_x.py --n 3", machine=MACHINE,
                           columns=["robots", "ms | step", "E"], rows=[[3, 1.23456, None]],
                           notes=["A note."], title="Tiny", section="speed",
                           formats={"ms | step": ".2f"}, directory=tmp_path)

    path = write()
    assert path == tmp_path / "speed_tiny.json"
    first = path.read_text()
    write()
    assert path.read_text() == first  # the same table, the same bytes
    table = read_table(path)
    assert table["rows"] == [[3, 1.23456, None]] and table["notes"] == ["A note."]
    text = _generator().render([("speed_tiny", table)])
    assert "| robots | ms \\| step | E |" in text  # a "|" in a cell is escaped
    assert "| 3 | 1.23 | - |" in text  # the column's format; null as "-"
    assert "`benchmarks/bench_x.py --n 3`" in text and MACHINE in text
    assert "measured with the current code" in text


@pytest.mark.parametrize("change, key", [
    (lambda t: t.pop("command"), "command"),
    (lambda t: t.update(section="misc"), "section"),
    (lambda t: t["rows"].append([1, 2]), "rows[1]"),
    (lambda t: t.update(formats={"nope": ".2f"}), "formats"),
    (lambda t: t.update(colour="red"), "colour"),
    (lambda t: t.update(notes="one string"), "notes"),
])
def test_a_bad_table_is_refused_naming_its_file_and_key(tmp_path, change, key):
    table = {"title": "T", "section": "speed", "command": "c", "machine": "m",
             "measured": "the current code", "columns": ["a"], "rows": [[1]]}
    change(table)
    path = tmp_path / "bad_table.json"
    path.write_text(json.dumps(table))
    with pytest.raises(ResultsError) as e:
        read_table(path)
    assert str(path) in str(e.value) and key in str(e.value)
