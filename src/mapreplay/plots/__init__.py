"""Figures, tables and the report of finished runs (``mapreplay plot``), the forgetting and
diversity figures, curves, and ``mapreplay show`` (a memory drawn).

``make_report`` and the tables are here under the names the module ``mapreplay.plots`` had
before the package (:mod:`~mapreplay.plots.make`, :mod:`~mapreplay.plots.tables`)."""

from mapreplay.plots.make import make_report
from mapreplay.plots.tables import (
    ARCHIVE_PREFIX,
    CURVES_COLUMNS,
    LAST_STEPS,
    RUNS_COLUMNS,
    archived_tables,
    curves_table,
    last_steps_mean,
    runs_table,
    summary_table,
)

__all__ = ["ARCHIVE_PREFIX", "CURVES_COLUMNS", "LAST_STEPS", "RUNS_COLUMNS", "archived_tables",
           "curves_table", "last_steps_mean", "make_report", "runs_table", "summary_table"]  # fmt: skip
