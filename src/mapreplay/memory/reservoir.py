"""Reservoir replay: a uniform random subset of every transition seen, kept by Vitter's
Algorithm R, the "distribution matching" memory of Isele & Cosgun (AAAI 2018).

The first ``capacity`` transitions are kept; transition ``t >= capacity`` (counting from 0) draws
``j`` uniformly from ``[0, t]`` and replaces row ``j`` if ``j < capacity``, else is dropped. So
after ``n`` transitions each of them is in the memory with probability ``capacity / n``."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from mapreplay.memory.base import MemoryFile, MemoryFileError
from mapreplay.memory.row_memory import RowMemory, header_ints
from mapreplay.memory.rows import Rows

FORMAT_VERSION = 3  # 2: the FIFO's version when the reservoir came (there is no 1); 3: storage_dtype


def reservoir_slot(seen: int, capacity: int, rng: np.random.Generator) -> int:
    """Algorithm R's row for transition ``seen`` (counting from 0) of a reservoir of ``capacity``
    rows: ``seen`` itself until the rows are full, then ``j`` drawn uniformly from ``[0, seen]``
    (one draw from ``rng``), or ``-1`` (dropped) when ``j >= capacity``. ReservoirReplay keeps its
    rows by it, and the TorchRL plug-in's ReservoirWriter a storage's."""
    if seen < capacity:
        return seen
    j = int(rng.integers(0, seen + 1))  # Algorithm R: keep with probability capacity/(seen+1)
    return j if j < capacity else -1


class ReservoirReplay(RowMemory):
    """Uniform replay over a uniform random ``capacity``-subset of all transitions seen."""

    KIND = "mapreplay.ReservoirReplay"
    FORMAT_VERSION = FORMAT_VERSION
    DTYPE_SINCE = 3
    rows: Rows

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        capacity: int | None = None,
        seed: int | None = 0,
        *,
        capacity_bytes: int | str | None = None,
        storage_dtype: str = "float32",
    ):
        self._setup(state_dim, action_dim, capacity, capacity_bytes, seed, storage_dtype, None)
        self.seen = 0  # transitions added so far, kept or not
        self.rows = Rows(self.state_dim, self.action_dim, self.capacity, dtype=self.dtype)

    def add(self, state: Any, action: Any, next_state: Any, reward: float, done: float) -> None:
        """Offer one transition; ``done`` is ``terminated`` (bootstrapping stops)."""
        s, a, s2, r, d = self._transition(state, action, next_state, reward, done)
        i = reservoir_slot(self.seen, self.capacity, self.rng)
        if i >= 0:
            self.rows.put(i, s, a, s2, r, d, len(self))
        self.seen += 1

    def __len__(self) -> int:
        return min(self.seen, self.capacity)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the rows in use, the count of transitions seen and the generator state."""
        self._save(path, {"seen": self.seen, "size": len(self)}, self.rows.to_arrays(len(self)))

    @classmethod
    def _load(cls, path: Any, f: MemoryFile) -> ReservoirReplay:
        version = f.meta.get("version")
        if version == 1:
            raise MemoryFileError(f"{str(path)!r} claims ReservoirReplay format version 1; only versions 2 "
                                  f"and {FORMAT_VERSION} exist")  # fmt: skip
        mem, _ = cls._header(path, f.meta)
        try:
            seen, size = header_ints(f.meta, "seen", "size")
        except ValueError as exc:
            raise MemoryFileError(f"{str(path)!r} has an invalid ReservoirReplay header ({exc})") from exc
        if not 0 <= seen < 2**62 or size != min(seen, mem.capacity):
            raise MemoryFileError(
                f"{str(path)!r}: size {size} does not fit {seen} transitions seen and capacity "
                f"{mem.capacity} (expected size = min(seen, capacity), seen below 2**62)"
            )
        mem.rows = Rows.from_file(f, mem.state_dim, mem.action_dim, mem.capacity, size, mem.dtype)
        mem.seen = seen
        return mem
