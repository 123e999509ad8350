"""The experiment's tables: ``results.csv`` and ``results.md`` (`write_results`), with the
paper's Table I beside ours (`table_one`), and ``runs.csv``, the list of run folders
(`write_manifest`)."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hmpcc_launch.experiments.catalog import AUTHORS_CODE, PAPER_TABLE_I, SETS, ExperimentSet
from hmpcc_launch.experiments.stats import RESULT_COLUMNS, SetTiming

# the columns of a set's table in results.md
_SET_HEADER = [
    "set",
    "controller",
    "robots",
    "humans",
    "runs",
    "failed",
    "success",
    "safe",
    "E",
    "H",
    "min d robot-human",
    "min d robot-obstacle",
    "min d robot-robot",
    "fallbacks/run",
    "step ms p50",
    "step ms p99",
    "wall s/run",
]
_TABLE_I_HEADER = [
    "N_h",
    "E HMPCC paper",
    "E HMPCC ours",
    "H HMPCC paper",
    "H HMPCC ours",
    "success baseline paper",
    "success baseline ours",
    "success HMPCC paper",
    "success HMPCC ours",
    "success HMPCC-static ours",
    "E HMPCC-static ours",
    "E baseline ours",
]
_MANIFEST_COLUMNS = (
    "set",
    "config",
    "controller",
    "robots",
    "humans",
    "seed",
    "status",
    "attempts",
    "exit_code",
    "wall_s",
    "dir",
    "command",
)


def _csv_value(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return repr(v) if isinstance(v, float) else str(v)


def _f(v, digits=3) -> str:
    return (
        "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{digits}f}"
    )


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.0f} %"


def _pm(mean, std, digits=3) -> str:
    """mean ± std; the mean alone when the std is undefined (a single run)."""
    if mean is None:
        return "-"
    return f"{mean:.{digits}f}" + ("" if std is None else f" ± {std:.{digits}f}")


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def _table_one_row(h: int, by: dict) -> list[str]:
    """Table I's row for `h` humans: the paper's value, then ours, column by column."""
    p = PAPER_TABLE_I.get(h)
    hm, bl, st = by.get((h, "hmpcc")), by.get((h, "baseline")), by.get((h, "hmpcc-static"))

    def ours(r, key):
        return "-" if r is None or r.get(key) is None else f"{r[key]:.3f}"

    def rate(r):
        if r is None or not r.get("runs"):
            return "-"
        return f"{_pct(r['success_rate'])} (safe {_pct(r['safe_rate'])}, n={r['runs']})"

    return [
        str(h),
        _f(p["E"]) if p else "-",
        ours(hm, "E_mean"),
        _f(p["H"]) if p else "-",
        ours(hm, "H_mean"),
        _pct(p["baseline"]) if p else "-",
        rate(bl),
        _pct(p["hmpcc"]) if p else "-",
        rate(hm),
        rate(st),
        ours(st, "E_mean"),
        ours(bl, "E_mean"),
    ]


def table_one(rows: list[dict]) -> list[str]:
    """Markdown lines: the paper's Table I (set C) with our values beside the paper's."""
    by = {(r["humans"], r["controller"]): r for r in rows if r["set"] == "crowd"}
    humans = sorted({h for h, _ in by})
    lines = _md_table(_TABLE_I_HEADER, [_table_one_row(h, by) for h in humans])
    ref = "; ".join(
        f"{h} humans: HMPCC E {a['E']:.3f} ({a['episodes']} episodes), baseline E "
        f"{a['baseline_E']:.3f}, collision-free {a['baseline_ok']}/10"
        for h, a in AUTHORS_CODE.items()
    )
    lines += [
        "",
        f"Reference, the authors' own code run here (docs/design.md §9; their collision flag "
        f"is a D_s intrusion, i.e. our *safe*): {ref}. HMPCC never touched a human there.",
    ]
    return lines


def _set_row(es: ExperimentSet, r: dict) -> list[str]:
    """A row of a set's table in results.md ("-" where a configuration has no finished run)."""
    head = [f"{es.paper} {r['config']}", r["controller"], str(r["robots"]), str(r["humans"])]
    if not r["runs"]:
        return head + ["0", str(r["failed"])] + ["-"] * 11

    def dist(d):
        m = r.get(f"min_{d}_mean")
        return "-" if m is None else f"{m:.3f} ({r[f'min_{d}_min']:.3f})"

    return head + [
        str(r["runs"]),
        str(r["failed"]),
        _pct(r["success_rate"]),
        _pct(r["safe_rate"]),
        _pm(r["E_mean"], r["E_std"]),
        _pm(r["H_mean"], r["H_std"]),
        dist("robot_human"),
        dist("robot_obstacle"),
        dist("robot_robot"),
        _f(r["fallbacks_mean"], 1),
        _f(r["step_ms_p50"], 2),
        _f(r["step_ms_p99"], 1),
        _f(r["wall_s_mean"], 1),
    ]


def _set_sections(rows: list[dict]) -> list[str]:
    """One section per set with runs: its table (and Table I after set C)."""
    md = []
    for name, es in SETS.items():
        set_rows = [r for r in rows if r["set"] == name]
        if not set_rows:
            continue
        md += [f"## Set {es.paper} — {name} ({es.dynamics}, {set_rows[0]['duration']} s)", ""]
        md += _md_table(_SET_HEADER, [_set_row(es, r) for r in set_rows])
        md.append("")
        if name == "crowd":
            md += ["### Table I of the paper, beside ours", ""] + table_one(rows) + [""]
    return md


def _wall_section(timings: Sequence[SetTiming]) -> list[str]:
    md = ["## Wall time", ""]
    md += _md_table(
        ["set", "runs", "failed", "wall [s]", "wall [min]", "per run [s]"],
        [
            [
                t.name,
                str(t.runs),
                str(t.failed),
                f"{t.wall_s:.1f}",
                f"{t.wall_s / 60:.1f}",
                _f(float(np.mean(t.run_wall)) if t.run_wall else None, 1),
            ]
            for t in timings
        ],
    )
    return md


def _results_md(
    root: Path,
    rows: list[dict],
    timings: Sequence[SetTiming],
    command: str,
    mode: str,
    failed: Sequence[dict],
    figures: Sequence[Path],
) -> list[str]:
    md = [
        "# HMPCC experiments",
        "",
        f"`{command}` — {mode} runtime. E and H are the final values of each run, "
        "mean ± sample std over runs (the mean alone for a single run). E: the share of the "
        "density inside the robots' cells, 0..1, higher is better; H: the coverage cost [m²], "
        "≤ 0, closer to 0 is better (docs/design.md §7). *success*: no contact with an "
        "obstacle, a human or a robot and never outside the boundary; *safe*: success and "
        "never closer than D_s − 1 mm to a human or an obstacle. Minimum distances [m]: mean "
        "over runs of each run's minimum (lowest in brackets). Controller step [ms]: median "
        "of the runs' medians, largest p99.",
        "",
    ]
    md += _set_sections(rows)
    md += _wall_section(timings)
    if failed:
        md += ["", "## Failed runs (retried once, not counted)", ""]
        md += [
            f"- `{f['dir']}`: exit {f.get('exit_code')}: {f.get('message')} — re-run: "
            f"`{f.get('command')}`"
            for f in failed
        ]
    if figures:
        md += ["", "## Figures", ""] + [f"- `{p.relative_to(root)}`" for p in figures]
    md += [
        "",
        "Every run folder holds `scenario.toml` (resolved) and `experiment.json` "
        "(outcome and the command that re-runs it alone); `runs.csv` lists them all.",
    ]
    return md


def write_results(
    root: Path,
    rows: list[dict],
    timings: Sequence[SetTiming],
    *,
    command: str,
    mode: str,
    failed: Sequence[dict] = (),
    figures: Sequence[Path] = (),
) -> tuple[Path, Path]:
    """Write results.csv and results.md under `root`; returns their paths."""
    csv_path, md_path = root / "results.csv", root / "results.md"
    with open(csv_path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(RESULT_COLUMNS)
        for r in rows:
            w.writerow([_csv_value(r.get(c)) for c in RESULT_COLUMNS])
    md = _results_md(root, rows, timings, command, mode, failed, figures)
    md_path.write_text("\n".join(md) + "\n")
    return csv_path, md_path


def write_manifest(root: Path, records: Sequence[dict], failed: Sequence[dict]) -> Path:
    """DIR/runs.csv: one row per run folder with its outcome and its re-run command."""
    path = root / "runs.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(_MANIFEST_COLUMNS)
        for r in sorted([*records, *failed], key=lambda r: str(r["dir"])):
            w.writerow(
                [
                    _csv_value(r.get(c)) if c != "dir" else str(r["dir"].relative_to(root))
                    for c in _MANIFEST_COLUMNS
                ]
            )
    return path
