"""A run folder read back (docs/design.md §8 run outputs): `load_run`, `RunData`."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely

from hmpcc.contract.scenario import Scenario, ScenarioError, load_scenario
from hmpcc.contract.scenario.model import density_from, environment_from
from hmpcc.model.density import Density
from hmpcc.model.geometry import Environment
from hmpcc_launch.plots.canvas import DENSITY_GRID, PlotError
from hmpcc_launch.view.runfolder import RunFolderError, read_columns


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """A CSV file as columns: float arrays (empty cells NaN), or str arrays if not numeric."""
    try:
        return read_columns(path)
    except RunFolderError as e:
        raise PlotError(str(e)) from None


def _tracks(states: dict[str, np.ndarray], kind: str) -> dict[int, np.ndarray]:
    """id -> (K, 4) rows [step, x [m], y [m], theta [rad]] of one agent kind, by step."""
    sel = states["kind"] == kind
    ids = states["id"][sel].astype(int)
    rows = np.stack([states[c][sel] for c in ("step", "x", "y", "theta")], axis=1)
    return {int(i): rows[ids == i] for i in np.unique(ids)}


@dataclass(frozen=True, slots=True, eq=False)
class RunData:
    """A run folder read back (docs/design.md §8 run outputs)."""

    path: Path
    scenario: Scenario
    env: Environment
    density: Density
    metrics: dict[str, np.ndarray]  # metrics.csv columns
    robots: dict[int, np.ndarray]  # id -> (K, 4) [step, x, y, theta]
    humans: dict[int, np.ndarray]  # id -> (K, 4) [step, x, y, heading]
    plans: dict[str, np.ndarray] | None  # plans.csv columns, if recorded
    predictions: dict[str, np.ndarray] | None  # predictions.csv columns, if recorded
    summary: dict | None
    phi: np.ndarray  # (G, G) [1/m^2] φ on the background grid, NaN outside the free space

    def at_step(self, tracks: dict[int, np.ndarray], step: int) -> tuple[np.ndarray, np.ndarray]:
        """(ids (N,), xy (N, 2) [m]) of the agents of `tracks` present at `step`."""
        ids, xy = [], []
        for i, rows in tracks.items():
            hit = np.flatnonzero(rows[:, 0] == step)
            if len(hit):
                ids.append(i)
                xy.append(rows[hit[0], 1:3])
        return np.array(ids, int), np.array(xy, float).reshape(-1, 2)


def load_run(path: str | Path) -> RunData:
    """Read a run folder; raises PlotError if scenario.toml, states.csv or metrics.csv is gone."""
    path = Path(path)
    for name in ("scenario.toml", "states.csv", "metrics.csv"):
        if not (path / name).exists():
            raise PlotError(f"{path} is not a run folder: {name} is missing")
    try:
        scenario = load_scenario(path / "scenario.toml")
    except ScenarioError as e:
        raise PlotError(str(e)) from None
    states = read_csv(path / "states.csv")
    plans = read_csv(path / "plans.csv") if (path / "plans.csv").exists() else None
    preds = read_csv(path / "predictions.csv") if (path / "predictions.csv").exists() else None
    summary = (
        json.loads((path / "summary.json").read_text())
        if (path / "summary.json").exists()
        else None
    )
    return RunData(
        path=path,
        scenario=scenario,
        env=environment_from(scenario.environment),
        density=density_from(scenario.density),
        metrics=read_csv(path / "metrics.csv"),
        robots=_tracks(states, "robot"),
        humans=_tracks(states, "human"),
        plans=plans,
        predictions=preds,
        summary=summary,
        phi=_density_grid(scenario),
    )


def _density_grid(scenario: Scenario) -> np.ndarray:
    """φ on a DENSITY_GRID² grid over the boundary's bounds, NaN outside the free space."""
    env = environment_from(scenario.environment)
    x0, y0, x1, y1 = env.boundary.bounds
    X, Y = np.meshgrid(np.linspace(x0, x1, DENSITY_GRID), np.linspace(y0, y1, DENSITY_GRID))
    phi = density_from(scenario.density)(np.column_stack([X.ravel(), Y.ravel()]))
    phi = phi.reshape(X.shape)
    phi[~shapely.contains_xy(env.free, X, Y)] = np.nan  # φ = 0 inside obstacles (docs/design.md §7)
    return phi
