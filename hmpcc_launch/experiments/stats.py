"""The statistics of an experiment: one row per (set, configuration, controller) (`aggregate`)
and the wall time of each set (`SetTiming`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from hmpcc_launch.experiments.catalog import SETS

RESULT_COLUMNS = (
    "set",
    "paper_set",
    "config",
    "controller",
    "dynamics",
    "robots",
    "humans",
    "duration",
    "runs",
    "failed",
    "success_rate",
    "safe_rate",
    "E_mean",
    "E_std",
    "H_mean",
    "H_std",
    "Hr_mean",
    "Hr_std",
    "min_robot_human_mean",
    "min_robot_human_min",
    "min_robot_obstacle_mean",
    "min_robot_obstacle_min",
    "min_robot_robot_mean",
    "min_robot_robot_min",
    "fallbacks_mean",
    "fallbacks_total",
    "missed_commands",
    "step_ms_p50",
    "step_ms_p99",
    "wall_s_mean",
)
_DISTANCES = ("robot_human", "robot_obstacle", "robot_robot")


@dataclass(slots=True)
class SetTiming:
    name: str
    runs: int = 0
    failed: int = 0
    wall_s: float = 0.0  # [s]
    run_wall: list[float] = field(default_factory=list)


def _std(x: np.ndarray) -> float | None:
    """Sample standard deviation (ddof = 1); None (undefined) for a single value."""
    return float(np.std(x, ddof=1)) if len(x) > 1 else None


def _finite_mean(values) -> float | None:
    x = np.array([v for v in values if v is not None], float)
    return float(x.mean()) if len(x) else None


def _group_key(rec: dict) -> tuple:
    es = SETS[rec["set"]]
    return (
        list(SETS).index(rec["set"]),
        rec["robots"],
        rec["humans"],
        es.controllers.index(rec["controller"])
        if rec["controller"] in es.controllers
        else len(es.controllers),
    )


def aggregate(records: list[dict], failed: Sequence[dict] = ()) -> list[dict]:
    """One row per (set, config, controller) with RESULT_COLUMNS, in the paper's order.

    E and H are the final values of each run (mean and sample std over runs); the minimum
    distances are each run's minimum, averaged (``_mean``) and the lowest (``_min``);
    step_ms_p50 is the median of the runs' medians and step_ms_p99 the largest of their p99.
    """
    groups: dict[tuple, list[dict]] = {}
    for rec in records:
        groups.setdefault((rec["set"], rec["config"], rec["controller"]), []).append(rec)
    n_failed: dict[tuple, int] = {}
    for rec in failed:
        k = (rec["set"], rec["config"], rec["controller"])
        n_failed[k] = n_failed.get(k, 0) + 1
    rows = [
        _row(key, groups[key], n_failed.get(key, 0))
        for key in sorted(groups, key=lambda k: _group_key(groups[k][0]))
    ]
    for key, count in n_failed.items():  # configurations where every run failed
        if key not in groups:
            rows.append(
                {c: None for c in RESULT_COLUMNS}
                | {
                    "set": key[0],
                    "paper_set": SETS[key[0]].paper,
                    "config": key[1],
                    "controller": key[2],
                    "runs": 0,
                    "failed": count,
                }
            )
    return rows


def _row(key: tuple, recs: list[dict], failed: int) -> dict:
    """The result row of the finished runs `recs` of (set, config, controller) `key`."""
    sums = [r["summary"] for r in recs]
    E = np.array([s["final"]["E"] for s in sums], float)
    H = np.array([s["final"]["H"] for s in sums], float)
    Hr = np.array([s["final"].get("Hr", math.nan) for s in sums], float)
    first = recs[0]
    row = {
        "set": key[0],
        "paper_set": SETS[key[0]].paper,
        "config": key[1],
        "controller": key[2],
        "dynamics": first["summary"].get("dynamics", ""),
        "robots": first["robots"],
        "humans": first["humans"],
        "duration": first["duration"],
        "runs": len(recs),
        "failed": failed,
        "success_rate": float(np.mean([bool(s["success"]) for s in sums])),
        "safe_rate": float(np.mean([bool(s["safe"]) for s in sums])),
        "E_mean": float(E.mean()),
        "E_std": _std(E),
        "H_mean": float(H.mean()),
        "H_std": _std(H),
        "Hr_mean": float(np.mean(Hr)),
        "Hr_std": _std(Hr),
    }
    for d in _DISTANCES:
        vals = [s["min_distances"].get(d) for s in sums]
        row[f"min_{d}_mean"] = _finite_mean(vals)
        finite = [v for v in vals if v is not None]
        row[f"min_{d}_min"] = min(finite) if finite else None
    fb = np.array([s["solver"]["fallbacks"] for s in sums], float)
    row["fallbacks_mean"] = float(fb.mean())
    row["fallbacks_total"] = int(fb.sum())
    row["missed_commands"] = int(sum(s["solver"].get("missed_commands", 0) for s in sums))
    row["step_ms_p50"] = float(np.median([s["solver"]["step_ms_p50"] for s in sums]))
    row["step_ms_p99"] = float(max(s["solver"]["step_ms_p99"] for s in sums))
    row["wall_s_mean"] = _finite_mean(r.get("wall_s") for r in recs)
    return row
