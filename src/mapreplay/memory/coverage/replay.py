"""CoverageReplay: real transitions, chosen by a map (class-balanced reservoir sampling with the
map's nodes as the classes).

Rows of real transitions ``(s, a, r, s', done)``, stored exactly as the FIFO stores them
(:mod:`~mapreplay.memory.rows`), indexed by a map over their states: the project's own GWR
(:class:`~mapreplay.memory.gwr.GWRReplay` with ``context_depth=0`` and no temporal edges),
which puts each stored state in a node (:mod:`~mapreplay.memory.coverage.node_rows`).

- Until the memory is full every transition goes in. Once full, every new transition still goes
  in, and the row it overwrites is a uniformly random row of the node holding the most rows (ties:
  the lowest node): Chrysakis & Moens' class-balancing reservoir (ICML 2020), the classes being the
  map's nodes. So the memory tends to hold each region of the states it has seen in equal shares,
  whatever the stream's proportions, and always holds what is new.
- The map holds at most ``max_nodes`` nodes (``capacity // 16`` by default) in a fixed number of
  bytes (:meth:`GWRReplay.reserve`). A state far from every node still gets a node of its own at
  that limit: the map first makes room, by removing a node that holds no rows or else merging the
  two closest nodes the map has joined by a neighbourhood edge (their rows go to the one holding
  more). The merged pair's distance then becomes the least distance at which a new node is made
  (the insertion threshold ``a_T`` falls to ``exp(-distance)``), so a node is inserted only for a
  state farther from the map than its two closest nodes are from each other: the map's resolution
  coarsens evenly as the states it must cover spread, and new regions always get nodes.
- ``sampling="row"`` (default): uniform over the rows; ``"node"``: a node uniformly (of those
  holding rows), then one of its rows uniformly.

``docs/algorithm.md`` (section "CoverageReplay") says why each choice was made, and what was
measured."""

from __future__ import annotations

import os
from typing import Any, Literal

import numpy as np

from mapreplay.memory.base import Batch, MemoryFile, MemoryFileError, check_batch_size
from mapreplay.memory.coverage.choice import CoverageChoice
from mapreplay.memory.coverage.sizes import (
    NEAREST_NBYTES,
    ROWS_PER_NODE,
    check_max_nodes,
    choice_full_nbytes,
    default_max_nodes,
    map_nbytes,
    reserved_sizes,
)
from mapreplay.memory.row_memory import RowMemory
from mapreplay.memory.rows import Rows

__all__ = [
    "COVERAGE_SAMPLING",
    "ROWS_PER_NODE",
    "CoverageReplay",
    "CoverageSampling",
    "default_max_nodes",
    "map_nbytes",
    "reserved_sizes",
]

FORMAT_VERSION = 1
COVERAGE_SAMPLING = ("row", "node")
CoverageSampling = Literal["row", "node"]


class CoverageReplay(CoverageChoice, RowMemory):
    """Real transitions, the row to overwrite chosen to keep the map's regions balanced
    (:class:`~mapreplay.memory.coverage.choice.CoverageChoice`: the map, its row index, the rule)."""

    KIND = "mapreplay.CoverageReplay"
    FORMAT_VERSION = FORMAT_VERSION
    DTYPE_SINCE = 1
    rows: Rows

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        capacity: int | None = None,
        *,
        capacity_bytes: int | str | None = None,
        seed: int | None = 0,
        storage_dtype: str = "float32",
        sampling: CoverageSampling = "row",
        max_nodes: int | None = None,
        activation_threshold: float = 1.0,
        habituation_threshold: float = 0.8,
    ):
        if sampling not in COVERAGE_SAMPLING:
            raise ValueError(f"sampling must be one of {', '.join(COVERAGE_SAMPLING)}; got {sampling!r}")
        max_nodes = check_max_nodes(max_nodes)
        self.sampling: CoverageSampling = sampling
        self._setup(
            state_dim, action_dim, capacity, capacity_bytes, seed, storage_dtype, None, max_nodes=max_nodes
        )
        self._setup_choice(seed, max_nodes, activation_threshold, habituation_threshold)
        self.rows = Rows(self.state_dim, self.action_dim, self.capacity, dtype=self.dtype)

    # -- sizes -----------------------------------------------------------------------------------
    @classmethod
    def full_nbytes(
        cls,
        state_dim: int,
        action_dim: int,
        capacity: int,
        storage_dtype: str = "float32",
        max_nodes: int | None = None,
        **layout: Any,
    ) -> int:
        """The most the memory holds: the rows, full; their index; the map (fixed from the start)."""
        rows = Rows.full_nbytes(state_dim, action_dim, capacity, np.dtype(storage_dtype))
        return rows + choice_full_nbytes(state_dim, capacity, max_nodes)

    def full_nbytes_now(self) -> int:
        return self.full_nbytes(
            self.state_dim, self.action_dim, self.capacity, self.storage_dtype, self._max_nodes_arg
        )

    @property
    def nbytes(self) -> int:
        """Bytes held: the rows (allocated, used or not), the row index and the map."""
        return self.rows.nbytes + self.choice_nbytes

    def memory_report(self) -> dict[str, int]:
        """``nbytes`` by part: the rows in use by field, ``"map"`` (its fixed allocation),
        ``"index"`` (which rows each node holds) and ``"unused capacity"`` (rows and index places
        allocated, not yet holding data)."""
        report = self.rows.report(len(self))
        unused = report.pop("unused capacity")
        used_index = self.index.used_nbytes() + NEAREST_NBYTES * self.map.n
        report["map"] = self.map.nbytes
        report["index"] = used_index
        report["unused capacity"] = unused + self.choice_nbytes - self.map.nbytes - used_index
        return report

    # -- adding ----------------------------------------------------------------------------------
    def add(self, state: Any, action: Any, next_state: Any, reward: float, done: float) -> None:
        """Store one transition; ``done`` is ``terminated`` (bootstrapping stops)."""
        s, a, s2, r, d = self._transition(state, action, next_state, reward, done)
        i = self.place(s)
        self.rows.put(i, s, a, s2, r, d, self.index.size)

    # -- sampling --------------------------------------------------------------------------------
    def sample(self, batch_size: int) -> Batch:
        """``batch_size`` transitions with replacement, float32: rows uniformly (``"row"``), or a
        node uniformly of those holding rows and then one of its rows (``"node"``)."""
        if self.sampling == "row":
            return super().sample(batch_size)
        batch_size = check_batch_size(batch_size)
        if len(self) == 0:
            raise ValueError("cannot sample from an empty CoverageReplay: add at least one transition first")
        index = self.index
        held = np.flatnonzero(index.count[: self.map.n])
        nodes = held[self.rng.integers(0, len(held), size=batch_size)]
        places = np.asarray(index.start[nodes], np.int64) + self.rng.integers(0, index.count[nodes])
        return self.rows.gather(index.order[places])

    # -- the file --------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the rows in use, the row index, the map and the generator state to ``path``."""
        meta, arrays = self.choice_state()
        self._save(path, {"sampling": self.sampling} | meta, self.rows.to_arrays(len(self)) | arrays)

    @classmethod
    def _load(cls, path: Any, f: MemoryFile) -> CoverageReplay:
        try:
            keywords = cls.choice_keywords(f.meta)
        except ValueError as exc:
            raise MemoryFileError(f"{str(path)!r} has an invalid CoverageReplay header ({exc})") from exc
        mem, _ = cls._header(path, f.meta, sampling=f.meta.get("sampling"), **keywords)
        mem.restore_choice(path, f, f.meta)
        mem.rows = Rows.from_file(f, mem.state_dim, mem.action_dim, mem.capacity, len(mem), mem.dtype)
        return mem
