"""Any ``metrics.csv`` column over time, mean ± std over seeds per environment and setting, as a
table and as lines on an axis: what Figure 5 (task returns) and the batch-diversity figure draw.

Standard deviations are over seeds, population form (``ddof=0``), as in :mod:`mapreplay.plots.tables`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mapreplay.experiments.results import BASELINE, Run

CURVE_COLUMNS = ["env", "setting", "group", "value", "timestep", "n", "mean", "std"]


def label_map(table: pd.DataFrame) -> dict[str, str]:
    """Run path (as ``runs.csv`` writes it, relative to the results folder) to setting label."""
    return dict(zip(table["path"], table["setting"], strict=True))


def rel_path(run: Run, root: Path) -> str:
    return str(run.path.relative_to(root)) if run.path != root else "."


def has_column(run: Run, column: str) -> bool:
    """Whether the run logged ``column`` with at least one finite value."""
    if hasattr(run.rows, "has"):  # the typed table plot reads (mapreplay.training.metrics.Metrics)
        return bool(run.rows.has(column))
    return any(column in row and math.isfinite(row[column]) for row in run.rows)


def columns_of(run: Run, names: tuple[str, ...] | None = None) -> dict[str, Any]:
    """A run's metrics as columns (arrays), all or ``names``: from its typed table
    (:class:`~mapreplay.training.metrics.Metrics`), or from a list of rows."""
    cols = getattr(run.rows, "columns", None)
    if cols is None:
        cols = {c: [row[c] for row in run.rows] for c in (run.rows[0] if run.rows else {})}
    return {c: cols[c] for c in (names or cols) if c in cols}


def column_curves(runs: list[Run], labels: dict[str, str], root: Path, column: str) -> pd.DataFrame:
    """Mean and std over seeds of ``column`` per environment, setting and time step, over the
    runs that logged it (``n``: how many had a value at that step, NaN left out); with numpy, a
    setting at a time."""
    settings: dict[tuple[str, str], list[Run]] = {}
    for r in runs:
        if has_column(r, column):
            settings.setdefault((r.env, labels[rel_path(r, root)]), []).append(r)
    frames = []
    for (env, label), group in settings.items():
        cols = [columns_of(r, ("timestep", column)) for r in group]
        t = np.concatenate([np.asarray(c["timestep"], float) for c in cols])
        x = np.concatenate([np.asarray(c[column], float) for c in cols])
        t, x = t[~(np.isnan(t) | np.isnan(x))], x[~(np.isnan(t) | np.isnan(x))]
        steps, where, n = np.unique(t, return_inverse=True, return_counts=True)
        mean, std = mean_std_by(where, x, len(steps))
        first = group[0].setting
        frames.append(pd.DataFrame({"env": env, "setting": label, "group": first.group, "value": first.value,
                                    "timestep": steps, "n": n, "mean": mean, "std": std}))  # fmt: skip
    if not frames:
        return pd.DataFrame(columns=CURVE_COLUMNS)
    from mapreplay.plots.style import sorted_table

    return sorted_table(pd.concat(frames, ignore_index=True)[CURVE_COLUMNS], extra=["timestep"])


def mean_std_by(where: np.ndarray, x: np.ndarray, groups: int) -> tuple[np.ndarray, np.ndarray]:
    """The mean and the population std (numpy.std's, ddof 0) of ``x`` in each of ``groups``
    (``where``: each value's group), NaN left out: pandas' groupby mean and ``std(ddof=0)``."""
    ok = ~np.isnan(x)
    count = np.bincount(where, ok, groups)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.bincount(where, np.where(ok, x, 0.0), groups) / count
        dev = np.where(ok, x - mean[where], 0.0)
        std = np.sqrt(np.bincount(where, dev * dev, groups) / count)
    return mean, std


BEST_LOC_POINTS = 10_000  # matplotlib's "best" legend place scans every point (12 s for 600k)
MAX_DRAWN = 4000  # points a curve is drawn with at most (a figure is 1,650 pixels wide)


def drawn(
    t: np.ndarray, mu: np.ndarray, sd: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What a curve is drawn with: its time steps, mean, and the band ``mean ± std``. A curve
    of more than :data:`MAX_DRAWN` steps (a run of 600k evaluations: 1.4 GB to draw) is drawn
    as its envelope: ``MAX_DRAWN / 2`` runs of consecutive steps, each two points at its first and
    last step holding its least and greatest mean, and the band from its least ``mean - std``
    to its greatest ``mean + std``; at the figure's resolution the same picture. The tables
    keep every step."""
    lo, hi = mu - sd, mu + sd
    if len(t) <= MAX_DRAWN:
        return t, mu, lo, hi
    edges = np.linspace(0, len(t), MAX_DRAWN // 2 + 1).astype(np.int64)
    starts = edges[:-1]

    def pair(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.column_stack([a, b]).ravel()

    x = pair(t[starts], t[edges[1:] - 1])
    line = pair(np.fmin.reduceat(mu, starts), np.fmax.reduceat(mu, starts))
    low, high = np.fmin.reduceat(lo, starts), np.fmax.reduceat(hi, starts)
    return x, line, pair(low, low), pair(high, high)


def legend_loc(curves: pd.DataFrame) -> str:
    """Where a panel of ``curves`` puts its legend: the least covered place (matplotlib's
    ``"best"``), or the upper left when the panel draws more points than that search can afford."""
    return "best" if len(curves) <= BEST_LOC_POINTS else "upper left"


def draw_lines(ax: Any, curves: pd.DataFrame, colors: dict[str, Any]) -> None:
    """One line per setting of ``curves`` (one environment's), shaded ± std; the baseline dashed."""
    for label in curves["setting"].unique():
        c = curves[curves["setting"] == label].sort_values("timestep")
        t = c["timestep"].to_numpy(dtype=float)
        t, mu, lo, hi = drawn(t, c["mean"].to_numpy(dtype=float), c["std"].to_numpy(dtype=float))
        style = "--" if label == BASELINE else "-"
        ax.plot(t, mu, style, color=colors[label], label=label, lw=1.4)
        ax.fill_between(t, lo, hi, color=colors[label], alpha=0.18, lw=0)
