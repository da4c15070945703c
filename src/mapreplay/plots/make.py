"""The paper's figures and tables from run folders: ``mapreplay plot RESULTS_DIR [--out DIR]``
(its command line is :class:`mapreplay.cli.experiments.Plot`).

Walks ``RESULTS_DIR`` for run folders (any depth: a sweep's results or single ``mapreplay train``
runs), groups them by environment and setting (:func:`mapreplay.experiments.results.setting_of`) and writes:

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
  task columns (:mod:`mapreplay.plots.forgetting`), ``fig_batch_diversity`` from the
  ``batch_diversity`` column (:mod:`mapreplay.plots.diversity`).

Standard deviations are over seeds, population form (``ddof=0``, as ``numpy.std``). "The last
20k steps" of the docs' tables is :func:`last_steps_mean`'s.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from mapreplay.experiments.results import BASELINE, RunFolderError, find_run_dirs, is_complete, load_run
from mapreplay.plots import budget as plots_budget
from mapreplay.plots import diversity as plots_diversity
from mapreplay.plots import forgetting as plots_forgetting
from mapreplay.plots.archive import PlotInputError
from mapreplay.plots.figures import curve_figure, tradeoff_figure
from mapreplay.plots.report import report_markdown
from mapreplay.plots.style import save_figure, sorted_table, write_csv
from mapreplay.plots.tables import archived_tables, curves_table, runs_table, summary_table
from mapreplay.training.rundir import DIVERSITY_COLUMN, TASK_COLUMNS, write_atomic

# the columns of metrics.csv that the tables and figures read (the rest is not kept)
PLOTTED = ("timestep", "eval_return_mean", "memory_size", "memory_bytes", "wall_s", DIVERSITY_COLUMN,
           *TASK_COLUMNS)  # fmt: skip


def warn(msg: str) -> None:
    print(f"mapreplay plot: warning: {msg}", file=sys.stderr, flush=True)


def make_report(
    results_dir: str | Path,
    out: str | Path | None = None,
    warn: Callable[[str], None] = warn,
    archive: str | Path | None = None,
) -> list[Path]:
    """Read every run folder under ``results_dir``; write the figures, CSVs and ``report.md`` to
    ``out`` (default ``results_dir/plots``). Returns the files written. A run folder that cannot
    be read (a damaged ``config.json``, a truncated ``metrics.csv``) is left out, with a
    ``warn`` line naming it and the file (and a line in ``report.md``); one whose ``state.json``
    says finished but whose metrics stop early is counted as unfinished, with a warning too.
    ``archive``: a folder of a previous plot's tables, whose runs join these (:func:`archived_tables`).
    Everything is read and checked before anything is written, and each file is written
    atomically: :class:`~mapreplay.plots.archive.PlotInputError` (one line) for a damaged archive
    or an ``out`` that is not a folder, and then nothing is written."""
    import matplotlib

    matplotlib.use("Agg")
    root = Path(results_dir).expanduser().resolve()
    out_dir = Path(out).expanduser().resolve() if out is not None else root / "plots"
    above = next((p for p in (out_dir, *out_dir.parents) if p.exists()), None)
    if above is not None and not above.is_dir():
        where = "is a file" if above == out_dir else f"lies under {above}, which is a file"
        raise PlotInputError(f"--out {out_dir} {where}; name a folder for the figures and tables")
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
            run = load_run(d, keep=PLOTTED)
        except RunFolderError as exc:
            warn(f"left out {d}: {exc}")
            skipped.append(f"`{d.relative_to(root) if d != root else '.'}` ({exc})")
            continue
        if not run.complete and is_complete(run.path, run.max_timesteps):
            stops = f"stops at step {run.last_timestep:g}" if run.rows else "has no rows"
            warn(
                f"{d}: state.json says finished, but metrics.csv {stops} of {run.max_timesteps}; "
                "counted as unfinished"
            )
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
            table = sorted_table(pd.concat([table, archived], ignore_index=True), extra=["seed"])
            curves = sorted_table(pd.concat([curves, old_curves], ignore_index=True), extra=["timestep"])
    summary = summary_table(table)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PlotInputError(f"--out {out_dir}: cannot make the folder ({exc.strerror or exc})") from None
    for name, df in (("runs.csv", table), ("summary.csv", summary), ("curves.csv", curves)):
        write_csv(df, out_dir / name)
    written = ["runs.csv", "summary.csv", "curves.csv"]

    figures: list[str] = []
    groups = set(curves["group"].unique())
    if groups & {"a_T", "gwr", "fifo", "reservoir", "coverage", "authors"} or groups == {BASELINE}:
        fig = curve_figure(curves, {BASELINE, "a_T", "gwr", "fifo", "reservoir", "coverage", "authors"},
                            "Activation threshold trials (h_T = 1) and baseline")  # fmt: skip
        figures += save_figure(fig, out_dir, "fig2_activation")
    if "h_T" in groups:
        fig = curve_figure(curves, {BASELINE, "h_T"}, "Habituation threshold trials (a_T = 1)")
        figures += save_figure(fig, out_dir, "fig3_habituation")
    figures += save_figure(tradeoff_figure(summary), out_dir, "fig4_tradeoff")
    # drawn when runs logged their columns
    task_figures, task_files, forgetting_md = plots_forgetting.write(runs, table, root, out_dir)
    budget_figures, budget_files, budget_md = plots_budget.write(runs, table, root, out_dir)
    task_figures, task_files = task_figures + budget_figures, task_files + budget_files
    forgetting_md = "\n".join(x for x in (forgetting_md, budget_md) if x)
    diversity_figures, diversity_files = plots_diversity.write(runs, table, root, out_dir)
    figures += task_figures + diversity_figures
    written += task_files + diversity_files + figures

    text = report_markdown(
        summary,
        table,
        root,
        figures,
        skipped,
        archive=(Path(archive), n_archived) if archive is not None else None,
    )
    write_atomic(out_dir / "report.md", text + ("\n" + forgetting_md if forgetting_md else ""))
    written.append("report.md")
    return [out_dir / w for w in written]
