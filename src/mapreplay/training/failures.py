"""A run that stops on an error it cannot go past: a transition its memory refuses (a NaN
observation), a checkpoint it cannot write (a full disk, a read-only folder). The run folder's
``state.json`` is marked ``failed`` (where it can still be written), naming the last checkpoint,
and :class:`RunFailed` says in one line the run folder, the step, what went wrong and that the
run can be resumed from that checkpoint."""

from __future__ import annotations

import contextlib
import errno
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from mapreplay.training import rundir

TrainingRun = Any  # mapreplay.training.loop's run, passed in: this module sits below the loop

# what torch.save's writer raises when a write fails (its RuntimeError carries no errno): a full
# disk reads "unexpected pos 1979456 vs 1979408", or "file write failed"
TORCH_WRITE_FAILED = ("unexpected pos", "file write failed", "No space left")


class RunFailed(ValueError):
    """A run stopped by an error it cannot go past; the message (one line) says what to do."""


def resume_hint(run: TrainingRun) -> str:
    """How the run goes on: from its last checkpoint, or from the start when it has none."""
    name = run.checkpoint_name
    how = f"mapreplay train --resume {run.run_dir}"
    if name is None:
        return f"it has no checkpoint yet, so {how} starts it again"
    return f"the last checkpoint, {name} (step {int(name.split('-')[1]):,}), is intact: continue with {how}"


def mark_failed(run: TrainingRun) -> None:
    """``state.json``: ``failed``, naming the last checkpoint (nothing if it cannot be written)."""
    with contextlib.suppress(OSError):
        rundir.write_state(run.run_dir, "failed", run.checkpoint_name, run.t)


def refused_transition(run: TrainingRun, step: int, exc: ValueError) -> RunFailed:
    """The memory refused the transition of ``step`` (a NaN in an observation, say)."""
    mark_failed(run)
    return RunFailed(
        f"{run.run_dir}: stopped at step {step:,}: the memory refused its transition ({exc}); "
        f"state.json says failed; {resume_hint(run)}"
    )


def write_error(exc: BaseException) -> bool:
    """Whether ``exc`` is a file that could not be written: an ``OSError``, or torch's
    ``RuntimeError`` for one."""
    return isinstance(exc, OSError) or (
        isinstance(exc, RuntimeError) and any(s in str(exc) for s in TORCH_WRITE_FAILED)
    )


def disk_full(exc: BaseException, folder: Path) -> bool:
    """Whether a failed write was a full disk: ENOSPC (or a quota), torch's short write
    ("unexpected pos"), or a write that failed with less than 1 MiB left."""
    if isinstance(exc, OSError):
        return exc.errno in (errno.ENOSPC, errno.EDQUOT)
    if any(s in str(exc) for s in ("unexpected pos", "No space left")):
        return True
    try:
        return shutil.disk_usage(folder).free < 2**20
    except OSError:
        return False


@contextlib.contextmanager
def writing(run: TrainingRun, what: str, cleanup: Path | None = None) -> Iterator[Callable[[Path], Path]]:
    """The block that writes ``what`` (say, the checkpoint of step 300): a write that fails in
    it (:func:`write_error`) removes ``cleanup`` (the half-written folder), marks the run failed
    and raises :class:`RunFailed` naming the file, whether the disk is full or the folder is not
    writable, and the checkpoint the run can be resumed from. The block names each file before
    writing it: ``path = file(path)``."""
    current = [cleanup or run.run_dir]

    def file(path: Path) -> Path:
        current[0] = path
        return path

    try:
        yield file
    except (OSError, RuntimeError) as exc:
        if not write_error(exc):
            raise
        if cleanup is not None:
            shutil.rmtree(cleanup, ignore_errors=True)
        mark_failed(run)
        path = getattr(exc, "filename", None) or current[0]
        if disk_full(exc, run.run_dir):
            why = "the disk is full"
        elif isinstance(exc, PermissionError) or getattr(exc, "errno", None) in (errno.EROFS, errno.EPERM):
            why = "the folder is not writable"
        else:
            why = "it could not be written"
        detail = " ".join(f"{type(exc).__name__}: {exc}".split())[:200]
        raise RunFailed(
            f"{run.run_dir}: {what} could not be written: {why} ({path}: {detail}); {resume_hint(run)} "
            "once it can be written"
        ) from None
