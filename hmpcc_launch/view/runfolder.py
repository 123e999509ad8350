"""A finished run folder read back step by step (docs/design.md §8, run outputs).

scenario.toml, states.csv and metrics.csv are needed; plans.csv, predictions.csv and
summary.json are used when present.  Floats are parsed from their repr, so they are the values
the run wrote, bit for bit.

A run folder may come from anyone, so it is read as untrusted input: only regular files (a
symlink is refused, wherever it points: no ``/dev/zero``, nothing outside the folder), each of
at most `MAX_FILE_BYTES`; every column the view uses must be there and numeric, steps and ids
whole numbers, and summary.json's ``failures`` rows of the documented types.  Anything else is
a `RunFolderError` that names the file and the field, never a traceback.
"""

from __future__ import annotations

import bisect
import csv
import io
import json
import math
import os
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hmpcc.contract.scenario import Scenario, ScenarioError, load_scenario
from hmpcc_launch.view.scene import Agents, Prediction

MAX_FILE_BYTES = 512 * 2**20  # [bytes] a file of a run folder (an hour of 50 robots: ~150 MB)
MAX_STEP = 2**53  # steps and ids are whole numbers that a float64 holds exactly
# the columns the view reads, and which of them hold whole numbers
COLUMNS = {
    "states.csv": (("step", "t", "kind", "id", "x", "y", "theta"), ("step", "id")),
    "metrics.csv": (("step", "t", "H", "E"), ("step",)),
    "plans.csv": (("step", "robot", "j", "x", "y"), ("step", "robot", "j")),
    "predictions.csv": (("step", "robot", "human", "j", "x", "y", "sxx", "sxy", "syy"),
                        ("step", "robot", "human", "j")),
}
_TEXT_COLUMNS = {"kind"}


class RunFolderError(ValueError):
    """A folder that is not a (readable) run folder."""


def read_file(path: Path, limit: int = MAX_FILE_BYTES) -> bytes:
    """The bytes of a regular file of at most `limit` bytes (RunFolderError otherwise: a
    symlink, a device, a fifo, a folder, a file too large)."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError as e:
        why = "a symlink (refused)" if os.path.islink(path) else e.strerror
        raise RunFolderError(f"{path}: cannot read: {why}") from None
    with os.fdopen(fd, "rb") as f:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise RunFolderError(f"{path}: not a regular file")
        if st.st_size > limit:
            raise RunFolderError(f"{path}: {st.st_size} bytes, more than the {limit} a run "
                                 "folder's file may have")
        data = f.read(limit + 1)
    if len(data) > limit:
        raise RunFolderError(f"{path}: more than {limit} bytes")
    return data


def read_columns(path: Path) -> dict[str, np.ndarray]:
    """A CSV file as columns: float arrays (empty cells NaN), or str arrays when not numeric;
    the columns of `COLUMNS` are checked (present, numeric, whole numbers where they must)."""
    try:
        rows = list(csv.reader(io.StringIO(read_file(path).decode("utf-8"), newline="")))
    except (UnicodeDecodeError, csv.Error) as e:
        raise RunFolderError(f"{path}: not a CSV file ({e})") from None
    if not rows:
        raise RunFolderError(f"{path}: empty file")
    header, body = rows[0], rows[1:]
    if len(set(header)) != len(header):
        raise RunFolderError(f"{path}: a column name appears twice")
    bad = next((i for i, r in enumerate(body) if len(r) != len(header)), None)
    if bad is not None:
        raise RunFolderError(f"{path}: row {bad + 2} has {len(body[bad])} cells, the header "
                             f"{len(header)}")
    cols = list(zip(*body, strict=True)) if body else [()] * len(header)
    out = {}
    for name, col in zip(header, cols, strict=True):
        try:
            out[name] = np.array([float(v) if v else math.nan for v in col], float)
        except ValueError:
            out[name] = np.array(col, dtype=str)
    _check_columns(path, out)
    return out


def _check_columns(path: Path, cols: dict[str, np.ndarray]) -> None:
    needed, whole = COLUMNS.get(path.name, ((), ()))
    for name in needed:
        if name not in cols:
            raise RunFolderError(f"{path}: no column {name!r}")
        if name not in _TEXT_COLUMNS and cols[name].dtype.kind != "f":
            raise RunFolderError(f"{path}: column {name!r} holds text where numbers belong")
    for name in whole:
        c = cols[name]
        if len(c) and not (np.isfinite(c).all() and (c == np.round(c)).all()
                           and np.abs(c).max() <= MAX_STEP):
            raise RunFolderError(f"{path}: column {name!r} holds a value that is not a whole "
                                 f"number up to {MAX_STEP}")


def _failures(path: Path, summary) -> list[dict]:
    """summary.json's failures, checked: rows {step, robot, kind, other} of int, int, str, int."""
    if not isinstance(summary, dict):
        raise RunFolderError(f"{path}: not a JSON object")
    rows = summary.get("failures") or []
    if not isinstance(rows, list):
        raise RunFolderError(f"{path}: failures: not a list")
    types = {"step": int, "robot": int, "kind": str, "other": int}
    for i, f in enumerate(rows):
        if not isinstance(f, dict):
            raise RunFolderError(f"{path}: failures[{i}]: not an object")
        for key, kind in types.items():
            if type(f.get(key)) is not kind:
                raise RunFolderError(f"{path}: failures[{i}].{key}: expected "
                                     f"{kind.__name__}, got {type(f.get(key)).__name__}")
    return [{k: f[k] for k in types} for f in rows]


def _slices(steps: np.ndarray) -> dict[int, slice]:
    """step -> the rows of a step-sorted column that hold it."""
    if not len(steps):
        return {}
    order = np.asarray(steps, int)
    if np.any(np.diff(order) < 0):
        raise RunFolderError("rows are not sorted by step")
    values, first = np.unique(order, return_index=True)
    ends = np.append(first[1:], len(order))
    return {int(v): slice(int(a), int(b)) for v, a, b in zip(values, first, ends, strict=True)}


@dataclass(frozen=True, slots=True, eq=False)
class RunFolder:
    path: Path
    scenario: Scenario
    states: dict[str, np.ndarray]
    metrics: dict[str, np.ndarray]
    plans: dict[str, np.ndarray] | None
    predictions: dict[str, np.ndarray] | None
    summary: dict | None
    _state_rows: dict
    _plan_rows: dict
    _prediction_rows: dict

    @property
    def steps(self) -> list[int]:
        """The recorded steps, ascending."""
        return sorted(self._state_rows)

    def t(self, step: int) -> float:
        """[s] the time of a step."""
        return float(self.states["t"][self._state_rows[step].start])

    def agents(self, step: int, kind: str) -> Agents:
        """The robots or humans (``kind``) recorded at ``step``, by id."""
        rows = self._state_rows.get(step)
        if rows is None:
            return Agents.empty()
        sel = np.flatnonzero(self.states["kind"][rows] == kind) + rows.start
        ids = self.states["id"][sel].astype(int)
        order = np.argsort(ids, kind="stable")
        sel = sel[order]
        xy = np.column_stack([self.states["x"][sel], self.states["y"][sel]])
        return Agents(ids[order], xy, self.states["theta"][sel])

    def plans_at(self, step: int) -> dict[int, np.ndarray]:
        """robot id -> (T, 2) [m] planned positions p^1..p^T recorded at ``step``."""
        rows = self._plan_rows.get(step)
        if rows is None:
            return {}
        p = self.plans
        robots = p["robot"][rows].astype(int)
        out = {}
        for rid in np.unique(robots):
            sel = np.flatnonzero(robots == rid) + rows.start
            sel = sel[np.argsort(p["j"][sel], kind="stable")]
            out[int(rid)] = np.column_stack([p["x"][sel], p["y"][sel]])
        return out

    def predictions_at(self, step: int) -> list[Prediction]:
        """The predictions recorded at ``step``, one per (robot, human), by robot then human."""
        rows = self._prediction_rows.get(step)
        if rows is None:
            return []
        q = self.predictions
        pairs = np.column_stack([q["robot"][rows], q["human"][rows]]).astype(int)
        out = []
        for r, h in np.unique(pairs, axis=0):
            sel = np.flatnonzero((pairs[:, 0] == r) & (pairs[:, 1] == h)) + rows.start
            sel = sel[np.argsort(q["j"][sel], kind="stable")]
            means = np.column_stack([q["x"][sel], q["y"][sel]])
            covs = np.stack([np.column_stack([q["sxx"][sel], q["sxy"][sel]]),
                             np.column_stack([q["sxy"][sel], q["syy"][sel]])], axis=1)
            out.append(Prediction(int(r), int(h), means, covs))
        return out

    def metrics_at(self, step: int) -> dict:
        """The metrics.csv row of ``step`` as floats (empty when not recorded)."""
        hit = np.flatnonzero(self.metrics["step"] == step)
        if not len(hit):
            return {}
        k = int(hit[0])
        return {name: float(col[k]) for name, col in self.metrics.items()
                if col.dtype.kind == "f"}

    def failures(self) -> list[dict]:
        """The contacts of summary.json ({step, robot, kind, other}, checked on loading); none
        without a summary (a controller's error is a failure of the run, not a contact to draw)."""
        return [f for f in (self.summary or {}).get("failures") or []
                if f.get("kind") != "controller_error"]

    def step_at_or_before(self, step: int) -> int:
        """The recorded step `step`, or the last one before it (the first if none is)."""
        steps = self.steps
        i = bisect.bisect_right(steps, step)
        return steps[max(i - 1, 0)]


def load_run_folder(path: str | Path) -> RunFolder:
    """Read a run folder (RunFolderError when it is not one)."""
    path = Path(path)
    if not path.is_dir():
        raise RunFolderError(f"{path} is not a folder")
    for name in ("scenario.toml", "states.csv", "metrics.csv"):
        if not os.path.lexists(path / name):
            raise RunFolderError(f"{path} is not a run folder: {name} is missing")
    read_file(path / "scenario.toml", 2**22)  # a regular file (the scenario reader caps it)
    try:
        scenario = load_scenario(path / "scenario.toml")
    except ScenarioError as e:
        raise RunFolderError(str(e)) from None
    states = read_columns(path / "states.csv")
    if not len(states.get("step", ())):
        raise RunFolderError(f"{path}/states.csv has no rows")
    plans = read_columns(path / "plans.csv") if os.path.lexists(path / "plans.csv") else None
    preds = (read_columns(path / "predictions.csv")
             if os.path.lexists(path / "predictions.csv") else None)
    summary = None
    if os.path.lexists(path / "summary.json"):
        try:
            summary = json.loads(read_file(path / "summary.json", 64 * 2**20))
        except (ValueError, RecursionError) as e:  # JSONDecodeError, UnicodeDecodeError
            if isinstance(e, RunFolderError):
                raise
            raise RunFolderError(f"{path / 'summary.json'}: not JSON ({e})") from None
        summary = {**summary, "failures": _failures(path / "summary.json", summary)}
    return RunFolder(
        path=path, scenario=scenario, states=states, metrics=read_columns(path / "metrics.csv"),
        plans=plans, predictions=preds, summary=summary,
        _state_rows=_slices(states["step"]),
        _plan_rows=_slices(plans["step"]) if plans is not None else {},
        _prediction_rows=_slices(preds["step"]) if preds is not None else {},
    )
