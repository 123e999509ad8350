"""Figures of runs and experiments (matplotlib, Agg backend, imported only when drawing).

The paper's figures (section V): Fig. 2, H and E over time in set A (mean ± std over runs, both
controllers); Fig. 3, the trajectories of one set-B run, baseline beside HMPCC; Fig. 4, final H
and E against the number of robots in set B; Fig. 5, snapshots of a set-C run with the planned
trajectories and the predicted human uncertainty along the horizon.  `plot_run` draws one run
folder (`launch.py plot`).  Every figure has a fixed size in pixels (``FIGSIZE`` x ``DPI``).

Matplotlib is the optional extra ``plot``: without it every function raises `PlotError`.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely

from hmpcc.contract.scenario import Scenario, ScenarioError, load_scenario
from hmpcc.model.density import Density
from hmpcc.model.geometry import Environment

DPI = 100
FIGSIZE = {  # [in] width, height
    "convergence": (10.0, 4.0),
    "pair": (10.0, 5.0),
    "vs_robots": (10.0, 4.0),
    "snapshots": (20.0, 4.6),
    "trajectories": (6.0, 6.0),
    "metrics": (10.0, 4.0),
    "gif": (5.0, 5.0),
}
SNAPSHOT_TIMES = (0.0, 3.0, 6.5, 9.0, 11.0)  # [s] as in the paper's Fig. 5
DENSITY_GRID = 160  # density samples per axis of the background
GIF_MAX_FRAMES = 75
GIF_DPI = 72
CONTROLLER_COLORS = {"hmpcc": "tab:blue", "baseline": "tab:orange", "hmpcc-static": "tab:green"}
HUMAN_COLOR = "tab:purple"
PLAN_COLOR = "tab:green"


class PlotError(RuntimeError):
    """A figure cannot be drawn (matplotlib missing, a run folder incomplete)."""


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise PlotError(
            "matplotlib is needed for the figures: pip install -e '.[plot]' "
            "(or pip install matplotlib)"
        ) from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _figure(kind: str, ncols: int = 1, nrows: int = 1):
    plt = _pyplot()
    fig, axes = plt.subplots(
        nrows, ncols, figsize=FIGSIZE[kind], dpi=DPI, squeeze=False, layout="constrained"
    )
    return fig, axes.ravel()


def _save(fig, out: Path) -> Path:
    import matplotlib.pyplot as plt

    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI)
    plt.close(fig)
    return out


# -- reading a run folder --------------------------------------------------------------------


def read_csv(path: Path) -> dict[str, np.ndarray]:
    """A CSV file as columns: float arrays (empty cells NaN), or str arrays if not numeric."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise PlotError(f"{path}: empty file")
    header, body = rows[0], rows[1:]
    cols = list(zip(*body, strict=True)) if body else [()] * len(header)
    out = {}
    for name, col in zip(header, cols, strict=True):
        try:
            out[name] = np.array([float(v) if v else math.nan for v in col], float)
        except ValueError:
            out[name] = np.array(col, dtype=str)
    return out


def _tracks(states: dict[str, np.ndarray], kind: str) -> dict[int, np.ndarray]:
    """id -> (K, 4) rows [step, x [m], y [m], theta [rad]] of one agent kind, by step."""
    sel = states["kind"] == kind
    ids = states["id"][sel].astype(int)
    rows = np.stack([states[c][sel] for c in ("step", "x", "y", "theta")], axis=1)
    return {int(i): rows[ids == i] for i in np.unique(ids)}


@dataclass(frozen=True, slots=True, eq=False)
class RunData:
    """A run folder read back (DESIGN §8 run outputs)."""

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
        env=Environment.from_config(scenario.environment),
        density=Density.from_config(scenario.density),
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
    env = Environment.from_config(scenario.environment)
    x0, y0, x1, y1 = env.boundary.bounds
    X, Y = np.meshgrid(np.linspace(x0, x1, DENSITY_GRID), np.linspace(y0, y1, DENSITY_GRID))
    phi = Density.from_config(scenario.density)(np.column_stack([X.ravel(), Y.ravel()]))
    phi = phi.reshape(X.shape)
    phi[~shapely.contains_xy(env.free, X, Y)] = np.nan  # φ = 0 inside obstacles (DESIGN §7)
    return phi


# -- drawing pieces --------------------------------------------------------------------------


def draw_environment(ax, run: RunData, density: bool = True) -> None:
    """Boundary, obstacles and circles; the density φ as a faint heatmap over the free space."""
    from matplotlib.patches import Circle, Polygon

    env = run.env
    x0, y0, x1, y1 = env.boundary.bounds
    if density:
        X, Y = np.meshgrid(np.linspace(x0, x1, DENSITY_GRID), np.linspace(y0, y1, DENSITY_GRID))
        phi = run.phi
        ax.imshow(
            phi,
            extent=(x0, x1, y0, y1),
            origin="lower",
            cmap="Greens",
            alpha=0.45,
            interpolation="bilinear",
            zorder=0,
        )
        ax.contour(
            X,
            Y,
            np.nan_to_num(phi),
            levels=6,
            colors="darkgreen",
            linewidths=0.4,
            alpha=0.35,
            zorder=0.5,
        )
    for poly in run.scenario.environment.obstacles:
        ax.add_patch(
            Polygon(np.array(poly), closed=True, facecolor="0.35", edgecolor="0.2", zorder=1)
        )
    for c in run.scenario.environment.circles:
        ax.add_patch(Circle(c.center, c.radius, facecolor="0.35", edgecolor="0.2", zorder=1))
    b = np.vstack([env.boundary_xy, env.boundary_xy[:1]])
    ax.plot(b[:, 0], b[:, 1], color="black", lw=1.2, zorder=1)
    pad = 0.02 * max(x1 - x0, y1 - y0)
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def _robot_colors(n: int):
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def draw_trajectories(ax, run: RunData, humans: bool = True, upto: int | None = None) -> None:
    """Robot paths, start (empty) and end (filled) markers; human paths in purple."""
    colors = _robot_colors(max(run.robots, default=0) + 1)
    for rid, rows in run.robots.items():
        rows = rows if upto is None else rows[rows[:, 0] <= upto]
        if not len(rows):
            continue
        c = colors[rid]
        ax.plot(rows[:, 1], rows[:, 2], color=c, lw=1.3, zorder=3)
        ax.plot(rows[0, 1], rows[0, 2], "o", mfc="white", mec=c, mew=1.5, ms=7, zorder=4)
        ax.plot(rows[-1, 1], rows[-1, 2], "o", color=c, ms=7, zorder=4)
    if humans:
        for rows in run.humans.values():
            rows = rows if upto is None else rows[rows[:, 0] <= upto]
            if len(rows):
                ax.plot(
                    rows[:, 1], rows[:, 2], color=HUMAN_COLOR, lw=0.8, ls="--", alpha=0.6, zorder=2
                )
                ax.plot(rows[-1, 1], rows[-1, 2], "s", color=HUMAN_COLOR, ms=5, zorder=3)


def _ellipse_axes(sxx, sxy, syy) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """1-σ ellipse widths, heights [m] and angles [deg] of covariances given element-wise (N,)."""
    S = np.stack([np.stack([sxx, sxy], -1), np.stack([sxy, syy], -1)], -2)  # (N, 2, 2)
    w, v = np.linalg.eigh(S)  # ascending eigenvalues
    major = v[:, :, 1]
    angles = np.degrees(np.arctan2(major[:, 1], major[:, 0]))
    return 2.0 * np.sqrt(w[:, 1]), 2.0 * np.sqrt(w[:, 0]), angles


def draw_snapshot(ax, run: RunData, step: int) -> None:
    """Robots, their planned trajectories, humans and their predicted 1-σ ellipses at `step`."""
    draw_environment(ax, run)
    draw_moment(ax, run, step)


def _predicted(run: RunData, step: int) -> np.ndarray:
    """Row indices of predictions.csv at `step`, one robot's prediction per human (the lowest
    robot id that sees it)."""
    q = run.predictions
    if q is None:
        return np.zeros(0, int)
    sel = np.flatnonzero(q["step"] == step)
    if not len(sel):
        return sel
    humans, robots = q["human"][sel], q["robot"][sel]
    _, inv = np.unique(humans, return_inverse=True)
    lowest = np.full(inv.max() + 1, np.inf)
    np.minimum.at(lowest, inv, robots)
    return sel[robots == lowest[inv]]


def draw_moment(ax, run: RunData, step: int) -> list:
    """The moving parts at `step` (trails, plans, predictions, humans, robots); their artists."""
    from matplotlib.collections import EllipseCollection

    artists = []
    colors = _robot_colors(max(run.robots, default=0) + 1)
    for rid, rows in run.robots.items():  # faint trail so far
        rows = rows[rows[:, 0] <= step]
        if len(rows):
            artists += ax.plot(
                rows[:, 1], rows[:, 2], color=colors[rid], lw=0.8, alpha=0.5, zorder=2
            )
    ids, xy = run.at_step(run.robots, step)
    if run.plans is not None:
        p = run.plans
        sel = p["step"] == step
        for rid, here in zip(ids, xy, strict=True):
            mine = sel & (p["robot"] == rid)
            order = np.argsort(p["j"][mine])
            path = np.vstack([here, np.column_stack([p["x"][mine], p["y"][mine]])[order]])
            artists += ax.plot(path[:, 0], path[:, 1], color=PLAN_COLOR, lw=1.6, zorder=4)
    keep = _predicted(run, step)
    if len(keep):
        q = run.predictions
        w, h, a = _ellipse_axes(q["sxx"][keep], q["sxy"][keep], q["syy"][keep])
        horizon = max(float(q["j"].max()), 1.0)
        alpha = 0.75 * (1.0 - 0.7 * (q["j"][keep] - 1.0) / horizon)  # fade along the horizon
        edge = np.column_stack([np.tile(_rgb(HUMAN_COLOR), (len(keep), 1)), alpha])
        artists.append(
            ax.add_collection(
                EllipseCollection(
                    w,
                    h,
                    a,
                    units="xy",
                    offsets=np.column_stack([q["x"][keep], q["y"][keep]]),
                    offset_transform=ax.transData,
                    facecolors="none",
                    edgecolors=edge,
                    linewidths=0.8,
                    zorder=3,
                )
            )
        )
    _, hxy = run.at_step(run.humans, step)
    if len(hxy):
        d = np.full(len(hxy), 2.0 * run.scenario.humans.radius)
        artists.append(
            ax.add_collection(
                EllipseCollection(
                    d,
                    d,
                    np.zeros(len(hxy)),
                    units="xy",
                    offsets=hxy,
                    offset_transform=ax.transData,
                    facecolors=HUMAN_COLOR,
                    edgecolors="none",
                    alpha=0.9,
                    zorder=5,
                )
            )
        )
    if len(xy):
        artists.append(
            ax.scatter(xy[:, 0], xy[:, 1], s=36, color="tab:blue", edgecolor="navy", zorder=6)
        )
    ax.set_title(f"t = {step * run.scenario.dt:.1f} s")
    return artists


def _rgb(name: str) -> tuple[float, float, float]:
    from matplotlib.colors import to_rgb

    return to_rgb(name)


def snapshot_steps(run: RunData, times: Sequence[float] = SNAPSHOT_TIMES) -> list[int]:
    """Steps nearest `times` [s], clipped to the last step that has a plan (or a state)."""
    last = (
        int(run.plans["step"].max())
        if run.plans is not None and len(run.plans["step"])
        else int(run.metrics["step"].max())
    )
    return [min(int(round(t / run.scenario.dt)), last) for t in times]


# -- figures ---------------------------------------------------------------------------------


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
    fig, (ax_h, ax_e) = _figure("convergence", ncols=2)
    for label, dirs in groups.items():
        if not dirs:
            continue
        color = CONTROLLER_COLORS.get(label)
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
    return _save(fig, out)


def plot_trajectory_pair(dirs: dict[str, Path], out: Path, title: str = "") -> Path:
    """The trajectories of runs side by side (paper Fig. 3: baseline | HMPCC)."""
    fig, axes = _figure("pair", ncols=len(dirs))
    for ax, (label, d) in zip(axes, dirs.items(), strict=True):
        run = load_run(d)
        draw_environment(ax, run)
        draw_trajectories(ax, run)
        fin = run.metrics
        ax.set_title(f"{label}: final H {fin['H'][-1]:.3f}, E {fin['E'][-1]:.3f}")
    if title:
        fig.suptitle(title)
    return _save(fig, out)


def plot_vs_robots(rows: Sequence[dict], out: Path, title: str = "") -> Path:
    """Final H and E against the number of robots, mean ± std per controller (paper Fig. 4)."""
    fig, (ax_h, ax_e) = _figure("vs_robots", ncols=2)
    controllers = sorted({r["controller"] for r in rows})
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
                yerr=[r[f"{col}_std"] for r in rs],
                marker="o",
                capsize=4,
                color=CONTROLLER_COLORS.get(ctrl),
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
    return _save(fig, out)


def plot_snapshots(
    run: RunData | Path, out: Path, times: Sequence[float] = SNAPSHOT_TIMES, title: str = ""
) -> Path:
    """Snapshots of a run with plans and predictions (paper Fig. 5)."""
    run = run if isinstance(run, RunData) else load_run(run)
    steps = snapshot_steps(run, times)
    fig, axes = _figure("snapshots", ncols=len(steps))
    for ax, step in zip(axes, steps, strict=True):
        draw_snapshot(ax, run, step)
    if title:
        fig.suptitle(title)
    return _save(fig, out)


def plot_metrics(run: RunData, out: Path) -> Path:
    """H (and the limited-range H^r) and E of one run over time."""
    fig, (ax_h, ax_e) = _figure("metrics", ncols=2)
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
    return _save(fig, out)


def _run_title(run: RunData) -> str:
    s = run.scenario
    head = (
        f"{s.name} · {s.controller.kind} · seed {s.seed} · {s.robots.count} robots · "
        f"{s.humans.count} humans"
    )
    if run.summary is not None:
        head += f" · success {run.summary['success']} · safe {run.summary['safe']}"
    return head


def plot_gif(run: RunData, out: Path) -> Path:
    """An animated GIF of the run (PillowWriter), at most GIF_MAX_FRAMES frames; with plans.csv
    each frame is a snapshot (plans and predictions), else robots and humans with their trails."""
    plt = _pyplot()
    from matplotlib.animation import FuncAnimation, PillowWriter

    last = int(run.metrics["step"].max())
    stride = max(1, math.ceil((last + 1) / GIF_MAX_FRAMES))
    frames = list(range(0, last + 1, stride))
    if frames[-1] != last:
        frames.append(last)
    # a fixed layout: constrained layout would be recomputed for every frame
    fig = plt.figure(figsize=FIGSIZE["gif"], dpi=GIF_DPI)
    ax = fig.add_axes((0.12, 0.1, 0.85, 0.82))
    draw_environment(ax, run)  # once; only the moving parts are redrawn
    moving: list = []

    def draw(step):
        for a in moving:
            a.remove()
        moving[:] = draw_moment(ax, run, step)
        return moving

    anim = FuncAnimation(fig, draw, frames=frames, blit=False, cache_frame_data=False)
    out.parent.mkdir(parents=True, exist_ok=True)
    anim.save(
        out, writer=PillowWriter(fps=max(1, round(1.0 / (run.scenario.dt * stride)))), dpi=GIF_DPI
    )
    plt.close(fig)
    return out


def plot_run(run_dir: Path, out_dir: Path | None = None, gif: bool = False) -> list[Path]:
    """The figures of one run folder into `out_dir` (default RUN_DIR/figures): trajectories,
    metrics, snapshots (when plans.csv is present) and, with `gif`, run.gif."""
    run = load_run(run_dir)
    _pyplot()
    out_dir = Path(out_dir) if out_dir is not None else Path(run_dir) / "figures"
    fig, (ax,) = _figure("trajectories")
    draw_environment(ax, run)
    draw_trajectories(ax, run)
    ax.set_title(_run_title(run), fontsize=8)
    paths = [_save(fig, out_dir / "trajectories.png"), plot_metrics(run, out_dir / "metrics.png")]
    if run.plans is not None:
        paths.append(plot_snapshots(run, out_dir / "snapshots.png", title=_run_title(run)))
    if gif:
        paths.append(plot_gif(run, out_dir / "run.gif"))
    return paths


# -- the experiment's figures ----------------------------------------------------------------


def experiment_figures(root: Path, records: Sequence[dict], rows: Sequence[dict]) -> list[Path]:
    """The paper's figures from an experiment's finished runs (records of `collect`) and its
    result rows; written to ROOT/figures.  Sets without runs are skipped."""
    _pyplot()
    fig_dir = Path(root) / "figures"
    out: list[Path] = []

    def dirs(set_name, config=None, controller=None):
        return [
            r["dir"]
            for r in records
            if r["set"] == set_name
            and (config is None or r["config"] == config)
            and (controller is None or r["controller"] == controller)
        ]

    # Fig. 2: set A convergence, per controller
    convex = [r for r in records if r["set"] == "convex"]
    if convex:
        for config in sorted({r["config"] for r in convex}):
            groups = {c: dirs("convex", config, c) for c in ("hmpcc", "baseline")}
            n = convex[0]["robots"]
            out.append(
                plot_convergence(
                    groups,
                    fig_dir / f"fig2_convex_convergence_{config}.png",
                    f"Set A: convex, {n} double integrators",
                )
            )
    # Fig. 3 and 4: set B
    maze = [r for r in records if r["set"] == "maze"]
    if maze:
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
                r["controller"]: r["dir"]
                for r in maze
                if r["config"] == config and r["seed"] == seed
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
    # Fig. 5: set C snapshots (the run recorded with plans); convergence per human count
    crowd = [r for r in records if r["set"] == "crowd"]
    for r in crowd:
        if r.get("record_plans") and (Path(r["dir"]) / "plans.csv").exists():
            run = load_run(r["dir"])
            out.append(
                plot_snapshots(run, fig_dir / "fig5_crowd_snapshots.png", title=_run_title(run))
            )
    for config in sorted({r["config"] for r in crowd}, key=lambda c: int(c[1:])):
        groups = {c: dirs("crowd", config, c) for c in ("hmpcc", "hmpcc-static", "baseline")}
        out.append(
            plot_convergence(
                groups,
                fig_dir / f"crowd_convergence_{config}.png",
                f"Set C: maze with {config[1:]} humans",
            )
        )
    return out
