"""Figure 6 and Table 6 of ``mapreplay plot``: the forgetting test at one byte budget, from runs
on a task-switching environment whose memories were given ``capacity_bytes``.

- Table 6 (``table6_budget.csv``, and in ``report.md``): per environment and memory (setting),
  mean ± std over seeds (sample std, n − 1): the bytes at the end (and the most any seed held,
  beside the budget), task A's return at the switch and at the end, the fraction kept (each
  seed's end / switch, averaged; and of the means, task A's mean at the end over its mean at the
  switch, which a seed that barely learned task A cannot inflate), task B's
  return at the end, both tasks' mean over the last 20k steps (:func:`~mapreplay.plots.tables.
  last_steps_mean`), the batch diversity (the mean over a run's evaluations), and Welch's t of
  the fraction kept and of task B at the end against the reference memory: the float16 reservoir
  of the same environment (else a reservoir), with its Welch-Satterthwaite degrees of freedom.
- ``fig6_budget.{png,pdf}``: task B at the end against task A kept, one point per memory (mean ±
  std), one panel per environment.

Runs without a budget (the unbounded FIFO, a map) join the table as they are: their bytes show
what they held."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mapreplay.experiments.results import Run
from mapreplay.memory.budget import parse_bytes
from mapreplay.plots.curves import has_column, label_map, rel_path
from mapreplay.plots.forgetting import TASK_A, TASK_B, run_figures, task_runs
from mapreplay.plots.tables import last_steps_mean

FIGURE = "fig6_budget"
GOAL_KEPT = 0.9  # the goal (issue 23): task A's return kept, end / switch ...
GOAL_TASK_B = 1277  # ... and task B's at the end, the 20k FIFO's mean in Table 5
TABLE_FILE = "table6_budget.csv"
DIVERSITY = "batch_diversity"
MEASURES = ("final_bytes", "task_a_at_switch", "task_a_end", "kept", "task_b_end", "task_a_last",
            "task_b_last", "diversity")  # fmt: skip


def budget_runs(runs: list[Run]) -> list[Run]:
    """The task-switching runs, when at least one of them had a byte budget (else none)."""
    tasks = task_runs(runs)
    return tasks if any(r.config.get("capacity_bytes") is not None for r in tasks) else []


def figures_of(run: Run) -> dict[str, float]:
    """One run's Table 6 figures."""
    m = pd.DataFrame(run.rows)
    out = run_figures(run)
    steps = float(run.max_timesteps)
    out["task_a_last"] = last_steps_mean(m, steps, TASK_A)
    out["task_b_last"] = last_steps_mean(m, steps, TASK_B)
    div = m[DIVERSITY].to_numpy(dtype=float) if has_column(run, DIVERSITY) else np.array([])
    out["diversity"] = float(np.nanmean(div)) if np.isfinite(div).any() else math.nan
    try:
        out["budget"] = float(parse_bytes(run.config.get("capacity_bytes")))
    except ValueError:  # no budget (the unbounded FIFO, a map)
        out["budget"] = math.nan
    return out


def mean_std(values: list[float]) -> tuple[float, float, int]:
    """Mean, sample std (n − 1; NaN for one value) and count of the finite values."""
    v = np.array([x for x in values if math.isfinite(x)], dtype=float)
    if not len(v):
        return math.nan, math.nan, 0
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else math.nan, len(v)


def welch(a: list[float], b: list[float]) -> tuple[float, float]:
    """Welch's t of ``a`` against ``b`` (finite values) and its Welch-Satterthwaite degrees of
    freedom; NaN where either has fewer than two values or both have no spread."""
    x = np.array([v for v in a if math.isfinite(v)], dtype=float)
    y = np.array([v for v in b if math.isfinite(v)], dtype=float)
    if len(x) < 2 or len(y) < 2:
        return math.nan, math.nan
    vx, vy = x.var(ddof=1) / len(x), y.var(ddof=1) / len(y)
    if vx + vy == 0:
        return math.nan, math.nan
    t = (x.mean() - y.mean()) / math.sqrt(vx + vy)
    df = (vx + vy) ** 2 / (vx**2 / (len(x) - 1) + vy**2 / (len(y) - 1))
    return float(t), float(df)


def kept_of_means(figs: list[dict[str, float]]) -> float:
    """Task A's mean return at the end over its mean at the switch, over the seeds that have both
    (finite): one seed that barely learned task A (a small return at the switch) cannot make it
    large, as it can the mean of the seeds' fractions. NaN without such a seed, or when the mean at
    the switch is not positive."""
    both = [(f["task_a_end"], f["task_a_at_switch"]) for f in figs]
    both = [(e, s) for e, s in both if math.isfinite(e) and math.isfinite(s)]
    if not both:
        return math.nan
    a_end, a_switch = (float(np.mean(v)) for v in zip(*both, strict=True))
    return a_end / a_switch if a_switch > 0 else math.nan


def reference_label(labels: list[str]) -> str | None:
    """The memory the others are tested against: the float16 reservoir, else a reservoir."""
    for want in (lambda s: s.startswith("reservoir") and "float16" in s, lambda s: s.startswith("reservoir")):
        found = [s for s in labels if want(s)]
        if found:
            return sorted(found)[0]
    return None


def table6(runs: list[Run], labels: dict[str, str], root: Path) -> pd.DataFrame:
    per: dict[tuple[str, str], list[tuple[Run, dict[str, float]]]] = {}
    for r in runs:
        per.setdefault((r.env, labels[rel_path(r, root)]), []).append((r, figures_of(r)))
    rows = []
    for env in dict.fromkeys(e for e, _ in per):
        settings = [s for e, s in per if e == env]
        ref = reference_label(settings)
        ref_figs = [f for _, f in per[(env, ref)]] if ref is not None else []
        for label in settings:
            items = per[(env, label)]
            figs = [f for _, f in items]
            row: dict[str, Any] = {"env": env, "setting": label, "group": items[0][0].setting.group,
                                   "value": items[0][0].setting.value, "seeds": len(items),
                                   "budget": figs[0]["budget"],
                                   "final_bytes_max": max(f["final_bytes"] for f in figs)}  # fmt: skip
            for key in MEASURES:
                row[f"{key}_mean"], row[f"{key}_std"], row[f"{key}_n"] = mean_std([f[key] for f in figs])
            row["kept_of_means"] = kept_of_means(figs)
            row["reference"] = ref or ""
            for key in ("kept", "task_b_end"):
                t, df = welch([f[key] for f in figs], [f[key] for f in ref_figs]) if label != ref else (
                    math.nan, math.nan)  # fmt: skip
                row[f"t_{key}"], row[f"df_{key}"] = t, df
            rows.append(row)
    from mapreplay.plots.style import sorted_table

    return sorted_table(pd.DataFrame(rows)) if rows else pd.DataFrame()


def markdown(table: pd.DataFrame) -> str:
    from mapreplay.plots.report import fmt_num, fmt_pm, md_table

    if table.empty:
        return ""
    parts = ["## Forgetting at one byte budget", "",
             f"Figure 6 (`{FIGURE}.png`): task B at the end against task A kept.", ""]  # fmt: skip
    for env, t in table.groupby("env", sort=False):
        rows = []
        for _, r in t.iterrows():
            kept = fmt_pm(r["kept_mean"], r["kept_std"], 2)
            if r["kept_n"] != r["seeds"]:
                kept += f" ({r['kept_n']} of {r['seeds']})"
            rows.append([
                str(r["setting"]), str(r["seeds"]),
                f"{r['final_bytes_mean']:,.0f} (max {r['final_bytes_max']:,.0f})",
                fmt_pm(r["task_a_at_switch_mean"], r["task_a_at_switch_std"], 0),
                fmt_pm(r["task_a_end_mean"], r["task_a_end_std"], 0), kept, fmt_num(r["kept_of_means"], 2),
                fmt_pm(r["task_b_end_mean"], r["task_b_end_std"], 0),
                fmt_pm(r["task_a_last_mean"], r["task_a_last_std"], 0),
                fmt_pm(r["task_b_last_mean"], r["task_b_last_std"], 0),
                fmt_pm(r["diversity_mean"], r["diversity_std"], 1),
                fmt_num(r["t_kept"], 2), fmt_num(r["t_task_b_end"], 2),
            ])  # fmt: skip
        header = ["Memory", "Seeds", "Bytes at the end (mean, max)", "Task A at the switch",
                  "Task A at the end", "Task A kept", "Task A kept, of the means", "Task B at the end",
                  "Task A, last 20k", "Task B, last 20k", "Batch diversity", "Welch t, kept",
                  "Welch t, task B"]  # fmt: skip
        ref = t["reference"].iloc[0] or "none"
        parts += [
            f"Table 6: {env}, every memory at one byte budget (mean ± std over seeds, sample std "
            f"n − 1; Welch's t against {ref}; the last 20k steps as `plots.last_steps_mean` defines "
            "them).",
            "",
            md_table(header, rows),
            "",
        ]
    return "\n".join(parts)


def write(runs: list[Run], table: pd.DataFrame, root: Path, out: Path) -> tuple[list[str], list[str], str]:
    """Figure 6 and Table 6, when the task-switching runs include a byte budget; returns the
    figures' and the tables' file names and the report's section."""
    import matplotlib.pyplot as plt

    from mapreplay.plots.style import colors, env_key, save_figure, write_csv

    selected = budget_runs(runs)
    if not selected:
        return [], [], ""
    t6 = table6(selected, label_map(table), root)
    write_csv(t6, out / TABLE_FILE)
    envs = sorted(t6["env"].unique(), key=env_key)
    fig, axes = plt.subplots(1, len(envs), figsize=(9.0 * len(envs), 4.8), squeeze=False)
    for ax, env in zip(axes[0], envs, strict=True):
        e = t6[t6["env"] == env]
        palette = colors(list(e["setting"]))
        for _, r in e.iterrows():
            ax.errorbar(r["kept_mean"], r["task_b_end_mean"], xerr=r["kept_std"], yerr=r["task_b_end_std"],
                        marker="o", capsize=3, color=palette[r["setting"]], label=r["setting"])  # fmt: skip
        # the goal of the budget test (docs/FORGETTING.md): keep 0.9 of task A, learn task B as the 20k FIFO
        ax.axvline(GOAL_KEPT, color="0.5", lw=0.8, ls="--")
        ax.axhline(
            GOAL_TASK_B,
            color="0.5",
            lw=0.8,
            ls="--",
            label=f"goal: kept ≥ {GOAL_KEPT}, task B ≥ {GOAL_TASK_B:,}",
        )
        ax.set_title(env, fontsize=10, loc="left")
        ax.set_xlabel("task A kept at the end (end / at the switch)")
        ax.set_ylabel("task B return at the end")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))  # beside: no point hidden
    fig.suptitle("One byte budget: task A kept and task B learned\n(mean ± std over seeds)", fontsize=11)
    fig.tight_layout()
    return save_figure(fig, out, FIGURE), [TABLE_FILE], markdown(t6)
