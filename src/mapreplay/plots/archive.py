"""``mapreplay plot --archive DIR``: a previous plot's ``runs.csv`` and ``curves.csv`` read back,
every row checked before any is used (the columns, each cell's type, complete rows, one row per
run and per time step): a damaged archive is refused in one line naming the file, the line and
the rule, and nothing is written. Before these checks a row cut off mid-line became a run of
NaNs, a duplicated row an extra seed, and a string in ``seed`` a traceback after the tables
were written."""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

# the columns of runs.csv and curves.csv (which --archive reads back)
RUNS_COLUMNS = ["env", "setting", "group", "value", "seed", "complete", "evaluations",
                "final_timestep", "final_nodes", "final_bytes", "mean_return", "final_return",
                "runtime_s", "path"]  # fmt: skip
CURVES_COLUMNS = ["env", "setting", "group", "value", "timestep", "n", "return_mean", "return_std",
                  "memory_mean", "memory_std"]  # fmt: skip
ARCHIVE_PREFIX = "archive:"  # the path column of a run that comes from the archive's tables


class PlotInputError(ValueError):
    """Something ``plot`` was given that it cannot use (a damaged archive, an --out that is a
    file): one line, exit code 2, and nothing written."""


def _text(value: str) -> str:
    if not value.strip():
        raise ValueError("is empty; expected text")
    return value


def _number(value: str) -> float:
    """A number, or NaN for an empty cell (what pandas writes for NaN)."""
    if value == "":
        return math.nan
    try:
        return float(value)
    except ValueError:
        raise ValueError("is not a number") from None


def _step(value: str) -> float:
    x = _number(value)
    if not (math.isfinite(x) and x >= 0):
        raise ValueError("is not a time step (a number >= 0)")
    return x


def _count(low: int) -> Callable[[str], int]:
    def parse(value: str) -> int:
        try:
            x = float(value)
        except ValueError:
            x = math.nan
        if not (math.isfinite(x) and x == int(x) and x >= low):
            raise ValueError(f"is not an integer >= {low}")
        return int(x)

    return parse


def _flag(value: str) -> bool:
    if value.lower() not in ("true", "false"):
        raise ValueError("is not True or False")
    return value.lower() == "true"


TEXT = ("env", "setting", "group", "path")
KINDS: dict[str, Callable[[str], Any]] = {
    **dict.fromkeys(TEXT, _text), "seed": _count(0), "evaluations": _count(0), "n": _count(1),
    "complete": _flag, "timestep": _step,
}  # fmt: skip
KEYS = {"runs.csv": ("env", "setting", "seed"), "curves.csv": ("env", "setting", "timestep")}


def read_table(archive: Path, name: str, columns: list[str]) -> pd.DataFrame:
    """``archive/name``, every row checked: exactly ``columns`` (in any order), every row whole
    and of the types plot writes, one row per :data:`KEYS`; :class:`PlotInputError` otherwise."""
    f = archive / name

    def refuse(what: str) -> PlotInputError:
        return PlotInputError(f"--archive {archive}: {name} {what}")

    try:
        with open(f, newline="", encoding="utf-8") as fh:
            text = fh.read()
    except FileNotFoundError:
        raise PlotInputError(f"--archive {archive}: no {name} there (the archive holds a previous plot's "
                             "runs.csv and curves.csv)") from None  # fmt: skip
    except IsADirectoryError:
        raise refuse(
            "is a folder; expected the runs.csv and curves.csv files a previous plot wrote"
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise refuse(f"is not a readable CSV ({type(exc).__name__}: {exc})") from None
    if text and not text.endswith("\n"):
        last = text.count("\n") + 1
        raise refuse(f"line {last}: ends in the middle of a row (a truncated file?)")
    rows = list(csv.reader(text.splitlines()))
    header = rows[0] if rows else []
    missing = [c for c in columns if c not in header]
    if missing:
        raise refuse(f"lacks the columns {missing}; expected those `mapreplay plot` writes: {columns}")
    extra = [c for c in header if c not in columns]
    if extra or len(header) != len(set(header)):
        got = extra or sorted({c for c in header if header.count(c) > 1})
        raise refuse(f"has the columns {got} (unknown or repeated); expected those `mapreplay plot` "
                     f"writes, once each: {columns}")  # fmt: skip
    out: dict[str, list[Any]] = {c: [] for c in columns}
    seen: dict[tuple[Any, ...], int] = {}
    for line, values in enumerate(rows[1:], start=2):
        if not values:
            continue
        if len(values) != len(header):
            raise refuse(f"line {line}: has {len(values)} values for the {len(header)} columns of the header")
        row = {}
        for col, value in zip(header, values, strict=True):
            try:
                row[col] = KINDS.get(col, _number)(value)
            except ValueError as exc:
                raise refuse(f"line {line}: {col} = {value!r} {exc}") from None
        key = tuple(row[k] for k in KEYS[name])
        if key in seen:
            shown = ", ".join(f"{k} {v!r}" for k, v in zip(KEYS[name], key, strict=True))
            raise refuse(f"line {line}: repeats line {seen[key]} ({shown}); each must appear once")
        seen[key] = line
        for col in columns:
            out[col].append(row[col])
    df = pd.DataFrame(out, columns=columns)
    types = {c: str for c in TEXT} | {"seed": int, "evaluations": int, "n": int, "complete": bool}
    return df.astype({c: t for c, t in types.items() if c in columns} | {
        c: float for c in columns if c not in types})  # fmt: skip


def archived_tables(archive: str | Path, live: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The rows of a previous plot's ``runs.csv`` and ``curves.csv`` (in ``archive``) for every
    environment and setting that no run of ``live`` (a runs table) has: runs whose folders are
    gone but whose figures were kept. Their ``path`` gains the prefix ``archive:``. Every row is
    checked first (:func:`read_table`): :class:`PlotInputError`, naming the file, the line and
    the rule, for anything plot would not have written."""
    archive = Path(archive)
    if not archive.exists():
        raise PlotInputError(f"--archive {archive}: no such folder")
    if not archive.is_dir():
        raise PlotInputError(f"--archive {archive} is a file; name the folder holding a previous plot's "
                             "runs.csv and curves.csv")  # fmt: skip
    runs = read_table(archive, "runs.csv", RUNS_COLUMNS)
    curves = read_table(archive, "curves.csv", CURVES_COLUMNS)
    have = set(zip(live["env"], live["setting"], strict=True))
    keep = [(e, s) not in have for e, s in zip(runs["env"], runs["setting"], strict=True)]
    runs = runs[keep].copy()
    runs["path"] = ARCHIVE_PREFIX + runs["path"].astype(str)
    kept = set(zip(runs["env"], runs["setting"], strict=True))
    curves = curves[[(e, s) in kept for e, s in zip(curves["env"], curves["setting"], strict=True)]]
    return runs.reset_index(drop=True), curves.reset_index(drop=True)


# ---------------------------------------------------------------------------------------------
# writing: text cells a spreadsheet would run as a formula (OWASP's CSV injection)

FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def spreadsheet_safe(df: pd.DataFrame) -> pd.DataFrame:
    """``df`` with every text cell that begins with ``=``, ``+``, ``-``, ``@`` (or a tab or a
    carriage return) given a leading ``'``, as OWASP advises against CSV injection: a
    spreadsheet shows it as text instead of running it (``=HYPERLINK(...)``). Numbers are left
    alone."""
    out = df.copy()
    for col in out.columns:
        if out[col].dtype == object or pd.api.types.is_string_dtype(out[col]):
            if out[col].dtype == object:  # str and other objects (NaN) mixed
                risky = np.array(
                    [isinstance(v, str) and v.startswith(FORMULA_STARTS) for v in out[col].tolist()],
                    bool,
                )
            else:
                risky = out[col].str.startswith(FORMULA_STARTS, na=False).to_numpy(dtype=bool)
            if risky.any():
                cells = out[col].astype(object).to_numpy().copy()
                cells[risky] = ["'" + v for v in cells[risky]]
                out[col] = cells
    return out
