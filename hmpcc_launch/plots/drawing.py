"""The pieces drawn on an axes: the environment, trajectories, and one moment of a run (robots,
their plans, humans and their predicted 1-σ ellipses)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hmpcc_launch.plots.canvas import DENSITY_GRID, HUMAN_COLOR, PLAN_COLOR, rgb, robot_colors
from hmpcc_launch.plots.rundata import RunData

SNAPSHOT_TIMES = (0.0, 3.0, 6.5, 9.0, 11.0)  # [s] as in the paper's Fig. 5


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


def draw_trajectories(ax, run: RunData, humans: bool = True, upto: int | None = None) -> None:
    """Robot paths, start (empty) and end (filled) markers; human paths in purple."""
    colors = robot_colors(max(run.robots, default=0) + 1)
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
    colors = robot_colors(max(run.robots, default=0) + 1)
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
        edge = np.column_stack([np.tile(rgb(HUMAN_COLOR), (len(keep), 1)), alpha])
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


def snapshot_steps(run: RunData, times: Sequence[float] = SNAPSHOT_TIMES) -> list[int]:
    """Steps nearest `times` [s], clipped to the last step that has a plan (or a state)."""
    last = (
        int(run.plans["step"].max())
        if run.plans is not None and len(run.plans["step"])
        else int(run.metrics["step"].max())
    )
    return [min(int(round(t / run.scenario.dt)), last) for t in times]
