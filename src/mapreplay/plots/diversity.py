"""The batch-diversity figure of ``mapreplay plot``: ``batch_diversity`` (the mean pairwise
distance between the states of a replayed batch, :mod:`mapreplay.training.diversity`) against time, one
panel per environment, one line per setting, mean ± std over seeds. Drawn when some run under
the results folder logged the column (runs from before it existed did not)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from mapreplay.experiments.results import Run
from mapreplay.plots.curves import column_curves, draw_lines, label_map, legend_loc

COLUMN = "batch_diversity"
FIGURE = "fig_batch_diversity"
CURVES_FILE = "curves_diversity.csv"


def write(runs: list[Run], table: pd.DataFrame, root: Path, out: Path) -> tuple[list[str], list[str]]:
    """Write ``curves_diversity.csv`` and the figure (png, pdf) to ``out`` when there is
    anything to draw; returns the figures' and the tables' file names."""
    import matplotlib.pyplot as plt

    from mapreplay.plots.style import colors, env_key, save_figure, write_csv

    curves = column_curves(runs, label_map(table), root, COLUMN)
    if curves.empty:
        return [], []
    write_csv(curves, out / CURVES_FILE)
    envs = sorted(curves["env"].unique(), key=env_key)
    fig, axes = plt.subplots(1, len(envs), figsize=(5.2 * len(envs), 3.8), squeeze=False)
    for ax, env, letter in zip(axes[0], envs, "ABCDEFGHIJKLMNOP", strict=False):
        e = curves[curves["env"] == env]
        draw_lines(ax, e, colors(list(e["setting"].unique())))
        ax.set_title(f"({letter}) Batch diversity, {env}", fontsize=10, loc="left")
        ax.set_xlabel("time step")
        ax.set_ylabel("mean pairwise state distance in a batch")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc=legend_loc(e))
    fig.tight_layout()
    return save_figure(fig, out, FIGURE), [CURVES_FILE]
