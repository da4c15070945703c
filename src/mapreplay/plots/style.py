"""What every figure and table of ``mapreplay plot`` shares: the order of environments and settings,
the colours, and saving a figure in each format."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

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
    if df.empty:
        return df
    key = df.apply(
        lambda r: (
            (env_key(r["env"]), setting_key(r["group"], r["value"], r["setting"]))
            + tuple(r[c] for c in extra)
        ),
        axis=1,
    )
    return df.iloc[sorted(range(len(df)), key=lambda i: key.iloc[i])].reset_index(drop=True)


def colors(labels: list[str]) -> dict[str, Any]:
    import matplotlib

    cmap = matplotlib.colormaps["viridis"]
    others = [lab for lab in labels if lab != BASELINE]
    out: dict[str, Any] = {BASELINE: "black"}
    for i, lab in enumerate(others):
        out[lab] = cmap(0.85 * i / max(1, len(others) - 1))
    return out


def save_figure(fig: Any, out: Path, stem: str) -> list[str]:
    import matplotlib.pyplot as plt

    names = []
    for ext in FIG_FORMATS:
        name = f"{stem}.{ext}"
        fig.savefig(out / name, dpi=150 if ext == "png" else None)
        names.append(name)
    plt.close(fig)
    return names
