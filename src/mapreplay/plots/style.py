"""What every figure and table of ``mapreplay plot`` shares: the order of environments and settings,
the colours, and saving a figure in each format."""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mapreplay.experiments.results import BASELINE

# The paper's order (Figures 2-4); other environments follow alphabetically.
ENV_ORDER = ["InvertedPendulum-v5", "Reacher-v5", "HalfCheetah-v5", "Walker2d-v5"]
GROUP_ORDER = {BASELINE: 0, "a_T": 1, "h_T": 2, "gwr": 3, "fifo": 4, "reservoir": 5, "authors": 6}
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
    names = ("env", "group", "value", "setting")
    cells = [tuple("nan" if c == "value" and v != v else v for c, v in zip(names, row, strict=True))
             for row in zip(*(df[c] for c in names), strict=True)]  # fmt: skip
    distinct = list(dict.fromkeys(cells))

    def key(cell: tuple[Any, ...]) -> tuple[Any, ...]:
        env, group, value, label = cell
        return (env_key(env), setting_key(group, math.nan if value == "nan" else value, label))

    rank = {cell: i for i, cell in enumerate(sorted(distinct, key=key))}
    keys = [df[c].to_numpy() for c in reversed(extra)] + [np.array([rank[c] for c in cells])]
    return df.iloc[np.lexsort(keys)].reset_index(drop=True)  # (lexsort is stable: ties keep order)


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
    from mapreplay.common.files import naming_target, new_file_mode

    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            if hasattr(os, "fchmod"):  # mkstemp's 0o600 otherwise
                os.fchmod(fh.fileno(), new_file_mode())
            fig.savefig(fh, dpi=dpi, format=fmt)
        os.replace(tmp, path)
        tmp = None
    except OSError as exc:
        raise naming_target(exc, path) from exc
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def write_csv(df: pd.DataFrame, path: Path) -> None:
    """``df`` as CSV at ``path``, atomically, its text cells safe to open in a spreadsheet
    (:func:`~mapreplay.plots.archive.spreadsheet_safe`)."""
    from mapreplay.plots.archive import spreadsheet_safe
    from mapreplay.training.rundir import write_atomic

    write_atomic(path, spreadsheet_safe(df).to_csv(index=False, lineterminator="\n"))
