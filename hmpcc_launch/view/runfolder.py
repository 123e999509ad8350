"""A finished run folder read back step by step (docs/design.md §8, run outputs).

scenario.toml, states.csv and metrics.csv are needed; plans.csv, predictions.csv and
summary.json are used when present.  Floats are parsed from their repr, so they are the values
the run wrote, bit for bit.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hmpcc.contract.scenario import Scenario, ScenarioError, load_scenario
from hmpcc_launch.view.scene import Agents, Prediction


class RunFolderError(ValueError):
    """A folder that is not a (readable) run folder."""


def read_columns(path: Path) -> dict[str, np.ndarray]:
    """A CSV file as columns: float arrays (empty cells NaN), or str arrays when not numeric."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise RunFolderError(f"{path}: empty file")
    header, body = rows[0], rows[1:]
    cols = list(zip(*body, strict=True)) if body else [()] * len(header)
    out = {}
    for name, col in zip(header, cols, strict=True):
        try:
            out[name] = np.array([float(v) if v else math.nan for v in col], float)
        except ValueError:
            out[name] = np.array(col, dtype=str)
    return out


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
        """The contacts of summary.json ({step, robot, kind, other}); none without a summary (a
        controller's error is a failure of the run, not a contact to draw)."""
        return [f for f in (self.summary or {}).get("failures") or []
                if f.get("kind") != "controller_error"]


def load_run_folder(path: str | Path) -> RunFolder:
    """Read a run folder (RunFolderError when it is not one)."""
    path = Path(path)
    if not path.is_dir():
        raise RunFolderError(f"{path} is not a folder")
    for name in ("scenario.toml", "states.csv", "metrics.csv"):
        if not (path / name).exists():
            raise RunFolderError(f"{path} is not a run folder: {name} is missing")
    try:
        scenario = load_scenario(path / "scenario.toml")
    except ScenarioError as e:
        raise RunFolderError(str(e)) from None
    states = read_columns(path / "states.csv")
    if not len(states.get("step", ())):
        raise RunFolderError(f"{path}/states.csv has no rows")
    plans = read_columns(path / "plans.csv") if (path / "plans.csv").exists() else None
    preds = (read_columns(path / "predictions.csv")
             if (path / "predictions.csv").exists() else None)
    summary = None
    if (path / "summary.json").exists():
        summary = json.loads((path / "summary.json").read_text())
    return RunFolder(
        path=path, scenario=scenario, states=states, metrics=read_columns(path / "metrics.csv"),
        plans=plans, predictions=preds, summary=summary,
        _state_rows=_slices(states["step"]),
        _plan_rows=_slices(plans["step"]) if plans is not None else {},
        _prediction_rows=_slices(preds["step"]) if preds is not None else {},
    )
