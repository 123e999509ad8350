"""Figures of runs and experiments (matplotlib, Agg backend, imported only when drawing).

The paper's figures (section V): Fig. 2, H and E over time in set A (mean ± std over runs, both
controllers); Fig. 3, the trajectories of one set-B run, baseline beside HMPCC; Fig. 4, final H
and E against the number of robots in set B; Fig. 5, snapshots of a set-C run with the planned
trajectories and the predicted human uncertainty along the horizon.

- `canvas`: sizes, colours, `PlotError`, and the pyplot figure of a kind;
- `rundata`: a run folder read back (`load_run`);
- `drawing`: the pieces drawn on an axes (environment, trajectories, one moment of a run);
- `figures`: whole figures, and `plot_run`, the figures of one run folder (`launch.py plot`);
- `paper`: the paper's figures of an experiment (`experiment_figures`).

Every figure has a fixed size in pixels (``FIGSIZE`` x ``DPI``).  Matplotlib is the optional
extra ``plot``: without it every figure raises `PlotError`.
"""
