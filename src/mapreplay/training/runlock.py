"""One process at a time per run folder.

Two processes training the same folder (a sweep restarted while its old workers still ran, a
Ray retry on another node) would interleave their rows in ``metrics.csv`` and overwrite each
other's checkpoints. :func:`run_lock` holds an exclusive ``flock`` on ``<run>/.lock`` for as long
as a run trains; the kernel drops it when the process ends, however it ends, so a crash never
leaves a stale lock behind. (On NFS, Linux emulates ``flock`` with POSIX locks, which the server
arbitrates; where ``fcntl`` does not exist, Windows, runs are not locked.)
"""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

LOCK_FILE = ".lock"


class RunLockedError(RuntimeError):
    """Another process is training this run folder."""


@contextmanager
def run_lock(run_dir: str | os.PathLike[str]) -> Iterator[None]:
    """Hold ``run_dir``'s lock for the body; :class:`RunLockedError` at once if another process
    holds it (nothing in the folder is touched then)."""
    path = Path(run_dir) / LOCK_FILE
    if fcntl is None:  # pragma: no cover - Windows
        yield
        return
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip()
            raise RunLockedError(
                f"{str(run_dir)!r} is being trained by another process"
                + (f" ({holder})" if holder else "")
                + "; wait for it to finish or stop it, then run this again"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the lock
