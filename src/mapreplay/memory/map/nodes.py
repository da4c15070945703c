"""The map's per-node arrays, defined once.

Every node ``j`` has a position ``w_j``, contexts ``c_{j,1..K}``, a habituation ``h_j`` and a
done estimate ``d_j`` (Eqs. 1-2). :func:`node_columns` names them with their dtype and the
shape of one row; :class:`NodeTable` holds them, one row per node, and everything that touches
them as a set reads that spec: allocation, growth, swap-removal, the memory report, and the
file (each column is a member of the same name, ``n`` rows). The search cells keep two more
int32 per node (:mod:`~mapreplay.memory.map.search`), the sampler a source list
(:mod:`~mapreplay.memory.map.samplers`); each owns and grows its own.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from mapreplay.memory.base import grown

FIRST_CAPACITY = 64  # the rows a new map allocates (its transition index, if any, too)


class Column(NamedTuple):
    """One per-node array: its name (attribute and file member), dtype, the shape of one row,
    the value of a row not yet used, and the :meth:`~mapreplay.memory.gwr.GWRReplay.memory_report`
    part it counts under."""

    name: str
    dtype: np.dtype
    row: tuple[int, ...]
    fill: float
    part: str

    @property
    def row_nbytes(self) -> int:
        return int(np.prod(self.row, dtype=np.int64)) * self.dtype.itemsize


def node_columns(state_dim: int, context_depth: int, context_dtype: Any) -> tuple[Column, ...]:
    """The node arrays of a map of ``state_dim``-vectors with ``context_depth`` contexts."""
    d, K, f32 = state_dim, context_depth, np.dtype(np.float32)
    return (
        Column("w", f32, (d,), 0.0, "positions"),  # positions w_j
        # contexts c_{j,1..K}; float16 halves them (they only steer the BMU search)
        Column("ctx", np.dtype(context_dtype), (K, d), 0.0, "contexts"),
        Column("h", f32, (), 1.0, "node scalars"),  # habituation (a new node's is 1)
        Column("done", f32, (), 0.0, "node scalars"),  # done estimates d_j (Eqs. 1-2)
    )


def file_spec(columns: tuple[Column, ...], n: int) -> dict[str, tuple[tuple[int | None, ...], Any]]:
    """Each column's member in a file of ``n`` nodes: its shape and dtype."""
    return {c.name: ((n, *c.row), c.dtype) for c in columns}


class NodeTable:
    """The per-node arrays of :func:`node_columns`, ``capacity`` rows each, grown together by
    :data:`~mapreplay.memory.base.GROWTH`; the columns are attributes (``table.w``,
    ``table.ctx``, ``table.h``, ``table.done``). The table does not know how many rows are
    used: the map says (``n``)."""

    w: np.ndarray
    ctx: np.ndarray
    h: np.ndarray
    done: np.ndarray

    def __init__(self, columns: tuple[Column, ...], capacity: int):
        self.columns = columns
        for c in columns:
            setattr(self, c.name, np.full((capacity, *c.row), c.fill, c.dtype))

    @property
    def capacity(self) -> int:
        return len(self.h)

    @property
    def row_nbytes(self) -> int:
        """Bytes of one node's row, all columns."""
        return sum(c.row_nbytes for c in self.columns)

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, c.name).nbytes for c in self.columns)

    def arrays(self) -> dict[str, np.ndarray]:
        return {c.name: getattr(self, c.name) for c in self.columns}

    def grow(self, need: int, exact: bool = False) -> int:
        """Grow every column to hold ``need`` rows (rows kept; ``exact``: to exactly ``need``, not
        by the growth factor); the new capacity."""
        new = need if exact else grown(self.capacity, need)
        for c in self.columns:
            old = getattr(self, c.name)
            arr = np.full((new, *c.row), c.fill, c.dtype)
            arr[: len(old)] = old
            setattr(self, c.name, arr)
        return new

    def move_row(self, src: int, dst: int) -> None:
        """Row ``src`` into row ``dst`` (swap-removal: the last node fills a hole)."""
        for c in self.columns:
            arr = getattr(self, c.name)
            arr[dst] = arr[src]

    def report(self, n: int) -> dict[str, int]:
        """The bytes ``n`` nodes hold, by report part."""
        out: dict[str, int] = {}
        for c in self.columns:
            out[c.part] = out.get(c.part, 0) + n * c.row_nbytes
        return out

    # -- the file: one member per column, n rows -----------------------------------------------

    def state(self, n: int) -> dict[str, np.ndarray]:
        return {c.name: getattr(self, c.name)[:n] for c in self.columns}

    def restore(self, arrays: dict[str, np.ndarray], n: int) -> None:
        for c in self.columns:
            getattr(self, c.name)[:n] = arrays[c.name]
