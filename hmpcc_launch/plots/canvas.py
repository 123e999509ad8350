"""Sizes and colours of the figures, `PlotError`, and pyplot imported only when drawing."""

from __future__ import annotations

from pathlib import Path

DPI = 100
FIGSIZE = {  # [in] width, height
    "convergence": (10.0, 4.0),
    "pair": (10.0, 5.0),
    "vs_robots": (10.0, 4.0),
    "snapshots": (20.0, 4.6),
    "trajectories": (6.0, 6.0),
    "metrics": (10.0, 4.0),
}
DENSITY_GRID = 160  # density samples per axis of the background
CONTROLLER_COLORS = {"hmpcc": "tab:blue", "baseline": "tab:orange", "hmpcc-static": "tab:green"}
# a user's controllers, in the order of their names (purple is the humans')
OTHER_COLORS = ("tab:red", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray",
                "black", "gold", "navy", "lime")
HUMAN_COLOR = "tab:purple"
PLAN_COLOR = "tab:green"


def controller_colors(names) -> dict[str, str]:
    """A distinct colour for each controller of one figure: the built-ins' own, then the
    others (a user's ``package.module:Name``) by name, from OTHER_COLORS (cycled past ten,
    a marker then tells them apart)."""
    others = sorted({n for n in names if n not in CONTROLLER_COLORS})
    colors = {n: CONTROLLER_COLORS[n] for n in names if n in CONTROLLER_COLORS}
    colors.update({n: OTHER_COLORS[k % len(OTHER_COLORS)] for k, n in enumerate(others)})
    return colors


class PlotError(RuntimeError):
    """A figure cannot be drawn (matplotlib missing, a run folder incomplete)."""


def pyplot():
    """matplotlib.pyplot on the Agg backend; PlotError without matplotlib."""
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


def figure(kind: str, ncols: int = 1, nrows: int = 1):
    """A figure of size FIGSIZE[kind] and its axes, flat."""
    plt = pyplot()
    fig, axes = plt.subplots(
        nrows, ncols, figsize=FIGSIZE[kind], dpi=DPI, squeeze=False, layout="constrained"
    )
    return fig, axes.ravel()


def save(fig, out: Path) -> Path:
    """Write `fig` to `out` (its folder made) and close it."""
    import matplotlib.pyplot as plt

    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI)
    plt.close(fig)
    return out


def robot_colors(n: int):
    """The colours of robots 0..n-1 (tab10, cycling)."""
    import matplotlib

    cmap = matplotlib.colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def rgb(name: str) -> tuple[float, float, float]:
    from matplotlib.colors import to_rgb

    return to_rgb(name)
