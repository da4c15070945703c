"""Small helpers for the files the package writes atomically (a temporary file, then a rename)."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from typing import IO, Any


def new_file_mode() -> int:
    """The mode ``open()`` gives a new file: ``0o666`` less this process's umask. (``mkstemp``
    makes its files ``0o600``; a file renamed into place from one should not stay that way.)"""
    try:  # Linux: read the umask without changing it (os.umask would, for every thread)
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return 0o666 & ~int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def naming_target(exc: OSError, target: str | os.PathLike[str]) -> OSError:
    """``exc``, raised while a temporary file was written for ``target`` (``mkstemp``, the write
    or the rename), naming ``target``: the file the user asked for, not the temporary one they
    never heard of. An error about another path (the folder, say) is returned as it is."""
    target = os.fspath(target)
    name = os.fspath(exc.filename) if exc.filename is not None else None
    ours = name is None or (
        os.path.dirname(name) == os.path.dirname(target)
        and os.path.basename(name).startswith(os.path.basename(target) + ".")
        and name.endswith(".tmp")
    )
    if not ours or exc.errno is None:
        return exc
    return type(exc)(exc.errno, exc.strerror, target)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w", **kw: Any) -> Iterator[IO[Any]]:
    """A file to write ``path``'s new contents into: a temporary file in its folder, with the
    mode a new file gets, flushed to disk and renamed over ``path`` when the block ends (so a
    reader, or a crash, never sees half a file); removed when the block raises. An ``OSError``
    names ``path``, not the temporary file."""
    target = os.fspath(path)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=os.path.basename(target) + ".", suffix=".tmp",
                                   dir=os.path.dirname(target) or ".")  # fmt: skip
        with os.fdopen(fd, mode, **kw) as fh:
            if hasattr(os, "fchmod"):  # mkstemp's 0o600 otherwise
                os.fchmod(fh.fileno(), new_file_mode())
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
        tmp = None
    except OSError as exc:
        raise naming_target(exc, target) from exc
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
