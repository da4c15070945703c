"""Figure 5 and Table 5 of ``mapreplay plot``: forgetting, from runs on a task-switching
environment (their ``metrics.csv`` has ``eval_return_task_a`` and ``eval_return_task_b``).

- ``fig5_forgetting.{png,pdf}``: task-A and task-B return over time, one line per memory
  (setting), mean ± std over seeds, the switch marked; one row of panels per environment;
- Table 5 (``table5_forgetting.csv``, and in ``report.md``): per environment and setting, the
  task-A return at the switch (the last evaluation at or before it) and at the end, and the
  fraction kept, ``end / at the switch``, per run and then mean ± std over seeds. The fraction
  is left empty (NaN) for a run whose task-A return at the switch is not positive: on a task
  whose returns are negative (Reacher's) it would read backwards.

The switch is the run's ``switch_at``, or its environment's default when the run left it unset.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mapreplay.experiments.results import Run
from mapreplay.plots.curves import (
    column_curves,
    columns_of,
    draw_lines,
    has_column,
    label_map,
    legend_loc,
    rel_path,
)

TASK_A, TASK_B = "eval_return_task_a", "eval_return_task_b"
FIGURE = "fig5_forgetting"
TABLE_FILE = "table5_forgetting.csv"
CURVES_FILE = "curves_tasks.csv"
TABLE_COLUMNS = ["env", "setting", "group", "value", "seeds", "switch", "final_bytes_mean",
                 "task_a_at_switch_mean", "task_a_at_switch_std", "task_a_end_mean", "task_a_end_std",
                 "kept_mean", "kept_std", "kept_n", "task_b_end_mean", "task_b_end_std"]  # fmt: skip


def task_runs(runs: list[Run]) -> list[Run]:
    return [r for r in runs if has_column(r, TASK_A) and has_column(r, TASK_B)]


def switch_step(run: Run) -> float:
    """The training step at which the run's environment switches to task B (NaN if unknown)."""
    from mapreplay.envs import DEFAULT_SWITCH_AT

    value = run.config.get("switch_at")
    if value is None:
        value = DEFAULT_SWITCH_AT.get(run.env)
    return math.nan if value is None else float(value)


def run_figures(run: Run) -> dict[str, float]:
    """One run's Table 5 figures: task-A return at the switch and at the end, the fraction kept,
    task-B return at the end, its final bytes."""
    m = pd.DataFrame(columns_of(run))
    switch = switch_step(run)
    before = m[m["timestep"] <= switch] if math.isfinite(switch) else m.iloc[:0]
    at_switch = float(before[TASK_A].iloc[-1]) if len(before) else math.nan
    end = float(m[TASK_A].iloc[-1])
    return {
        "switch": float(before["timestep"].iloc[-1]) if len(before) else math.nan,
        "task_a_at_switch": at_switch,
        "task_a_end": end,
        "kept": end / at_switch if at_switch > 0 else math.nan,
        "task_b_end": float(m[TASK_B].iloc[-1]),
        "final_bytes": float(m["memory_bytes"].iloc[-1]),
    }


def _mean_std(x: list[float]) -> tuple[float, float]:
    v = np.array([a for a in x if math.isfinite(a)], dtype=float)
    return (float(v.mean()), float(v.std())) if len(v) else (math.nan, math.nan)


def table5(runs: list[Run], labels: dict[str, str], root: Path) -> pd.DataFrame:
    per_setting: dict[tuple[str, str], list[tuple[Run, dict[str, float]]]] = {}
    for r in task_runs(runs):
        per_setting.setdefault((r.env, labels[rel_path(r, root)]), []).append((r, run_figures(r)))
    out = []
    for (env, label), items in per_setting.items():
        figs = [f for _, f in items]
        row: dict[str, Any] = {"env": env, "setting": label, "group": items[0][0].setting.group,
                               "value": items[0][0].setting.value, "seeds": len(items)}  # fmt: skip
        switches = sorted({f["switch"] for f in figs if math.isfinite(f["switch"])})
        row["switch"] = switches[0] if len(switches) == 1 else math.nan
        row["final_bytes_mean"] = _mean_std([f["final_bytes"] for f in figs])[0]
        for key in ("task_a_at_switch", "task_a_end", "kept", "task_b_end"):
            row[f"{key}_mean"], row[f"{key}_std"] = _mean_std([f[key] for f in figs])
        row["kept_n"] = sum(math.isfinite(f["kept"]) for f in figs)
        out.append(row)
    if not out:
        return pd.DataFrame(columns=TABLE_COLUMNS)
    from mapreplay.plots.style import sorted_table

    return sorted_table(pd.DataFrame(out)[TABLE_COLUMNS])


def markdown(table: pd.DataFrame) -> str:
    from mapreplay.plots.report import fmt_bytes, fmt_num, fmt_pm, md_table

    if table.empty:
        return ""
    parts = ["## Forgetting", "", f"Figure 5 (`{FIGURE}.png`): each task's return over time.", ""]
    for env, t in table.groupby("env", sort=False):
        rows = [
            [
                str(r["setting"]),
                str(r["seeds"]),
                fmt_bytes(r["final_bytes_mean"]),
                fmt_num(r["switch"], 0),
                fmt_pm(r["task_a_at_switch_mean"], r["task_a_at_switch_std"]),
                fmt_pm(r["task_a_end_mean"], r["task_a_end_std"]),
                fmt_pm(r["kept_mean"], r["kept_std"], 2)
                + ("" if r["kept_n"] == r["seeds"] else f" ({r['kept_n']} of {r['seeds']})"),
                fmt_pm(r["task_b_end_mean"], r["task_b_end_std"]),
            ]
            for _, r in t.iterrows()
        ]
        header = ["Memory", "Seeds", "Bytes at the end", "Switch (step)", "Task A at the switch",
                  "Task A at the end", "Task A kept (end / switch)", "Task B at the end"]  # fmt: skip
        parts += [
            f"Table 5: task-A return kept at the end, as a fraction of the return at the switch, {env} "
            "(mean ± std over seeds; the fraction only for runs whose task-A return at the switch is "
            "positive).",
            "",
            md_table(header, rows),
            "",
        ]
    return "\n".join(parts)


def write(runs: list[Run], table: pd.DataFrame, root: Path, out: Path) -> tuple[list[str], list[str], str]:
    """Figure 5, Table 5 and the task curves, when some run has the task columns; returns the
    figures' and the tables' file names and the report's section."""
    import matplotlib.pyplot as plt

    from mapreplay.plots.style import colors, env_key, save_figure, write_csv

    labels = label_map(table)
    selected = task_runs(runs)
    if not selected:
        return [], [], ""
    t5 = table5(selected, labels, root)
    write_csv(t5, out / TABLE_FILE)
    curves = pd.concat([column_curves(selected, labels, root, col).assign(task=task)
                        for task, col in (("a", TASK_A), ("b", TASK_B))], ignore_index=True)  # fmt: skip
    write_csv(curves, out / CURVES_FILE)
    envs = sorted(curves["env"].unique(), key=env_key)
    fig, axes = plt.subplots(len(envs), 2, figsize=(11, 3.4 * len(envs)), squeeze=False)
    letters = iter("ABCDEFGHIJKLMNOPQRSTUVWXYZ")
    for row, env in zip(axes, envs, strict=True):
        e = curves[curves["env"] == env]
        palette = colors(list(e["setting"].unique()))
        switches = sorted({s for s in (switch_step(r) for r in selected if r.env == env) if math.isfinite(s)})
        for ax, task in zip(row, "ab", strict=True):
            draw_lines(ax, e[e["task"] == task], palette)
            for s in switches:
                ax.axvline(s, color="grey", ls=":", lw=1)
            ax.set_title(f"({next(letters)}) Task {task.upper()} return, {env}", fontsize=10, loc="left")
            ax.set_xlabel("time step (dotted: the switch to task B)")
            ax.set_ylabel("evaluation return")
            ax.grid(alpha=0.3)
        row[1].legend(fontsize=7, loc=legend_loc(e[e["task"] == "b"]))
    fig.suptitle("Forgetting: each task evaluated separately")
    fig.tight_layout()
    return save_figure(fig, out, FIGURE), [TABLE_FILE, CURVES_FILE], markdown(t5)
