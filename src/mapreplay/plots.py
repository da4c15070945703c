"""The paper's figures and tables from run folders: ``mapreplay plot RESULTS_DIR [--out DIR]``.

Walks ``RESULTS_DIR`` for run folders (any depth: a sweep's results or single ``mapreplay train``
runs), groups them by environment and setting (:func:`mapreplay.results.setting_of`) and writes:

- ``fig2_activation.{png,pdf}``: evaluation return (mean ± std over seeds, shaded) and memory size
  over time steps, one panel pair per environment; the baseline, the a_T settings and any other
  setting that is not an h_T one (Figure 2);
- ``fig3_habituation.{png,pdf}``: the same for the baseline and the h_T settings (Figure 3);
- ``fig4_tradeoff.{png,pdf}``: mean return over all evaluations against final memory size, a_T
  settings as dots, h_T settings as triangles, error bars = std over seeds (Figure 4);
- ``runs.csv`` (one row per run), ``summary.csv`` (one row per environment and setting),
  ``curves.csv`` (mean and std per environment, setting and time step), from which
- ``report.md``: mean total runtime per setting and its ratio to the baseline (Tables 2–4) and a
  table per environment: final memory (nodes and bytes, % of baseline), mean and final return,
  runtime ratio.
- with ``--archive DIR`` (a folder holding a previous plot's ``runs.csv`` and ``curves.csv``): the
  runs of those tables, for runs whose folders are no longer kept, in every table and figure but
  Figure 5 and the diversity figure (which need the folders' own columns), for each environment and
  setting that no run folder has (:func:`archived_tables`);
- when runs logged them: ``fig5_forgetting`` and Table 5 from a task-switching environment's
  task columns (:mod:`mapreplay.plots_forgetting`), ``fig_batch_diversity`` from the
  ``batch_diversity`` column (:mod:`mapreplay.plots_diversity`).

Standard deviations are over seeds, population form (``ddof=0``, as ``numpy.std``). "The last
20k steps" of the docs' tables is :func:`last_steps_mean`'s.
"""

from __future__ import annotations

import math
import sys
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from mapreplay.plots_report import report_markdown
from mapreplay.results import (
    BASELINE,
    Run,
    RunFolderError,
    find_run_dirs,
    is_complete,
    load_run,
    signature,
)

if TYPE_CHECKING:
    from matplotlib.axes import Axes

# The paper's order (Figures 2-4); other environments follow alphabetically.
ENV_ORDER = ["InvertedPendulum-v5", "Reacher-v5", "HalfCheetah-v5", "Walker2d-v5"]
GROUP_ORDER = {BASELINE: 0, "a_T": 1, "h_T": 2, "gwr": 3, "fifo": 4, "reservoir": 5, "authors": 6}
FIG_FORMATS = ("png", "pdf")
# the columns of runs.csv and curves.csv (which --archive reads back)
RUNS_COLUMNS = ["env", "setting", "group", "value", "seed", "complete", "evaluations",
                "final_timestep", "final_nodes", "final_bytes", "mean_return", "final_return",
                "runtime_s", "path"]  # fmt: skip
CURVES_COLUMNS = ["env", "setting", "group", "value", "timestep", "n", "return_mean", "return_std",
                  "memory_mean", "memory_std"]  # fmt: skip
ARCHIVE_PREFIX = "archive:"  # the path column of a run that comes from the archive's tables
# Figures 2 and 3: a sweep's own settings take a colour scale; the comparisons beside it (a
# smaller FIFO, a reservoir, the authors' code) these colours, and dotted lines
SWEEP_GROUPS = (BASELINE, "a_T", "h_T")
COMPARISON_COLORS = ("tab:red", "tab:orange", "tab:cyan", "tab:pink", "tab:brown", "tab:gray")
# Figure 4's labels: where one may go, in points from its point, tried in this order: right
# above, right below, left above, left below, then further up and down. (dx, dy, alignment)
LABEL_OFFSETS = ((4, 3, "left"), (4, -11, "left"), (-4, 3, "right"), (-4, -11, "right"),
                 (4, 12, "left"), (4, -20, "left"), (-4, 12, "right"), (-4, -20, "right"))  # fmt: skip
Box = tuple[float, float, float, float]  # x0, y0, x1, y1 in display space
# "the last 20k steps" of a run (docs/REPRODUCTION.md, docs/EQUAL_SIZE.md): :func:`last_steps_mean`
LAST_STEPS = 20_000


# ---------------------------------------------------------------------------------------------
# aggregation


def _env_key(env: str) -> tuple[int, str]:
    base = env.split("-v")[0]
    for i, known in enumerate(ENV_ORDER):
        if env == known or base == known.split("-v")[0]:
            return (i, env)
    return (len(ENV_ORDER), env)


def _setting_key(group: str, value: float, label: str) -> tuple[int, float, str]:
    # thresholds from high (close to the baseline) to low, as in the paper's legends
    v = -value if not math.isnan(value) else 0.0
    return (GROUP_ORDER.get(group, 9), v, label)


def _disambiguate(runs: list[Run]) -> dict[Path, str]:
    """Labels per run. Runs of one environment that share a label but differ in a setting the
    label does not show (say ``sampling``) get that difference appended, so they are not averaged
    together."""
    labels: dict[Path, str] = {}

    def sig(r: Run) -> tuple[tuple[str, str], ...]:
        # a FIFO matched per seed has one capacity per seed, and is still one setting
        matched = isinstance(r.meta.get("match"), dict)
        return signature({k: v for k, v in r.config.items() if not (matched and k == "capacity")})

    buckets: dict[tuple[str, str], list[Run]] = defaultdict(list)
    for r in runs:
        buckets[(r.env, r.setting.label)].append(r)
    for (_, label), bucket in buckets.items():
        if len({sig(r) for r in bucket}) == 1:
            for r in bucket:
                labels[r.path] = label
            continue
        keys = sorted({k for r in bucket for k, _ in sig(r)})
        varying = [k for k in keys if len({repr(r.config.get(k)) for r in bucket}) > 1]
        for r in bucket:
            extra = ", ".join(f"{k}={r.config.get(k)}" for k in varying)
            labels[r.path] = f"{label} [{extra}]"
    return labels


def runs_table(runs: list[Run], root: Path) -> pd.DataFrame:
    """One row per run: its setting, and the final and mean figures of its ``metrics.csv``."""
    labels = _disambiguate(runs)
    rows = []
    for r in runs:
        s = r.setting
        m = pd.DataFrame(r.rows)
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
    return _sorted(df, extra=["seed"])


def _sorted(df: pd.DataFrame, extra: Sequence[str] = ()) -> pd.DataFrame:
    if df.empty:
        return df
    key = df.apply(
        lambda r: (
            (_env_key(r["env"]), _setting_key(r["group"], r["value"], r["setting"]))
            + tuple(r[c] for c in extra)
        ),
        axis=1,
    )
    return df.iloc[sorted(range(len(df)), key=lambda i: key.iloc[i])].reset_index(drop=True)


def last_steps_mean(metrics: pd.DataFrame, max_timesteps: float, column: str = "eval_return_mean",
                    steps: int = LAST_STEPS) -> float:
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


def _std(x: pd.Series) -> float:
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
            row[f"{col}_std"] = _std(g[col])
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
    return _sorted(df)


def curves_table(runs: list[Run], table: pd.DataFrame, root: Path) -> pd.DataFrame:
    """Mean and std over seeds of return and memory size, per environment, setting and time step
    (``n``: how many runs reached that time step)."""
    label_of = {p: s for p, s in zip(table["path"], table["setting"], strict=True)}
    frames = []
    for r in runs:
        if not r.rows:
            continue
        m = pd.DataFrame(r.rows)[["timestep", "eval_return_mean", "memory_size"]]
        rel = str(r.path.relative_to(root)) if r.path != root else "."
        m = m.assign(env=r.env, setting=label_of[rel], group=r.setting.group, value=r.setting.value)
        frames.append(m)
    if not frames:
        return pd.DataFrame(columns=CURVES_COLUMNS)
    all_rows = pd.concat(frames, ignore_index=True)
    g = all_rows.groupby(["env", "setting", "timestep"], sort=False)
    df = g.agg(
        group=("group", "first"),
        value=("value", "first"),
        n=("eval_return_mean", "size"),
        return_mean=("eval_return_mean", "mean"),
        return_std=("eval_return_mean", _std),
        memory_mean=("memory_size", "mean"),
        memory_std=("memory_size", _std),
    ).reset_index()
    return _sorted(df[CURVES_COLUMNS], extra=["timestep"])


def archived_tables(archive: str | Path, live: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The rows of a previous plot's ``runs.csv`` and ``curves.csv`` (in ``archive``) for every
    environment and setting that no run of ``live`` (a :func:`runs_table`) has: runs whose folders
    are gone but whose figures were kept. Their ``path`` gains the prefix ``archive:``. A missing
    file or column is a ``ValueError`` that names it."""
    archive = Path(archive)
    tables = []
    for name, cols in (("runs.csv", RUNS_COLUMNS), ("curves.csv", CURVES_COLUMNS)):
        f = archive / name
        try:
            df = pd.read_csv(f)
        except FileNotFoundError as exc:
            raise ValueError(f"--archive {archive}: no {name} there (the archive holds a previous "
                             "plot's runs.csv and curves.csv)") from exc
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
            raise ValueError(f"--archive {archive}: {name} is not a readable CSV ({exc})") from exc
        missing = [c for c in cols if c not in df.columns]
        if missing:
            raise ValueError(f"--archive {archive}: {name} lacks the columns {missing}; expected "
                             f"those `mapreplay plot` writes: {cols}")
        tables.append(df[cols])
    runs, curves = tables
    have = set(zip(live["env"], live["setting"], strict=True))
    keep = [(e, s) not in have for e, s in zip(runs["env"], runs["setting"], strict=True)]
    runs = runs[keep].copy()
    runs["complete"] = runs["complete"].astype(str).str.lower() == "true"
    runs["path"] = ARCHIVE_PREFIX + runs["path"].astype(str)
    kept = set(zip(runs["env"], runs["setting"], strict=True))
    curves = curves[[(e, s) in kept for e, s in zip(curves["env"], curves["setting"], strict=True)]]
    return runs.reset_index(drop=True), curves.reset_index(drop=True)


# ---------------------------------------------------------------------------------------------
# figures


def _colors(labels: list[str]) -> dict[str, Any]:
    import matplotlib

    cmap = matplotlib.colormaps["viridis"]
    others = [lab for lab in labels if lab != BASELINE]
    out: dict[str, Any] = {BASELINE: "black"}
    for i, lab in enumerate(others):
        out[lab] = cmap(0.85 * i / max(1, len(others) - 1))
    return out


def _curve_figure(curves: pd.DataFrame, groups: set[str], title: str) -> Any:
    import matplotlib.pyplot as plt

    sel = curves[curves["group"].isin(groups)]
    # an environment with no trial of this figure's kind is left out (its baseline alone says
    # nothing here), unless the figure would be empty without it
    trials = sel[sel["group"] != BASELINE]
    envs = sorted((trials if len(trials) else sel)["env"].unique(), key=_env_key)
    fig, axes = plt.subplots(len(envs), 2, figsize=(11, 3.2 * len(envs)), squeeze=False)
    letters = iter("ABCDEFGHIJKLMNOPQRSTUVWXYZ")
    for row, env in zip(axes, envs, strict=True):
        e = sel[sel["env"] == env]
        group_of = dict(zip(e["setting"], e["group"], strict=True))
        labels = list(dict.fromkeys(e["setting"]))
        colors = _colors([lab for lab in labels if group_of[lab] in SWEEP_GROUPS])
        for i, lab in enumerate(lab for lab in labels if group_of[lab] not in SWEEP_GROUPS):
            colors[lab] = COMPARISON_COLORS[i % len(COMPARISON_COLORS)]
        ax_r: Axes = row[0]
        ax_m: Axes = row[1]
        for lab in labels:
            c = e[e["setting"] == lab].sort_values("timestep")
            t = c["timestep"].to_numpy(dtype=float)
            for ax, col in ((ax_r, "return"), (ax_m, "memory")):
                mu = c[f"{col}_mean"].to_numpy(dtype=float)
                sd = c[f"{col}_std"].to_numpy(dtype=float)
                style = "--" if lab == BASELINE else "-" if group_of[lab] in SWEEP_GROUPS else ":"
                ax.plot(t, mu, style, color=colors[lab], label=lab, lw=1.4)
                ax.fill_between(t, mu - sd, mu + sd, color=colors[lab], alpha=0.18, lw=0)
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


def _tradeoff_figure(summary: pd.DataFrame) -> Any:
    """Figure 4: mean return against final memory, in nodes/rows (top row, the paper's measure)
    and in bytes (bottom row: what the memories really hold, in the layout they were logged
    with), one column per environment."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    envs = sorted(summary["env"].unique(), key=_env_key)
    fig, axes = plt.subplots(2, len(envs), figsize=(4.6 * len(envs), 7.4), squeeze=False)
    # each group its marker, name and colour, the same in every panel
    markers = {"a_T": ("o", "a_T trials", "C0"), "h_T": ("^", "h_T trials", "C1"),
               "gwr": ("s", "GWR-R other", "C5"), "fifo": ("x", "FIFO (smaller)", "C2"),
               "reservoir": ("+", "reservoir", "C4"), "authors": ("D", "authors' code", "C3"),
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
                labels = [_point_label(v) if group != BASELINE else "" for v in g["setting"]]
                pending.setdefault(ax, []).extend(zip(
                    (g[column] / scale).tolist(), g["mean_return_mean"].tolist(), labels, strict=True))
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
        _label_points(ax, [p[0] for p in points], [p[1] for p in points], [p[2] for p in points])
    return fig


def _point_label(setting: Any) -> str:
    """A setting's label beside its point: ``a_T=0.96``; the authors'-code variant as
    ``a_T=0.96 (authors')`` (its full label ran across its neighbours' on InvertedPendulum)."""
    return str(setting).replace(", h_T = 1, authors' code", " (authors')").replace(" = ", "=")


def _label_points(ax: Any, xs: Sequence[float], ys: Sequence[float], labels: Sequence[str]) -> None:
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
            if inside and not any(_overlap(b, t) for t in taken):
                break
            ann.remove()
        else:  # no free place: the first one, where a reader looks first
            ann, b = place(x, y, text, *LABEL_OFFSETS[0])
        taken.append(b)


def _overlap(a: Box, b: Box) -> bool:
    """Whether two boxes (x0, y0, x1, y1) share area."""
    return a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]


def _save(fig: Any, out: Path, stem: str) -> list[str]:
    import matplotlib.pyplot as plt

    names = []
    for ext in FIG_FORMATS:
        name = f"{stem}.{ext}"
        fig.savefig(out / name, dpi=150 if ext == "png" else None)
        names.append(name)
    plt.close(fig)
    return names


# ---------------------------------------------------------------------------------------------
# entry point


def _warn(msg: str) -> None:
    print(f"mapreplay plot: warning: {msg}", file=sys.stderr, flush=True)


def make_report(results_dir: str | Path, out: str | Path | None = None,
                warn: Callable[[str], None] = _warn, archive: str | Path | None = None) -> list[Path]:
    """Read every run folder under ``results_dir``; write the figures, CSVs and ``report.md`` to
    ``out`` (default ``results_dir/plots``). Returns the files written. A run folder that cannot
    be read (a damaged ``config.json``, a truncated ``metrics.csv``) is left out, with a
    ``warn`` line naming it and the file (and a line in ``report.md``); one whose ``state.json``
    says finished but whose metrics stop early is counted as unfinished, with a warning too.
    ``archive``: a folder of a previous plot's tables, whose runs join these (:func:`archived_tables`)."""
    import matplotlib

    matplotlib.use("Agg")
    root = Path(results_dir).resolve()
    out_dir = Path(out).resolve() if out is not None else root / "plots"
    # run folders inside the output folder are left out, when that folder lies within the results
    # (RESULTS_DIR/plots holds none, but a copy there must not count twice); an output folder
    # above the results (plot docs/results/runs --out docs/results) leaves out nothing
    inside = root in out_dir.parents
    dirs = [d for d in find_run_dirs(root) if not (inside and out_dir in (d, *d.parents))]
    if not dirs:
        raise FileNotFoundError(f"no run folders (config.json + metrics.csv) under {root}")
    runs, skipped = [], []
    for d in dirs:
        try:
            run = load_run(d)
        except RunFolderError as exc:
            warn(f"left out {d}: {exc}")
            skipped.append(f"`{d.relative_to(root) if d != root else '.'}` ({exc})")
            continue
        if not run.complete and is_complete(run.path, run.max_timesteps):
            stops = f"stops at step {run.last_timestep:g}" if run.rows else "has no rows"
            warn(f"{d}: state.json says finished, but metrics.csv {stops} of {run.max_timesteps}; "
                 "counted as unfinished")
        runs.append(run)
    if not runs:
        raise FileNotFoundError(f"no readable run folders under {root} ({len(skipped)} left out)")
    table = runs_table(runs, root)
    curves = curves_table(runs, table, root)
    n_archived = 0
    if archive is not None:  # read before anything is written: a bad archive changes nothing
        archived, old_curves = archived_tables(archive, table)
        n_archived = len(archived)
        if n_archived:
            table = _sorted(pd.concat([table, archived], ignore_index=True), extra=["seed"])
            curves = _sorted(pd.concat([curves, old_curves], ignore_index=True), extra=["timestep"])
    summary = summary_table(table)
    out_dir.mkdir(parents=True, exist_ok=True)
    table.to_csv(out_dir / "runs.csv", index=False)
    summary.to_csv(out_dir / "summary.csv", index=False)
    curves.to_csv(out_dir / "curves.csv", index=False)
    written = ["runs.csv", "summary.csv", "curves.csv"]

    figures: list[str] = []
    groups = set(curves["group"])
    if groups & {"a_T", "gwr", "fifo", "reservoir", "authors"} or groups == {BASELINE}:
        fig = _curve_figure(curves, {BASELINE, "a_T", "gwr", "fifo", "reservoir", "authors"},
                            "Activation threshold trials (h_T = 1) and baseline")  # fmt: skip
        figures += _save(fig, out_dir, "fig2_activation")
    if "h_T" in groups:
        fig = _curve_figure(curves, {BASELINE, "h_T"}, "Habituation threshold trials (a_T = 1)")
        figures += _save(fig, out_dir, "fig3_habituation")
    figures += _save(_tradeoff_figure(summary), out_dir, "fig4_tradeoff")
    from mapreplay import plots_diversity, plots_forgetting  # drawn when runs logged their columns

    task_figures, task_files, forgetting_md = plots_forgetting.write(runs, table, root, out_dir)
    diversity_figures, diversity_files = plots_diversity.write(runs, table, root, out_dir)
    figures += task_figures + diversity_figures
    written += task_files + diversity_files + figures

    text = report_markdown(summary, table, root, figures, skipped,
                           archive=(Path(archive), n_archived) if archive is not None else None)
    (out_dir / "report.md").write_text(text + ("\n" + forgetting_md if forgetting_md else ""))
    written.append("report.md")
    return [out_dir / w for w in written]


def main(argv: Sequence[str] | None = None) -> int:
    """``mapreplay plot``'s command line (:class:`mapreplay.cli.experiments.Plot`): its exit status."""
    from mapreplay.cli import run_command

    return run_command("plot", sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    raise SystemExit(main())
