"""Whole figures: convergence, trajectory pairs, final values against robot count, snapshots,
metrics, an animated GIF, and `plot_run`, the figures of one run folder (`launch.py plot`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from hmpcc_launch.plots.canvas import (
    controller_colors,
    figure,
    pyplot,
    save,
)
from hmpcc_launch.plots.drawing import (
    SNAPSHOT_TIMES,
    draw_environment,
    draw_snapshot,
    draw_trajectories,
    snapshot_steps,
)
from hmpcc_launch.plots.rundata import RunData, load_run, read_csv


def _stack(runs: Sequence[RunData | Path], column: str) -> tuple[np.ndarray, np.ndarray]:
    """(t (K,) [s], values (R, K)) of a metrics column over runs, cut to the shortest run."""
    data = [r if isinstance(r, RunData) else read_csv(Path(r) / "metrics.csv") for r in runs]
    cols = [d.metrics if isinstance(d, RunData) else d for d in data]
    k = min(len(c["t"]) for c in cols)
    return cols[0]["t"][:k], np.stack([c[column][:k] for c in cols])


def _mean_std(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    std = values.std(axis=0, ddof=1) if len(values) > 1 else np.zeros(values.shape[1])
    return values.mean(axis=0), std


def plot_convergence(groups: dict[str, Sequence[Path]], out: Path, title: str = "") -> Path:
    """H and E over time, mean ± sample std over the runs of each controller (paper Fig. 2)."""
    fig, (ax_h, ax_e) = figure("convergence", ncols=2)
    colors = controller_colors(groups)
    for label, dirs in groups.items():
        if not dirs:
            continue
        color = colors[label]
        for ax, col in ((ax_h, "H"), (ax_e, "E")):
            t, v = _stack(dirs, col)
            m, s = _mean_std(v)
            ax.plot(t, m, color=color, label=f"{label} (n={len(dirs)})")
            ax.fill_between(t, m - s, m + s, color=color, alpha=0.25, lw=0)
    ax_h.set(xlabel="t [s]", ylabel="H", title="(a) coverage function H")
    ax_e.set(xlabel="t [s]", ylabel="E", title="(b) coverage effectiveness E")
    for ax in (ax_h, ax_e):
        ax.grid(alpha=0.3)
        ax.legend()
    if title:
        fig.suptitle(title)
    return save(fig, out)


def plot_trajectory_pair(dirs: dict[str, Path], out: Path, title: str = "") -> Path:
    """The trajectories of runs side by side (paper Fig. 3: baseline | HMPCC)."""
    fig, axes = figure("pair", ncols=len(dirs))
    for ax, (label, d) in zip(axes, dirs.items(), strict=True):
        run = load_run(d)
        draw_environment(ax, run)
        draw_trajectories(ax, run)
        fin = run.metrics
        ax.set_title(f"{label}: final H {fin['H'][-1]:.3f}, E {fin['E'][-1]:.3f}")
    if title:
        fig.suptitle(title)
    return save(fig, out)


def plot_vs_robots(rows: Sequence[dict], out: Path, title: str = "") -> Path:
    """Final H and E against the number of robots, mean ± std per controller (paper Fig. 4)."""
    fig, (ax_h, ax_e) = figure("vs_robots", ncols=2)
    controllers = sorted({r["controller"] for r in rows})
    colors = controller_colors(controllers)
    for k, ctrl in enumerate(controllers):
        rs = sorted(
            (r for r in rows if r["controller"] == ctrl and r["runs"]), key=lambda r: r["robots"]
        )
        if not rs:
            continue
        n = np.array([r["robots"] for r in rs], float) + 0.08 * (k - 0.5)  # side by side
        for ax, col in ((ax_h, "H"), (ax_e, "E")):
            ax.errorbar(
                n,
                [r[f"{col}_mean"] for r in rs],
                yerr=[r[f"{col}_std"] or 0.0 for r in rs],  # None: a single run
                marker="o",
                capsize=4,
                color=colors[ctrl],
                label=ctrl,
            )
    ax_h.set(xlabel="robots", ylabel="final H", title="(a) coverage function H")
    ax_e.set(xlabel="robots", ylabel="final E", title="(b) coverage effectiveness E")
    for ax in (ax_h, ax_e):
        ax.set_xticks(sorted({r["robots"] for r in rows}))
        ax.grid(alpha=0.3)
        ax.legend()
    if title:
        fig.suptitle(title)
    return save(fig, out)


def plot_snapshots(
    run: RunData | Path, out: Path, times: Sequence[float] = SNAPSHOT_TIMES, title: str = ""
) -> Path:
    """Snapshots of a run with plans and predictions (paper Fig. 5)."""
    run = run if isinstance(run, RunData) else load_run(run)
    steps = snapshot_steps(run, times)
    fig, axes = figure("snapshots", ncols=len(steps))
    for ax, step in zip(axes, steps, strict=True):
        draw_snapshot(ax, run, step)
    if title:
        fig.suptitle(title)
    return save(fig, out)


def plot_metrics(run: RunData, out: Path) -> Path:
    """H (and the limited-range H^r) and E of one run over time."""
    fig, (ax_h, ax_e) = figure("metrics", ncols=2)
    m = run.metrics
    ax_h.plot(m["t"], m["H"], label="H")
    if "Hr" in m:
        ax_h.plot(m["t"], m["Hr"], ls="--", label="H^r (limited range)")
    ax_e.plot(m["t"], m["E"], color="tab:green", label="E")
    ax_h.set(xlabel="t [s]", ylabel="H", title="coverage function")
    ax_e.set(xlabel="t [s]", ylabel="E", title="coverage effectiveness", ylim=(0, 1.02))
    for ax in (ax_h, ax_e):
        ax.grid(alpha=0.3)
        ax.legend()
    return save(fig, out)


def run_title(run: RunData) -> str:
    s = run.scenario
    head = (
        f"{s.name} · {s.controller.kind} · seed {s.seed} · {s.robots.count} robots · "
        f"{s.humans.count} humans"
    )
    if run.summary is not None:
        head += f" · success {run.summary['success']} · safe {run.summary['safe']}"
    return head


def plot_run(run_dir: Path, out_dir: Path | None = None, gif: bool = False) -> list[Path]:
    """The figures of one run folder into `out_dir` (default RUN_DIR/figures): trajectories,
    metrics, snapshots (when plans.csv is present) and, with `gif`, run.gif: the slide-size
    animation of `hmpcc_launch.view.stills` (cells, plans, colours by robot id, a legend)."""
    run = load_run(run_dir)
    pyplot()
    out_dir = Path(out_dir) if out_dir is not None else Path(run_dir) / "figures"
    fig, (ax,) = figure("trajectories")
    draw_environment(ax, run)
    draw_trajectories(ax, run)
    ax.set_title(run_title(run), fontsize=8)
    paths = [save(fig, out_dir / "trajectories.png"), plot_metrics(run, out_dir / "metrics.png")]
    if run.plans is not None:
        paths.append(plot_snapshots(run, out_dir / "snapshots.png", title=run_title(run)))
    if gif:
        from hmpcc_launch.view.stills import render_animation

        paths.append(render_animation(run_dir, out_dir / "run.gif"))
    return paths
