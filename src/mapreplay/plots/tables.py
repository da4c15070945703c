"""The tables of ``mapreplay plot``: one row per run (``runs.csv``), per setting (``summary.csv``)
and per setting and time step (``curves.csv``), a previous plot's tables read back (``--archive``),
and the docs' "last 20k steps" (:func:`last_steps_mean`).

Standard deviations are over seeds, population form (``ddof=0``, as ``numpy.std``)."""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mapreplay.experiments.results import BASELINE, Run, signature
from mapreplay.plots.archive import (  # noqa: F401  (re-exported: mapreplay.plots names them here)
    ARCHIVE_PREFIX,
    CURVES_COLUMNS,
    RUNS_COLUMNS,
    archived_tables,
)
from mapreplay.plots.curves import columns_of, mean_std_by
from mapreplay.plots.style import sorted_table

# "the last 20k steps" of a run (docs/REPRODUCTION.md, docs/EQUAL_SIZE.md): :func:`last_steps_mean`
LAST_STEPS = 20_000


SWEEP_SETTING = "sweep setting"  # a matched run's setting in its sweep (sweep.json), for its label


def disambiguate(runs: list[Run]) -> dict[Path, str]:
    """Labels per run. Runs of one environment that share a label but differ in a setting the
    label does not show (say ``sampling``: what :func:`~mapreplay.training.rundir.changes_results`
    counts) get that difference appended, so they are not averaged together. A FIFO matched per
    seed has one capacity per seed and is still one setting: matched runs differ by their
    sweep setting instead (two settings with one ``capacity_label`` are not one row)."""
    labels: dict[Path, str] = {}

    def values(r: Run) -> dict[str, Any]:
        matched = isinstance(r.meta.get("match"), dict)
        out: dict[str, Any] = {k: v for k, v in r.config.items() if not (matched and k == "capacity")}
        if matched:
            out[SWEEP_SETTING] = f"{r.meta.get('sweep')}/{r.meta.get('setting')}"
        return out

    def sig(r: Run) -> tuple[tuple[str, str], ...]:
        return signature(values(r))

    buckets: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for r in runs:
        buckets[(r.env, r.setting.label)].append(r)
    for (_, label), bucket in buckets.items():
        if len({sig(r) for r in bucket}) == 1:
            for r in bucket:
                labels[r.path] = label
            continue
        keys = sorted({k for r in bucket for k, _ in sig(r)})
        varying = [k for k in keys if len({repr(values(r).get(k)) for r in bucket}) > 1]
        for r in bucket:
            extra = ", ".join(f"{k}={values(r).get(k)}" for k in varying)
            labels[r.path] = f"{label} [{extra}]"
    return labels


def runs_table(runs: list[Run], root: Path) -> pd.DataFrame:
    """One row per run: its setting, and the final and mean figures of its ``metrics.csv``."""
    labels = disambiguate(runs)
    rows = []
    for r in runs:
        s = r.setting
        m = pd.DataFrame(columns_of(r))
        has = not m.empty
        rows.append(
            {
                "env": r.env,
                "setting": labels[r.path],
                "group": s.group,
                "value": s.value,
                "seed": r.seed,
                "complete": r.complete,
                "evaluations": len(m),
                "final_timestep": m["timestep"].iloc[-1] if has else math.nan,
                "final_nodes": m["memory_size"].iloc[-1] if has else math.nan,
                "final_bytes": m["memory_bytes"].iloc[-1] if has else math.nan,
                "mean_return": m["eval_return_mean"].mean() if has else math.nan,
                "final_return": m["eval_return_mean"].iloc[-1] if has else math.nan,
                "runtime_s": m["wall_s"].iloc[-1] if has else math.nan,
                "path": str(r.path.relative_to(root)) if r.path != root else ".",
            }
        )
    df = pd.DataFrame(rows, columns=RUNS_COLUMNS)
    return sorted_table(df, extra=["seed"])


def last_steps_mean(
    metrics: pd.DataFrame, max_timesteps: float, column: str = "eval_return_mean", steps: int = LAST_STEPS
) -> float:
    """The mean of ``column`` over a run's last ``steps`` steps (the docs' "last 20k steps"): over
    the evaluations at timesteps strictly greater than ``max_timesteps - steps``, so the one at
    ``max_timesteps - steps`` itself is not among them. For a 100k-step run evaluated every 2,500
    steps, the 8 evaluations at 82.5k, 85k, ..., 100k (not the one at 80k). ``metrics``: a run's
    ``metrics.csv`` as a table, or one setting's rows of ``curves.csv`` with ``column=
    "return_mean"`` (the mean over seeds, when every seed reached every step). NaN when no
    evaluation falls in the window."""
    t = metrics["timestep"].to_numpy(dtype=float)
    v = metrics[column].to_numpy(dtype=float)[t > max_timesteps - steps]
    return float(v.mean()) if len(v) else math.nan


def std_over_seeds(x: pd.Series) -> float:
    return float(np.std(x.to_numpy(dtype=float))) if len(x) else math.nan


def summary_table(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per environment and setting: means and stds over seeds, and ratios to the baseline
    of the same environment (NaN when that environment has no baseline)."""
    out = []
    for (env, setting), g in runs.groupby(["env", "setting"], sort=False):
        row: dict[str, Any] = {
            "env": env,
            "setting": setting,
            "group": g["group"].iloc[0],
            "value": g["value"].iloc[0],
            "seeds": len(g),
            "complete": int(g["complete"].sum()),
        }
        for col in ("final_nodes", "final_bytes", "mean_return", "final_return", "runtime_s"):
            row[f"{col}_mean"] = float(g[col].mean())
            row[f"{col}_std"] = std_over_seeds(g[col])
        out.append(row)
    df = pd.DataFrame(out)
    if df.empty:
        return df
    base = df[df["group"] == BASELINE].set_index("env")
    ref = df["env"].map(lambda e: base.loc[e] if e in base.index else None)

    def ratio(col: str, scale: float = 1.0) -> pd.Series:
        return pd.Series(
            [
                scale * v / b[col] if b is not None and b[col] else math.nan
                for v, b in zip(df[col], ref, strict=True)
            ]
        )

    df["memory_pct_of_baseline"] = ratio("final_nodes_mean", 100.0)
    df["bytes_pct_of_baseline"] = ratio("final_bytes_mean", 100.0)
    df["runtime_ratio"] = ratio("runtime_s_mean")
    return sorted_table(df)


def curves_table(runs: list[Run], table: pd.DataFrame, root: Path) -> pd.DataFrame:
    """Mean and std over seeds of return and memory size, per environment, setting and time step
    (``n``: how many runs reached that time step). Computed with numpy per setting (a run of
    600k evaluations is one array per column, not 600k rows of text)."""
    label_of = {p: s for p, s in zip(table["path"], table["setting"], strict=True)}
    settings: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for r in runs:
        if r.rows:
            rel = str(r.path.relative_to(root)) if r.path != root else "."
            settings[(r.env, label_of[rel])].append(r)
    frames = []
    for (env, label), group in settings.items():
        cols = [columns_of(r, ("timestep", "eval_return_mean", "memory_size")) for r in group]
        t = np.concatenate([np.asarray(c["timestep"], float) for c in cols])
        steps, where, n = np.unique(t, return_inverse=True, return_counts=True)
        out: dict[str, Any] = {"timestep": steps, "n": n}
        for name, col in (("return", "eval_return_mean"), ("memory", "memory_size")):
            x = np.concatenate([np.asarray(c[col], float) for c in cols])
            mean, std = mean_std_by(where, x, len(steps))
            out[f"{name}_mean"], out[f"{name}_std"] = mean, std
        first = group[0].setting
        frames.append(pd.DataFrame({"env": env, "setting": label, "group": first.group, "value": first.value,
                                    **out}))  # fmt: skip
    if not frames:
        return pd.DataFrame(columns=CURVES_COLUMNS)
    return sorted_table(pd.concat(frames, ignore_index=True)[CURVES_COLUMNS], extra=["timestep"])
