"""``mapreplay train --tensorboard``: every ``metrics.csv`` column as a TensorBoard scalar, written
to event files in the run folder as each row is (``tensorboard --logdir runs``), as SB3's and
cleanrl's runs log theirs. Needs the ``tensorboard`` package (``pip install
'mapreplay[tensorboard]'``); ``torch.utils.tensorboard`` writes the files."""

from __future__ import annotations

import contextlib
import importlib.util
import os
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

INSTALL = "pip install 'mapreplay[tensorboard]'"


def require_tensorboard() -> None:
    """``ValueError`` (one line, saying what to install) unless ``tensorboard`` is installed and
    torch's ``SummaryWriter`` imports with it (a tensorboard too old for torch does not): checked
    before anything is written."""
    if importlib.util.find_spec("tensorboard") is None:
        raise ValueError(f"tensorboard (--tensorboard) needs the tensorboard package: {INSTALL}")
    try:
        from torch.utils.tensorboard import SummaryWriter  # noqa: F401
    except ImportError as exc:
        why = " ".join(str(exc).split())
        raise ValueError(f"tensorboard (--tensorboard) is installed but torch cannot use it ({why}): "
                         f"pip install -U tensorboard, or {INSTALL}") from None  # fmt: skip


class TensorBoardLog:
    """One scalar per column of each ``metrics.csv`` row: the tag is the column's name, the step
    its ``timestep``, the value as TensorBoard keeps scalars (float32); flushed at once.

    ``after``: the rows a resumed run continues after (its checkpoint's; none when it starts
    again). The new event file then begins by purging every step past them, which the session
    before may have logged, so that each step is there once and the resumed run appends.
    """

    def __init__(
        self,
        run_dir: str | os.PathLike[str],
        columns: Sequence[str],
        after: Sequence[Mapping[str, Any]] | None = None,
    ):
        require_tensorboard()
        from torch.utils.tensorboard import SummaryWriter

        self.columns = [c for c in columns if c != "timestep"]
        purge = None if after is None else (int(after[-1]["timestep"]) + 1 if after else 0)
        self.writer = SummaryWriter(log_dir=os.fspath(run_dir), purge_step=purge)

    def write(self, row: Mapping[str, Any]) -> None:
        step = int(row["timestep"])
        for column in self.columns:
            self.writer.add_scalar(column, float(row[column]), step)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()


class _Off:
    def write(self, row: Mapping[str, Any]) -> None:
        pass


@contextlib.contextmanager
def tensorboard_log(
    enabled: bool,
    run_dir: str | os.PathLike[str],
    columns: Sequence[str],
    after: Sequence[Mapping[str, Any]] | None,
) -> Iterator[TensorBoardLog | _Off]:
    """A :class:`TensorBoardLog` while the block runs; when not ``enabled``, one that writes
    nothing."""
    if not enabled:
        yield _Off()
        return
    log = TensorBoardLog(run_dir, columns, after)
    try:
        yield log
    finally:
        log.close()
