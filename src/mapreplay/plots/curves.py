"""Any ``metrics.csv`` column over time, mean ± std over seeds per environment and setting, as a
table and as lines on an axis: what Figure 5 (task returns) and the batch-diversity figure draw.

Standard deviations are over seeds, population form (``ddof=0``), as in :mod:`mapreplay.plots.tables`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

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
    runs that logged it (``n``: how many had a finite value at that step)."""
    frames = []
    for r in runs:
        if not has_column(r, column):
            continue
        m = pd.DataFrame(columns_of(r, ("timestep", column))).dropna()
        frames.append(m.assign(env=r.env, setting=labels[rel_path(r, root)], group=r.setting.group,
                               value=r.setting.value))  # fmt: skip
    if not frames:
        return pd.DataFrame(columns=CURVE_COLUMNS)
    g = pd.concat(frames, ignore_index=True).groupby(["env", "setting", "timestep"], sort=False)
    df = g.agg(group=("group", "first"), value=("value", "first"), n=(column, "size"), mean=(column, "mean"))
    df["std"] = g[column].std(ddof=0)  # numpy.std's population form, for every group at once
    df = df.reset_index()
    from mapreplay.plots.style import sorted_table

    return sorted_table(df[CURVE_COLUMNS], extra=["timestep"])


def draw_lines(ax: Any, curves: pd.DataFrame, colors: dict[str, Any]) -> None:
    """One line per setting of ``curves`` (one environment's), shaded ± std; the baseline dashed."""
    for label in dict.fromkeys(curves["setting"]):
        c = curves[curves["setting"] == label].sort_values("timestep")
        t = c["timestep"].to_numpy(dtype=float)
        mu, sd = c["mean"].to_numpy(dtype=float), c["std"].to_numpy(dtype=float)
        style = "--" if label == BASELINE else "-"
        ax.plot(t, mu, style, color=colors[label], label=label, lw=1.4)
        ax.fill_between(t, mu - sd, mu + sd, color=colors[label], alpha=0.18, lw=0)
