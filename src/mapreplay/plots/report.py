"""The tables of ``mapreplay plot``'s ``report.md``: Tables 2-4 (mean total runtime per setting and
its ratio to the baseline) and a table per environment (final memory in nodes and bytes, % of
the baseline, mean and final return, runtime ratio), and the number formats they share."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from mapreplay.experiments.results import BASELINE


def fmt_duration(seconds: float) -> str:
    """As the paper's tables: ``54min``, ``4h 2min``; seconds for runs under a minute."""
    if not math.isfinite(seconds):
        return "–"
    if seconds < 60:
        return f"{seconds:.1f}s"
    minutes = int(round(seconds / 60))
    h, m = divmod(minutes, 60)
    return f"{h}h {m}min" if h else f"{m}min"


def fmt_bytes(n: float) -> str:
    if not math.isfinite(n):
        return "–"
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= size:
            return f"{n / size:.2f} {unit}"
    return f"{n:.0f} B"


def fmt_pm(mean: float, std: float, digits: int = 1) -> str:
    if not math.isfinite(mean):
        return "–"
    if not math.isfinite(std):  # one seed: no spread to show
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def fmt_num(x: float, digits: int = 1, suffix: str = "") -> str:
    return f"{x:.{digits}f}{suffix}" if math.isfinite(x) else "–"


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _shown(path: Path) -> Path:
    """A folder as the report names it: relative to the working directory when inside it (a
    committed report does not carry the machine's absolute paths)."""
    try:
        return path.relative_to(Path.cwd())
    except ValueError:
        return path


def report_markdown(
    summary: pd.DataFrame,
    runs: pd.DataFrame,
    root: Path,
    figures: list[str],
    skipped: Sequence[str] = (),
    archive: tuple[Path, int] | None = None,
) -> str:
    n_inc = int((~runs["complete"].astype(bool)).sum()) if len(runs) else 0
    n_env = summary["env"].nunique() if len(summary) else 0
    parts = [
        "# Results",
        "",
        f"From `{_shown(root)}`: {_count(len(runs), 'run')}, {_count(n_env, 'environment')}, "
        f"{_count(len(summary), 'setting')}"
        + (
            f"; **{n_inc} unfinished run{'s' if n_inc > 1 else ''}**, counted with what they logged so far."
            if n_inc
            else "."
        ),
        "Mean and ± are over seeds (population std). Memory is nodes for GWR-R and stored rows for "
        "a FIFO, at the last evaluation; mean return is over all evaluations of a run.",
        "",
    ]
    if archive is not None:
        where, n = archive
        parts += [f"Of these, {_count(n, 'run')} come from the tables in `{where}` (`--archive`: "
                  "runs whose folders are not kept; their `path` starts with `archive:`), for the "
                  "environments and settings no run folder has.", ""]  # fmt: skip
    if skipped:
        parts += [f"**Left out, unreadable ({len(skipped)}):** " + "; ".join(skipped), ""]
    parts += [f"![{f}]({f})" for f in figures if f.endswith(".png")]
    parts.append("")
    table_no = 2
    for env, s in summary.groupby("env", sort=False):
        parts += [f"## {env}", ""]
        # Tables 2-4: the a_T block (with the baseline), then the h_T block, then the rest
        rows = []
        blocks = [("a_T", {BASELINE, "a_T"}), ("h_T", {"h_T"}),
                  ("other", {"gwr", "fifo", "reservoir", "coverage", "authors"})]  # fmt: skip
        for block, groups in blocks:
            first = True
            for _, r in s[s["group"].isin(groups)].iterrows():
                rows.append(
                    [
                        block if first else "",
                        str(r["setting"]),
                        fmt_duration(r["runtime_s_mean"]),
                        fmt_num(r["runtime_ratio"], 2, "×"),
                    ]
                )
                first = False
        parts += [
            f"Table {table_no}: mean total runtime, {env}.",
            "",
            md_table(["", "Run", "Mean total runtime", "× baseline"], rows),
            "",
        ]
        table_no += 1
        rows = [
            [
                str(r["setting"]),
                f"{r['seeds']}" + ("" if r["complete"] == r["seeds"] else f" ({r['complete']} done)"),
                fmt_num(r["final_nodes_mean"], 0),
                fmt_bytes(r["final_bytes_mean"]),
                fmt_num(r["memory_pct_of_baseline"], 1, " %"),
                fmt_num(r["bytes_pct_of_baseline"], 1, " %"),
                fmt_pm(r["mean_return_mean"], r["mean_return_std"]),
                fmt_pm(r["final_return_mean"], r["final_return_std"]),
                fmt_num(r["runtime_ratio"], 2, "×"),
            ]
            for _, r in s.iterrows()
        ]
        header = [
            "Setting", "Seeds", "Final memory", "Bytes", "Memory % of baseline",
            "Bytes % of baseline", "Mean return", "Final return", "Runtime × baseline",
        ]  # fmt: skip
        parts += [f"Final memory and return, {env}.", "", md_table(header, rows), ""]
    parts += [
        "Files: `runs.csv` (one row per run), `summary.csv` (per environment and setting), "
        "`curves.csv` (per time step).",
        "",
    ]
    return "\n".join(parts)
