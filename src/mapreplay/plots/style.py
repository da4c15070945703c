"""What every figure and table of ``mapreplay plot`` shares: the order of environments and settings,
the colours, and saving a figure in each format."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mapreplay.experiments.results import BASELINE

# The paper's order (Figures 2-4); other environments follow alphabetically.
ENV_ORDER = ["InvertedPendulum-v5", "Reacher-v5", "HalfCheetah-v5", "Walker2d-v5"]
GROUP_ORDER = {
    BASELINE: 0,
    "a_T": 1,
    "h_T": 2,
    "gwr": 3,
    "fifo": 4,
    "reservoir": 5,
    "coverage": 6,
    "authors": 7,
}
FIG_FORMATS = ("png", "pdf")
# Figures 2 and 3: a sweep's own settings take a colour scale; the comparisons beside it (a
# smaller FIFO, a reservoir, the authors' code) these colours, and dotted lines
SWEEP_GROUPS = (BASELINE, "a_T", "h_T")
COMPARISON_COLORS = ("tab:red", "tab:orange", "tab:cyan", "tab:pink", "tab:brown", "tab:gray")


def env_key(env: str) -> tuple[int, str]:
    base = env.split("-v")[0]
    for i, known in enumerate(ENV_ORDER):
        if env == known or base == known.split("-v")[0]:
            return (i, env)
    return (len(ENV_ORDER), env)


def setting_key(group: str, value: float, label: str) -> tuple[int, float, str]:
    # thresholds from high (close to the baseline) to low, as in the paper's legends
    v = -value if not math.isnan(value) else 0.0
    return (GROUP_ORDER.get(group, 9), v, label)


def sorted_table(df: pd.DataFrame, extra: Sequence[str] = ()) -> pd.DataFrame:
    """``df`` in the figures' order: environment (:func:`env_key`), setting
    (:func:`setting_key`), then the ``extra`` columns; rows that tie keep their order. The key
    is computed once per setting, not per row (a curve of 600k steps)."""
    if df.empty:
        return df
    names = ["env", "group", "value", "setting"]
    codes = df.groupby(names, sort=False, dropna=False).ngroup().to_numpy()  # a setting's rows share one
    first = df.iloc[np.unique(codes, return_index=True)[1]]  # each setting's first row, in code order
    keys = [(env_key(e), setting_key(g, float(v), lab))
            for e, g, v, lab in zip(*(first[c].tolist() for c in names), strict=True)]  # fmt: skip
    rank = np.empty(len(keys), np.int64)
    rank[sorted(range(len(keys)), key=keys.__getitem__)] = np.arange(len(keys))
    order = [df[c].to_numpy() for c in reversed(extra)] + [rank[codes]]
    return df.iloc[np.lexsort(order)].reset_index(drop=True)  # (lexsort is stable: ties keep order)


def colors(labels: list[str]) -> dict[str, Any]:
    import matplotlib

    cmap = matplotlib.colormaps["viridis"]
    others = [lab for lab in labels if lab != BASELINE]
    out: dict[str, Any] = {BASELINE: "black"}
    for i, lab in enumerate(others):
        out[lab] = cmap(0.85 * i / max(1, len(others) - 1))
    return out


def save_figure(fig: Any, out: Path, stem: str) -> list[str]:
    """``fig`` as ``stem.png`` and ``stem.pdf`` in ``out``, each written atomically."""
    import matplotlib.pyplot as plt

    names = []
    for ext in FIG_FORMATS:
        name = f"{stem}.{ext}"
        savefig_atomic(fig, out / name, ext, dpi=150 if ext == "png" else None)
        names.append(name)
    plt.close(fig)
    return names


def savefig_atomic(fig: Any, path: Path, fmt: str, dpi: float | None = None) -> None:
    """``fig.savefig`` through a temporary file in ``path``'s folder and a rename: a failure (a
    full disk, a read-only folder) leaves ``path`` as it was, and its ``OSError`` names it."""
    from mapreplay.common.files import atomic_open

    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, dpi=dpi, format=fmt)


def write_csv(df: pd.DataFrame, path: Path) -> None:
    """``df`` as CSV at ``path``, atomically, its text cells safe to open in a spreadsheet
    (:func:`~mapreplay.plots.archive.spreadsheet_safe`)."""
    from mapreplay.common.files import atomic_open
    from mapreplay.plots.archive import spreadsheet_safe

    with atomic_open(path, "w", newline="", encoding="utf-8") as fh:
        spreadsheet_safe(df).to_csv(fh, index=False, lineterminator="\n")
