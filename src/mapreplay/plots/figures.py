"""The paper's figures from the tables (:mod:`mapreplay.plots.tables`): Figures 2 and 3 (return and
memory size over time steps) and Figure 4 (return against final memory, with labels that keep
clear of each other)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import pandas as pd

from mapreplay.experiments.results import BASELINE
from mapreplay.plots.curves import drawn
from mapreplay.plots.style import COMPARISON_COLORS, SWEEP_GROUPS, colors, env_key

if TYPE_CHECKING:
    from matplotlib.axes import Axes

# Figure 4's labels: where one may go, in points from its point, tried in this order: right
# above, right below, left above, left below, then further up and down. (dx, dy, alignment)
LABEL_OFFSETS = ((4, 3, "left"), (4, -11, "left"), (-4, 3, "right"), (-4, -11, "right"),
                 (4, 12, "left"), (4, -20, "left"), (-4, 12, "right"), (-4, -20, "right"))  # fmt: skip
Box = tuple[float, float, float, float]  # x0, y0, x1, y1 in display space


def curve_figure(curves: pd.DataFrame, groups: set[str], title: str) -> Any:
    import matplotlib.pyplot as plt

    sel = curves[curves["group"].isin(groups)]
    # an environment with no trial of this figure's kind is left out (its baseline alone says
    # nothing here), unless the figure would be empty without it
    trials = sel[sel["group"] != BASELINE]
    envs = sorted((trials if len(trials) else sel)["env"].unique(), key=env_key)
    fig, axes = plt.subplots(len(envs), 2, figsize=(11, 3.2 * len(envs)), squeeze=False)
    letters = iter("ABCDEFGHIJKLMNOPQRSTUVWXYZ")
    for row, env in zip(axes, envs, strict=True):
        e = sel[sel["env"] == env]
        pairs = e[["setting", "group"]].drop_duplicates()  # (unique: a curve may have 600k steps)
        group_of = dict(zip(pairs["setting"].tolist(), pairs["group"].tolist(), strict=True))
        labels = list(pairs["setting"].unique())
        palette = colors([lab for lab in labels if group_of[lab] in SWEEP_GROUPS])
        for i, lab in enumerate(lab for lab in labels if group_of[lab] not in SWEEP_GROUPS):
            palette[lab] = COMPARISON_COLORS[i % len(COMPARISON_COLORS)]
        ax_r: Axes = row[0]
        ax_m: Axes = row[1]
        for lab in labels:
            c = e[e["setting"] == lab].sort_values("timestep")
            steps = c["timestep"].to_numpy(dtype=float)
            for ax, col in ((ax_r, "return"), (ax_m, "memory")):
                mean, std = c[f"{col}_mean"].to_numpy(dtype=float), c[f"{col}_std"].to_numpy(dtype=float)
                t, mu, lo, hi = drawn(steps, mean, std)  # (a long curve as its envelope)
                style = "--" if lab == BASELINE else "-" if group_of[lab] in SWEEP_GROUPS else ":"
                ax.plot(t, mu, style, color=palette[lab], label=lab, lw=1.4)
                ax.fill_between(t, lo, hi, color=palette[lab], alpha=0.18, lw=0)
        ax_r.set_title(f"({next(letters)}) Episode return, {env}", fontsize=10, loc="left")
        ax_m.set_title(f"({next(letters)}) Memory size, {env}", fontsize=10, loc="left")
        ax_r.set_ylabel("evaluation return")
        ax_m.set_ylabel("nodes / stored rows")
        for ax in row:
            ax.set_xlabel("time step")
            ax.grid(alpha=0.3)
        ax_m.legend(fontsize=8, loc="upper left")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def tradeoff_figure(summary: pd.DataFrame) -> Any:
    """Figure 4: mean return against final memory, in nodes/rows (top row, the paper's measure)
    and in bytes (bottom row: what the memories really hold, in the layout they were logged
    with), one column per environment."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    envs = sorted(summary["env"].unique(), key=env_key)
    fig, axes = plt.subplots(2, len(envs), figsize=(4.6 * len(envs), 7.4), squeeze=False)
    # each group its marker, name and colour, the same in every panel
    markers = {"a_T": ("o", "a_T trials", "C0"), "h_T": ("^", "h_T trials", "C1"),
               "gwr": ("s", "GWR-R other", "C5"), "fifo": ("x", "FIFO (smaller)", "C2"),
               "reservoir": ("+", "reservoir", "C4"), "coverage": ("P", "coverage", "C6"),
               "authors": ("D", "authors' code", "C3"),
               BASELINE: ("*", "baseline", "black")}  # fmt: skip
    panels = (("final_nodes_mean", "final memory size (nodes / rows)"),
              ("final_bytes_mean", "final memory (MiB)"))  # fmt: skip
    letters = iter("ABCDEFGHIJKLMNOPQRSTUVWXYZ")
    # each axes' labels (x, y, text), placed once the layout is final
    pending: dict[Any, list[tuple[float, float, str]]] = {}
    for row, (column, xlabel) in enumerate(panels):
        scale = 2**20 if column == "final_bytes_mean" else 1
        for ax, env in zip(axes[row], envs, strict=False):
            s = summary[summary["env"] == env]
            for group, (marker, name, color) in markers.items():
                g = s[s["group"] == group].sort_values(column)
                if g.empty:
                    continue
                ls = "-" if group in ("a_T", "h_T") else "none"
                ax.errorbar(
                    g[column] / scale, g["mean_return_mean"], yerr=g["mean_return_std"],
                    marker=marker, linestyle=ls, capsize=3, label=name, ms=9 if marker == "*" else 6,
                    color=color,
                )  # fmt: skip
                labels = [point_label(v) if group != BASELINE else "" for v in g["setting"]]
                pending.setdefault(ax, []).extend(
                    zip((g[column] / scale).tolist(), g["mean_return_mean"].tolist(), labels, strict=True)
                )
            ax.set_title(f"({next(letters)}) {env}", fontsize=10, loc="left")
            if scale == 1:  # 30k, not 30000: Reacher's five-digit ticks ran into each other
                ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v / 1000:g}k"))
            ax.set_xlabel(xlabel)
            ax.set_ylabel("mean return over all evaluations")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.canvas.draw()  # the layout and the legends' places, which the labels keep clear of
    for ax, points in pending.items():
        label_points(ax, [p[0] for p in points], [p[1] for p in points], [p[2] for p in points])
    return fig


def point_label(setting: Any) -> str:
    """A setting's label beside its point: ``a_T=0.96``; the authors'-code variant as
    ``a_T=0.96 (authors')`` (its full label ran across its neighbours' on InvertedPendulum)."""
    return str(setting).replace(", h_T = 1, authors' code", " (authors')").replace(" = ", "=")


def label_points(ax: Any, xs: Sequence[float], ys: Sequence[float], labels: Sequence[str]) -> None:
    """Annotate each point of an axes (all its series at once) with its label, at the first of
    ``LABEL_OFFSETS`` where the label's box overlaps no label placed before it, no point and not
    the legend, and stays inside the axes; where none is free, at the first offset. A point whose
    label is empty is only kept clear. Call it once the figure's layout is final and drawn (the
    draw fixes the legend's place): the boxes are measured in display space. (Reacher's a_T .91
    and .83 end within 5 % of each other, its h_T .65 beside a_T .68: labels placed by x alone,
    one series at a time, ran into each other.)"""
    renderer = ax.figure.canvas.get_renderer()
    frame = ax.get_window_extent(renderer)
    taken: list[Box] = []
    for x, y in zip(xs, ys, strict=True):  # each point as a box of ±4 px
        px, py = ax.transData.transform((x, y))
        taken.append((px - 4, py - 4, px + 4, py + 4))
    legend = ax.get_legend()
    if legend is not None:
        lb = legend.get_window_extent(renderer)
        taken.append((lb.x0, lb.y0, lb.x1, lb.y1))

    def place(x: float, y: float, text: str, dx: int, dy: int, ha: str) -> tuple[Any, Box]:
        ann = ax.annotate(text, (x, y), fontsize=7, xytext=(dx, dy), textcoords="offset points", ha=ha)
        box = ann.get_window_extent(renderer)
        return ann, (box.x0, box.y0, box.x1, box.y1)

    for x, y, text in zip(xs, ys, labels, strict=True):
        if not text:
            continue
        for dx, dy, ha in LABEL_OFFSETS:
            ann, b = place(x, y, text, dx, dy, ha)
            inside = b[0] >= frame.x0 and b[2] <= frame.x1 and b[1] >= frame.y0 and b[3] <= frame.y1
            if inside and not any(overlap(b, t) for t in taken):
                break
            ann.remove()
        else:  # no free place: the first one, where a reader looks first
            ann, b = place(x, y, text, *LABEL_OFFSETS[0])
        taken.append(b)


def overlap(a: Box, b: Box) -> bool:
    """Whether two boxes (x0, y0, x1, y1) share area."""
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]
