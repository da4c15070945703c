"""``metrics.csv`` read for ``plot`` and ``inspect``: as typed columns (:class:`Metrics`), in one
pass of numpy's C reader, keeping only the columns asked for, and with every check of
:func:`~mapreplay.training.rundir.read_metrics` (whose list of one dict a row cost 50x the file:
a 600k-row file took 1.6 GB and two minutes to plot). The bytes a run held for one of its
memory files (:func:`held_memory_bytes`)."""

from __future__ import annotations

import math
import os
import re
import warnings
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np

from mapreplay.training.rundir import (
    CONFIG_FILE,
    MEMORY_FILE,
    METRIC_COLUMNS,
    METRICS_FILE,
    RunFolderError,
    read_metrics,
)

CHUNK_CHARS = 1 << 21  # metrics.csv is parsed 2 MB of text at a time (every column; only some kept)


class Metrics(Sequence[dict[str, float]]):
    """The rows of a ``metrics.csv`` as one float64 array per column (:attr:`columns`, in the
    file's order; those asked for). Also a sequence of rows (``metrics[-1]["memory_size"]``),
    each a dict made when it is asked for."""

    def __init__(self, columns: dict[str, np.ndarray], length: int | None = None):
        self.columns = columns
        self._len = length if length is not None else len(next(iter(columns.values()), ()))

    @classmethod
    def from_rows(cls, rows: Sequence[dict[str, float]], keep: Iterable[str] | None = None) -> Metrics:
        names = list(rows[0]) if rows else []
        wanted = set(keep) if keep is not None else None
        return cls(
            {c: np.array([r[c] for r in rows], np.float64) for c in names if wanted is None or c in wanted},
            len(rows),
        )

    def __len__(self) -> int:
        return self._len

    def __getitem__(self, i: int) -> dict[str, float]:  # type: ignore[override]
        if not -self._len <= i < self._len:
            raise IndexError(f"row {i} of {self._len}")
        return {c: float(a[i]) for c, a in self.columns.items()}

    def __iter__(self) -> Iterator[dict[str, float]]:
        return (self[i] for i in range(self._len))

    def has(self, column: str) -> bool:
        """Whether the column is there and holds a finite value in some row."""
        a = self.columns.get(column)
        return a is not None and bool(np.isfinite(a).any())


def read_metrics_table(run_dir: str | os.PathLike[str], keep: Iterable[str] | None = None) -> Metrics:
    """A run's ``metrics.csv`` as :class:`Metrics`, its columns of ``keep`` only (all: None;
    those the file lacks are left out); :class:`RunFolderError` exactly where
    :func:`~mapreplay.training.rundir.read_metrics` raises it, with its message (a damaged file is
    read again by it, for the line and the value)."""
    path = Path(run_dir) / METRICS_FILE
    try:
        with open(path, "rb") as fh:
            head = fh.readline().decode("utf-8")
            fh.seek(0, os.SEEK_END)
            size = fh.tell()
            fh.seek(max(size - 1, 0))
            whole = size == 0 or fh.read(1) == b"\n"
    except (OSError, UnicodeDecodeError):
        read_metrics(run_dir)  # its message
        raise
    header = head.strip("\r\n").split(",")
    if not whole or not head.endswith("\n") or any(c not in header for c in METRIC_COLUMNS) or '"' in head:
        return Metrics.from_rows(read_metrics(run_dir), keep)
    wanted = [i for i, c in enumerate(header) if keep is None or c in set(keep)]
    rows = _whole_rows(path, len(header))
    if rows is None:
        return Metrics.from_rows(read_metrics(run_dir), keep)  # its line and count of values
    data, at = np.empty((len(wanted), rows)), 0
    try:
        with open(path, encoding="utf-8") as fh, warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": blank lines
            fh.readline()
            while lines := fh.readlines(CHUNK_CHARS):  # every column parsed, a chunk at a time
                block = np.loadtxt(lines, delimiter=",", ndmin=2, dtype=np.float64, comments=None)
                if block.size:
                    data[:, at : at + len(block)] = block[:, wanted].T  # only the columns kept
                    at += len(block)
    except (ValueError, UnicodeDecodeError):
        return Metrics.from_rows(read_metrics(run_dir), keep)  # its line and value (or a row loadtxt refused)
    if at != rows:  # a line counted as a row that loadtxt did not read: read_metrics decides
        return Metrics.from_rows(read_metrics(run_dir), keep)
    return Metrics({header[i]: data[k] for k, i in enumerate(wanted)}, rows)


def _whole_rows(path: Path, columns: int) -> int | None:
    """The rows after the header (blank lines aside) when every one has ``columns`` values,
    else None; one pass over the bytes, before anything is parsed."""
    commas, rows = columns - 1, 0
    with open(path, "rb") as fh:
        fh.readline()
        for line in fh:
            if line.count(b",") == commas:
                rows += 1
            elif line.strip():
                return None
    return rows


def held_memory_bytes(memory: str | os.PathLike[str]) -> tuple[int, int] | None:
    """The bytes a run logged for one of its memory files, and the step it logged them at:
    ``memory.npz`` (the final memory) gets the last row of the folder's ``metrics.csv``, a
    checkpoint's (``checkpoint-NNNNNNNNN/memory.npz``) the last row at or before its step. None
    for a file that is not a run folder's, or whose folder's metrics cannot be read."""
    memory = Path(memory)
    step: float = math.inf
    run_dir = memory.parent
    if memory.name == MEMORY_FILE and re.fullmatch(r"checkpoint-\d{9}", run_dir.name):
        step, run_dir = int(run_dir.name.split("-")[1]), run_dir.parent
    elif memory.name != MEMORY_FILE or not (run_dir / CONFIG_FILE).is_file():
        return None
    try:
        table = read_metrics_table(run_dir, ("timestep", "memory_bytes"))
    except RunFolderError:
        return None
    t, b = table.columns["timestep"], table.columns["memory_bytes"]
    at = np.flatnonzero(t <= step)
    if not len(at) or not (math.isfinite(b[at[-1]]) and math.isfinite(t[at[-1]])):
        return None
    return int(b[at[-1]]), int(t[at[-1]])
