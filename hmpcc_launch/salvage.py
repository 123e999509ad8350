"""The run folder of a world that died: CSVs cut to whole steps, a summary marked incomplete.

The world writes each step's rows in one write as it records them (world.recorder), states
before metrics, so a metrics row for step k means that states.csv holds all of step k.  After
the world died without its summary, `salvage_run` cuts states.csv and metrics.csv after the last
step that metrics.csv holds whole, drops a cut-off last line of the other CSVs, and writes a
summary.json with ``"complete": false`` and what the files tell (docs/design.md §8): the
contacts and proxemic shares are replayed from states.csv by the world's own `ContactLog`.  The
launcher does this without loading the simulation.
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

import numpy as np

from hmpcc.contract.scenario import Scenario
from world.contacts import ContactLog

_TAIL = 1 << 20  # [bytes] the first tail read when cutting a CSV (a whole step is far less)
_DISTANCES = ("robot_human", "robot_obstacle", "robot_robot")


def _step_of(line: bytes) -> int | None:
    head = line.split(b",", 1)[0]
    return int(head) if head.isdigit() else None


def _end_of_rows_up_to(path: Path, last: int | None) -> int:
    """The offset just after the last whole line whose step is <= `last` (the header's end for
    None), reading the file's tail only (rows come in step order)."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        header = f.readline()
        header_end = len(header) if header.endswith(b"\n") else 0
        if last is None:
            return header_end
        tail = _TAIL
        while True:
            start = max(0, size - tail)
            f.seek(start)
            data = f.read(size - start)
            end = len(data)
            while True:
                nl = data.rfind(b"\n", 0, end)
                if nl < 0:
                    break
                line_start = data.rfind(b"\n", 0, nl) + 1
                if line_start == 0 and start > 0:
                    break  # this line may begin before the block: read a longer tail
                step = _step_of(data[line_start:nl])
                if step is not None and step <= last:
                    return start + nl + 1
                end = line_start
            if start == 0:
                return header_end
            tail *= 2


def _cut(path: Path, last: int | None) -> None:
    """Truncate a CSV (step in the first column) after the rows of step `last` (None: after the
    header); a cut-off last line goes too."""
    if path.exists():
        keep = _end_of_rows_up_to(path, last)
        if keep < path.stat().st_size:
            os.truncate(path, keep)


def _metrics(out: Path) -> tuple[int | None, dict | None, dict]:
    """(last whole step, its row, minimum distances) of metrics.csv, streamed."""
    path = out / "metrics.csv"
    mins: dict = dict.fromkeys(_DISTANCES)
    if not path.exists():
        return None, None, mins
    last = row = None
    with open(path, newline="") as f:
        header = next(csv.reader([f.readline()]), [])
        for line in f:
            if not line.endswith("\n"):
                break  # cut off by the world's death
            values = next(csv.reader([line]), [])
            if len(values) != len(header) or not values[0].isdigit():
                continue
            row = dict(zip(header, values, strict=True))
            last = int(values[0])
            for name in _DISTANCES:
                x = _number(row, f"min_{name}")
                if x is not None and (mins[name] is None or x < mins[name]):
                    mins[name] = x
    return last, row, mins


def _number(row: dict | None, key: str) -> float | None:
    try:
        x = float(row[key])  # type: ignore[index]
    except (TypeError, KeyError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _contacts(out: Path, scenario: Scenario, last: int | None) -> ContactLog:
    """The world's contact log replayed from states.csv's steps up to `last` (its rows hold the
    ground truth the world judged, written with repr: the same numbers)."""
    log = ContactLog(scenario.robots.radius, scenario.humans.radius, scenario.dt)
    path = out / "states.csv"
    if last is None or not path.exists():
        return log
    step, rows = None, {"robot": [], "human": []}

    def flush():
        if step is not None:
            robots, humans = (np.array(rows[k], float).reshape(-1, 3) for k in ("robot", "human"))
            log.update(step, robots[:, 0].astype(int), robots[:, 1:], humans[:, 0].astype(int),
                       humans[:, 1:])

    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            k = int(row["step"])
            if k > last:
                break
            if k != step:
                flush()
                step, rows = k, {"robot": [], "human": []}
            rows[row["kind"]].append((int(row["id"]), float(row["x"]), float(row["y"])))
    flush()
    return log


def salvage_run(out: Path, scenario: Scenario, reason: str, mode: str) -> dict:
    """Cut the CSVs of run folder `out` to whole steps and write its summary.json with
    ``"complete": false``, `reason` (what happened to the world) as ``error``; the summary."""
    out = Path(out)
    last, row, mins = _metrics(out)
    for name in ("metrics.csv", "states.csv", "plans.csv", "predictions.csv"):
        _cut(out / name, last)
    contacts = _contacts(out, scenario, last)
    summary = {
        "scenario": scenario.name,
        "controller": scenario.controller.kind,
        "seed": scenario.seed,
        "steps": last if last is not None else 0,
        "robots": scenario.robots.count,
        "humans": scenario.humans.count,
        "dynamics": scenario.robots.dynamics,
        "success": None,  # unknown: judged by the world, which died
        "safe": None,
        "failures": None,
        "final": {k: _number(row, k) for k in ("H", "E", "Hr")},
        "min_distances": mins,
        "contacts": contacts.contacts,
        "proxemics": contacts.proxemics(),
        "mode": mode,
        "complete": False,
        "error": reason,
    }
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2) + "\n")
    os.replace(tmp, out / "summary.json")
    return summary
