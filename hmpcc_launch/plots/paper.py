"""The paper's figures from an experiment's finished runs (`experiment_figures`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from hmpcc_launch.plots.canvas import pyplot
from hmpcc_launch.plots.figures import (
    plot_convergence,
    plot_snapshots,
    plot_trajectory_pair,
    plot_vs_robots,
    run_title,
)
from hmpcc_launch.plots.rundata import load_run


def _dirs(records: Sequence[dict], set_name: str, config: str, controller: str) -> list:
    return [
        r["dir"]
        for r in records
        if r["set"] == set_name and r["config"] == config and r["controller"] == controller
    ]


def _controllers(records: Sequence[dict], known: Sequence[str]) -> list[str]:
    """The controllers of `records`: those of `known` first, in its order, then a user's own."""
    present = {r["controller"] for r in records}
    return [c for c in known if c in present] + sorted(present - set(known))


def _fig2(fig_dir: Path, records: Sequence[dict]) -> list[Path]:
    """Fig. 2: set A convergence, per controller."""
    convex = [r for r in records if r["set"] == "convex"]
    out = []
    for config in sorted({r["config"] for r in convex}):
        groups = {c: _dirs(records, "convex", config, c)
                  for c in _controllers(convex, ("hmpcc", "baseline"))}
        n = convex[0]["robots"]
        out.append(
            plot_convergence(
                groups,
                fig_dir / f"fig2_convex_convergence_{config}.png",
                f"Set A: convex, {n} double integrators",
            )
        )
    return out


def _fig3_fig4(fig_dir: Path, records: Sequence[dict], rows: Sequence[dict]) -> list[Path]:
    """Fig. 3, the trajectories of the seed where HMPCC gains most on 6 robots (else the
    middle count), and Fig. 4, final H and E against the robot count: set B."""
    maze = [r for r in records if r["set"] == "maze"]
    if not maze:
        return []
    out = []
    counts = sorted({r["robots"] for r in maze})
    n = 6 if 6 in counts else counts[len(counts) // 2]
    config = f"n{n}"
    final_h = {
        (r["controller"], r["seed"]): r["summary"]["final"]["H"]
        for r in maze
        if r["config"] == config
    }
    seeds = [s for c, s in final_h if c == "hmpcc" and ("baseline", s) in final_h]
    if seeds:
        seed = max(seeds, key=lambda s: (final_h[("hmpcc", s)] - final_h[("baseline", s)], -s))
        pick = {
            r["controller"]: r["dir"] for r in maze if r["config"] == config and r["seed"] == seed
        }
        out.append(
            plot_trajectory_pair(
                {"baseline": pick["baseline"], "HMPCC": pick["hmpcc"]},
                fig_dir / "fig3_maze_trajectories.png",
                f"Set B: maze, {n} single integrators, seed {seed} (the seed with the largest "
                "final-H gap)",
            )
        )
    out.append(
        plot_vs_robots(
            [r for r in rows if r["set"] == "maze"],
            fig_dir / "fig4_maze_vs_robots.png",
            "Set B: final H and E against the number of robots",
        )
    )
    return out


def _fig5(fig_dir: Path, records: Sequence[dict]) -> list[Path]:
    """Fig. 5: set C snapshots (the run recorded with plans); convergence per human count."""
    crowd = [r for r in records if r["set"] == "crowd"]
    out = []
    for r in crowd:
        if r.get("record_plans") and (Path(r["dir"]) / "plans.csv").exists():
            run = load_run(r["dir"])
            out.append(
                plot_snapshots(run, fig_dir / "fig5_crowd_snapshots.png", title=run_title(run))
            )
    for config in sorted({r["config"] for r in crowd}, key=lambda c: int(c[1:])):
        groups = {
            c: _dirs(records, "crowd", config, c)
            for c in _controllers(crowd, ("hmpcc", "hmpcc-static", "baseline"))
        }
        out.append(
            plot_convergence(
                groups,
                fig_dir / f"crowd_convergence_{config}.png",
                f"Set C: maze with {config[1:]} humans",
            )
        )
    return out


def experiment_figures(root: Path, records: Sequence[dict], rows: Sequence[dict]) -> list[Path]:
    """The paper's figures from an experiment's finished runs (records of `collect`) and its
    result rows; written to ROOT/figures.  Sets without runs are skipped."""
    pyplot()
    fig_dir = Path(root) / "figures"
    return _fig2(fig_dir, records) + _fig3_fig4(fig_dir, records, rows) + _fig5(fig_dir, records)
