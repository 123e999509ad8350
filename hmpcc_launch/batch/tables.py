"""A sweep's tables: one row per run (`run_row`, ``runs.csv``) and one per grid cell x
controller (`cell_rows`, ``cells.csv`` and ``cells.md``), with Wilson 95 % intervals.

*contact-free*: no contact with a human (summary ``contacts``; from the failures of kind
human where a summary has no ``contacts``); *intrusion-free*: never closer to a human than
D_s - 1 mm (the solver's tolerance, docs/design.md §7), or no human at all.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hmpcc.model.tolerances import SAFETY_TOLERANCE as TOLERANCE  # [m] below D_s, no intrusion
from hmpcc_launch.batch.grid import SweepRun

RUN_COLUMNS = ("controller", "seed", "success", "safe", "contacts", "robot_contacts",
               "closest_human", "E", "H", "step_ms_p50", "step_ms_p99", "wall_s")
TRAILING = ("status", "dir")  # after the contract's columns: which runs failed, and where
CELL_COLUMNS = ("controller", "runs", "failed", "contact_free", "contact_free_lo",
                "contact_free_hi", "intrusion_free", "intrusion_free_lo", "intrusion_free_hi",
                "E_mean", "closest_human_mean")


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval (95 % at z = 1.96) of a rate k / n; (0, 1) when n is 0.

    >>> [round(x, 3) for x in wilson(10, 10)]
    [0.722, 1.0]
    """
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def contact_counts(summary: dict) -> tuple[int, int]:
    """(human contacts, those the robot moved into) of a run's summary."""
    if "contacts" in summary:
        contacts = summary["contacts"]
        return len(contacts), sum(c.get("by") == "robot" for c in contacts)
    return sum(f["kind"] == "human" for f in summary["failures"]), 0


def run_row(run: SweepRun, meta: dict, run_dir: str) -> dict:
    """The runs.csv row of one run: its grid values, then RUN_COLUMNS and TRAILING (the
    measurements empty for a run that did not finish)."""
    row = {k: v for k, v in run.cell} | {"controller": run.controller, "seed": run.seed}
    row |= {"status": meta.get("status", "missing"), "dir": run_dir}
    s = meta.get("summary")
    if s is None:
        return row
    contacts, by_robot = contact_counts(s)
    row |= {
        "success": bool(s["success"]), "safe": bool(s["safe"]), "contacts": contacts,
        "robot_contacts": by_robot, "closest_human": s["min_distances"]["robot_human"],
        "E": s["final"]["E"], "H": s["final"]["H"], "step_ms_p50": s["solver"]["step_ms_p50"],
        "step_ms_p99": s["solver"]["step_ms_p99"], "wall_s": s["wall_s"],
    }
    return row


def intrusion_free(row: dict, safety_distance: float) -> bool:
    """Whether a finished run kept D_s (within TOLERANCE) from every human."""
    d = row["closest_human"]
    return d is None or d >= safety_distance - TOLERANCE


def cell_rows(keys: Sequence[str], rows: Sequence[dict], safety: Sequence[float]) -> list[dict]:
    """One row per grid cell x controller, in the order of `rows` (runs.csv's); `safety` is
    each run's D_s [m]."""
    groups: dict[tuple, list[tuple[dict, float]]] = {}
    for row, d_s in zip(rows, safety, strict=True):
        key = (*(repr(row[k]) for k in keys), row["controller"])
        groups.setdefault(key, []).append((row, d_s))
    out = []
    for members in groups.values():
        done = [(r, d) for r, d in members if r["status"] == "ok"]
        n = len(done)
        free = sum(r["contacts"] == 0 for r, _ in done)
        clear = sum(intrusion_free(r, d) for r, d in done)
        closest = [r["closest_human"] for r, _ in done if r["closest_human"] is not None]
        first = members[0][0]
        out.append({k: first[k] for k in keys} | {
            "controller": first["controller"], "runs": n, "failed": len(members) - n,
            "contact_free": free, "contact_free_lo": wilson(free, n)[0],
            "contact_free_hi": wilson(free, n)[1], "intrusion_free": clear,
            "intrusion_free_lo": wilson(clear, n)[0], "intrusion_free_hi": wilson(clear, n)[1],
            "E_mean": float(np.mean([r["E"] for r, _ in done])) if done else None,
            "closest_human_mean": float(np.mean(closest)) if closest else None,
        })
    return out


def _csv_value(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)  # repr: floats read back bit-identical


def write_csv(path: Path, columns: Sequence[str], rows: Sequence[dict]) -> Path:
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(columns)
        for r in rows:
            w.writerow([_csv_value(r.get(c)) for c in columns])
    return path


def _f(v, digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def cells_markdown(keys: Sequence[str], cells: Sequence[dict]) -> str:
    """The cell table as Markdown (what ``sweep`` prints at its end)."""
    head = [*keys, "controller", "runs", "failed", "contact-free [95 % CI]",
            "intrusion-free [95 % CI]", "E mean", "closest human mean [m]"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in cells:
        n = c["runs"]
        cols = [*(_csv_value(c[k]) for k in keys), c["controller"], str(n), str(c["failed"]),
                f"{c['contact_free']}/{n} [{c['contact_free_lo']:.2f}, "
                f"{c['contact_free_hi']:.2f}]",
                f"{c['intrusion_free']}/{n} [{c['intrusion_free_lo']:.2f}, "
                f"{c['intrusion_free_hi']:.2f}]",
                _f(c["E_mean"]), _f(c["closest_human_mean"])]
        lines.append("| " + " | ".join(cols) + " |")
    return "\n".join(lines) + "\n"
