"""The baseline: the standard DDPG replay buffer (sfujim/TD3 ``utils.ReplayBuffer``), first in,
first out past ``capacity`` rows. Storage grows by :data:`base.GROWTH` up to ``capacity``, so
``nbytes`` is what the buffer really holds rather than a 1M-row allocation on the first step.

``compact=True`` stores each state once (:class:`rows.ChainedRows`), like Stable-Baselines3's
``optimize_memory_usage`` but exact at episode ends: it samples the same batches, bit for bit.
``capacity_bytes=`` sizes it from a byte budget, ``storage_dtype="float16"`` halves its states
and actions (:mod:`~mapreplay.memory.row_memory`)."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from mapreplay.memory.base import MemoryFile, MemoryFileError
from mapreplay.memory.row_memory import RowMemory, header_ints
from mapreplay.memory.rows import ChainedRows, Rows

# 2: the "compact" layout; 3: storage_dtype and capacity_bytes. Versions 1 (plain rows only) and 2
# still load, as float32
FORMAT_VERSION = 3
DEFAULT_CAPACITY = 1_000_000


class FIFOReplay(RowMemory):
    """Uniform replay over the last ``capacity`` transitions (or as many as ``capacity_bytes``
    holds)."""

    KIND = "mapreplay.FIFOReplay"
    FORMAT_VERSION = FORMAT_VERSION
    DTYPE_SINCE = 3

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        capacity: int | None = None,
        seed: int | None = 0,
        *,
        compact: bool = False,
        capacity_bytes: int | str | None = None,
        storage_dtype: str = "float32",
    ):
        if not isinstance(compact, bool):
            raise ValueError(f"compact must be True or False; got {compact!r}")
        self.compact = compact
        self._setup(state_dim, action_dim, capacity, capacity_bytes, seed, storage_dtype, DEFAULT_CAPACITY,
                    compact=compact)  # fmt: skip
        self.ptr = 0  # next row to write
        self.size = 0  # rows in use
        store = ChainedRows if compact else Rows
        self.rows = store(self.state_dim, self.action_dim, self.capacity, dtype=self.dtype)

    @classmethod
    def full_nbytes(cls, state_dim: int, action_dim: int, capacity: int, storage_dtype: str = "float32",
                    compact: bool = False, **layout: Any) -> int:  # fmt: skip
        """The most a buffer of ``capacity`` rows holds: full, and compact's side table at one entry
        a row (its size depends on the episodes; a budget counts the largest)."""
        store = ChainedRows if compact else Rows
        return store.full_nbytes(state_dim, action_dim, capacity, np.dtype(storage_dtype))

    def full_nbytes_now(self) -> int:
        return self.full_nbytes(
            self.state_dim, self.action_dim, self.capacity, self.storage_dtype, self.compact
        )

    # the plain layout's arrays (allocated rows, used or not), as before the row stores
    @property
    def states(self) -> np.ndarray:
        return self.rows.states

    @property
    def actions(self) -> np.ndarray:
        return self.rows.actions

    @property
    def rewards(self) -> np.ndarray:
        return self.rows.rewards

    @property
    def next_states(self) -> np.ndarray:
        if isinstance(self.rows, ChainedRows):
            raise AttributeError("a compact FIFOReplay keeps no next_states array; sample() gives them")
        return self.rows.next_states

    @property
    def dones(self) -> np.ndarray:
        if isinstance(self.rows, ChainedRows):
            raise AttributeError("a compact FIFOReplay keeps no dones array; sample() gives them")
        return self.rows.dones

    def add(self, state: Any, action: Any, next_state: Any, reward: float, done: float) -> None:
        """Store one transition; ``done`` is ``terminated`` (bootstrapping stops)."""
        s, a, s2, r, d = self._transition(state, action, next_state, reward, done)
        self.rows.put(self.ptr, s, a, s2, r, d, self.size)
        self.ptr = (self.ptr + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def __len__(self) -> int:
        return self.size

    def memory_report(self) -> dict[str, int]:
        """``nbytes`` by part: each field of the rows in use, then ``"unused capacity"``
        (allocated, not yet holding data); compact adds ``"next-state index"`` (the side
        table's row numbers), and its "next states" and "dones" are the side table's."""
        return self.rows.report(self.size)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the rows in use, the ring position and the generator state to ``path``."""
        meta: dict[str, Any] = {"compact": self.compact, "ptr": self.ptr, "size": self.size}
        if isinstance(self.rows, ChainedRows):
            meta["side_slots"] = self.rows.slots  # allocated entries, so nbytes survives a load
        self._save(path, meta, self.rows.to_arrays(self.size))

    @classmethod
    def _load(cls, path: Any, f: MemoryFile) -> FIFOReplay:
        meta = f.meta
        compact = meta.get("compact", False) if meta.get("version") in (2, 3) else False
        if not isinstance(compact, bool):
            raise MemoryFileError(f"{str(path)!r} has an invalid FIFOReplay header (compact must be true or "
                                  f"false, not {compact!r})")  # fmt: skip
        mem, _ = cls._header(path, meta, compact=compact)
        try:
            size, ptr = header_ints(meta, "size", "ptr")
        except ValueError as exc:
            raise MemoryFileError(f"{str(path)!r} has an invalid FIFOReplay header ({exc})") from exc
        cap = mem.capacity
        if not 0 <= size <= cap or not 0 <= ptr < cap or (size < cap and ptr != size):
            raise MemoryFileError(
                f"{str(path)!r}: ptr {ptr} / size {size} do not fit capacity {cap} "
                "(expected 0 <= size <= capacity, and ptr = size until the buffer is full)"
            )
        d, a = mem.state_dim, mem.action_dim
        if compact:
            mem.rows = ChainedRows.from_file(f, d, a, cap, size, ptr, meta.get("side_slots"), mem.dtype)
        else:
            mem.rows = Rows.from_file(f, d, a, cap, size, mem.dtype)
        mem.size, mem.ptr = size, ptr
        return mem
