"""What the row memories share: FIFOReplay, ReservoirReplay and CoverageReplay keep real
transitions in a row store (:mod:`~mapreplay.memory.rows`) and differ only in which row a new
transition overwrites. This base owns the rest once: the capacity (in rows, or from a byte budget:
:mod:`~mapreplay.memory.budget`), the storage dtype, the input checks, uniform sampling, the
byte report and the frame of the file (header, version, random state)."""

from __future__ import annotations

import os
from typing import Any, ClassVar, TypeVar

import numpy as np

from mapreplay.memory.base import (
    Batch,
    MemoryFile,
    MemoryFileError,
    check_batch_size,
    check_chain,
    check_dim,
    check_done,
    check_format_version,
    check_reward,
    check_vector,
    open_npz,
    rng_from_json,
    rng_state_json,
    save_npz_atomic,
)
from mapreplay.memory.budget import resolve_capacity
from mapreplay.memory.checks import check_storage_dtype, is_integer, row_limit
from mapreplay.memory.rows import ChainedRows, Rows

M = TypeVar("M", bound="RowMemory")


class RowMemory:
    """A memory of real transitions in a row store (``self.rows``). Subclasses set
    :attr:`KIND`, :attr:`FORMAT_VERSION`, and say which row an ``add`` writes."""

    KIND: ClassVar[str]
    FORMAT_VERSION: ClassVar[int]
    DTYPE_SINCE: ClassVar[int]  # the first format version whose header names storage_dtype
    rows: Rows | ChainedRows

    def _setup(
        self, state_dim: Any, action_dim: Any, capacity: Any, capacity_bytes: Any, seed: Any,
        storage_dtype: Any, default_capacity: int | None, **layout: Any,
    ) -> None:  # fmt: skip
        """Check and set what every row memory has; ``layout``: the subclass's keywords that
        change its bytes (``compact``), passed to :meth:`full_nbytes`."""
        self.state_dim = check_dim("state_dim", state_dim)
        self.action_dim = check_dim("action_dim", action_dim)
        self.dtype = check_storage_dtype(storage_dtype)
        self.storage_dtype: str = self.dtype.name
        self._limit, self._why = row_limit(self.dtype)
        d, a, name = self.state_dim, self.action_dim, type(self).__name__

        def full(c: int) -> int:
            return type(self).full_nbytes(d, a, c, self.storage_dtype, **layout)

        what = f"a {name} (state_dim {d}, action_dim {a}, {self.storage_dtype})"
        self.capacity, self.capacity_bytes = resolve_capacity(capacity, capacity_bytes, default_capacity,
                                                              full, what)  # fmt: skip
        self.rng = np.random.default_rng(seed)

    # -- sizes -----------------------------------------------------------------------------------
    @classmethod
    def full_nbytes(cls, state_dim: int, action_dim: int, capacity: int, storage_dtype: str = "float32",
                    **layout: Any) -> int:  # fmt: skip
        """The bytes this memory holds when full with ``capacity`` rows: the most it ever holds."""
        return Rows.full_nbytes(state_dim, action_dim, capacity, np.dtype(storage_dtype))

    @classmethod
    def rows_for_bytes(
        cls, state_dim: int, action_dim: int, nbytes: int, storage_dtype: str = "float32"
    ) -> int:
        """The largest capacity whose memory, full, has ``nbytes`` or fewer bytes
        (``capacity = "match-bytes:..."`` in a sweep; ``capacity_bytes=nbytes`` gives the same)."""
        d, a = check_dim("state_dim", state_dim), check_dim("action_dim", action_dim)
        if isinstance(nbytes, bool) or not is_integer(nbytes) or nbytes < 0:
            raise ValueError(f"nbytes must be a non-negative integer; got {nbytes!r}")
        check_storage_dtype(storage_dtype)
        one = cls.full_nbytes(d, a, 1, storage_dtype)
        if nbytes < one:
            raise ValueError(f"{nbytes} bytes hold no row: a row of state_dim {d}, action_dim {a} "
                             f"takes {one} bytes")  # fmt: skip
        return resolve_capacity(None, int(nbytes), None, lambda c: cls.full_nbytes(d, a, c, storage_dtype),
                                cls.__name__)[0]  # fmt: skip

    @property
    def nbytes(self) -> int:
        """Bytes held by the memory's arrays (allocated rows, used or not, and any index)."""
        return self.rows.nbytes

    def memory_report(self) -> dict[str, int]:
        """``nbytes`` by part: each field of the rows in use, then ``"unused capacity"``
        (allocated, not yet holding data)."""
        return self.rows.report(len(self))

    def __len__(self) -> int:
        raise NotImplementedError

    # -- adding and sampling ---------------------------------------------------------------------
    def _transition(
        self, state: Any, action: Any, next_state: Any, reward: Any, done: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
        """The checked transition, as stored (nothing has changed when this raises)."""
        lim, why = self._limit, self._why
        s = check_vector("state", state, self.state_dim, lim, why)
        a = check_vector("action", action, self.action_dim, lim, why)
        s2 = check_vector("next_state", next_state, self.state_dim, lim, why)
        r = check_reward(reward)
        d = 1.0 if check_done(done) else 0.0  # -0.0 too becomes 0.0: both layouts give the same bits
        return s, a, s2, r, d

    def end_chain(self, chain: int = 0) -> None:
        """An episode ended (the loop says so to every memory): rows keep no chain, so nothing
        changes; ``chain`` is checked as the map checks it."""
        check_chain(chain)

    def sample(self, batch_size: int) -> Batch:
        """``batch_size`` rows drawn uniformly with replacement (float32, whatever the storage)."""
        batch_size = check_batch_size(batch_size)
        if len(self) == 0:
            raise ValueError(
                f"cannot sample from an empty {type(self).__name__}: add at least one transition first"
            )
        return self.rows.gather(self._draw(batch_size))

    def _draw(self, batch_size: int) -> np.ndarray:
        return self.rng.integers(0, len(self), size=batch_size)

    # -- the file --------------------------------------------------------------------------------
    def _meta(self) -> dict[str, Any]:
        """The header fields every row memory writes; subclasses add theirs."""
        return {
            "kind": self.KIND,
            "version": self.FORMAT_VERSION,
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "capacity": self.capacity,
            "capacity_bytes": self.capacity_bytes,
            "storage_dtype": self.storage_dtype,
            "rng": rng_state_json(self.rng),
        }

    def _save(
        self, path: str | os.PathLike[str], meta: dict[str, Any], arrays: dict[str, np.ndarray]
    ) -> None:
        save_npz_atomic(path, self._meta() | meta, arrays)

    @classmethod
    def load(cls: type[M], path: str | os.PathLike[str]) -> M:
        """A memory saved by :meth:`save`, continuing exactly where it was."""
        with open_npz(path, cls.KIND) as f:
            mem = cls._load(path, f)
            f.check_members()
            return mem

    @classmethod
    def _load(cls: type[M], path: Any, f: MemoryFile) -> M:
        raise NotImplementedError

    @classmethod
    def _header(cls, path: Any, meta: dict[str, Any], **keywords: Any) -> tuple[Any, int]:
        """A memory built from the header's common fields (and ``keywords``), its random state
        set, and the file's version; ``MemoryFileError`` naming the field for a bad header."""
        version = check_format_version(path, meta, cls.KIND, cls.FORMAT_VERSION)
        try:
            dtype = meta.get("storage_dtype", "float32") if version >= cls.DTYPE_SINCE else "float32"
            make: Any = cls  # a subclass, whose constructor takes these
            mem = make(meta.get("state_dim"), meta.get("action_dim"), meta.get("capacity"),
                       storage_dtype=dtype, **keywords)  # fmt: skip
            budget = meta.get("capacity_bytes") if version >= cls.DTYPE_SINCE else None
            if budget is not None:
                if not is_integer(budget) or mem.full_nbytes_now() > budget:
                    raise ValueError(f"capacity_bytes {budget!r} does not hold capacity {mem.capacity}")
                mem.capacity_bytes = int(budget)
            mem.rng = rng_from_json(meta.get("rng"))
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, MemoryFileError):
                raise
            raise MemoryFileError(f"{str(path)!r} has an invalid {cls.__name__} header ({exc})") from exc
        return mem, version

    def full_nbytes_now(self) -> int:
        """:meth:`full_nbytes` of this memory's own capacity and layout."""
        return type(self).full_nbytes(self.state_dim, self.action_dim, self.capacity, self.storage_dtype)


def header_ints(meta: dict[str, Any], *names: str) -> list[int]:
    """The header's integer fields ``names``; ``ValueError`` naming them unless all are ints."""
    values = [meta.get(n) for n in names]
    if not all(is_integer(v) for v in values):
        got = " and ".join(f"{v!r}" for v in values)
        raise ValueError(f"{' and '.join(names)} must be integers, not {got}")
    return [int(v) for v in values]  # type: ignore[arg-type]
