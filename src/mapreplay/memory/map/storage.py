"""The map's structures as one whole (:class:`NodeStorage`, the base of
:class:`~mapreplay.memory.gwr.GWRReplay`): growing them together, a node into and out of every
one of them, and a fixed reservation for a map of fixed bytes."""

from __future__ import annotations

from typing import Any

import numpy as np

from mapreplay.memory.base import first_capacity
from mapreplay.memory.map.chains import Chain, Chains
from mapreplay.memory.map.edges import SlabGraph
from mapreplay.memory.map.neighbours import NeighbourEdges
from mapreplay.memory.map.nodes import FIRST_CAPACITY, NodeTable, node_columns
from mapreplay.memory.map.samplers import Sampler
from mapreplay.memory.map.search import CellIndex

FIRST_CELLS = 4  # the search cells a new map allocates (fewer for large states: first_capacities)


def first_capacities(state_dim: int, context_depth: int, context_dtype: Any) -> tuple[int, int]:
    """The nodes and search cells a new map of these dimensions allocates: :data:`FIRST_CAPACITY`
    nodes and :data:`FIRST_CELLS` cells, or fewer where they would take more than
    ``base.FIRST_BYTES`` (at least the 2 nodes a map starts with and 1 cell). A map of 65,536-d
    states (1.3 MB a node) starts with 2 nodes and 1 cell, and a file of 4 such nodes loads in
    about its size; every map of the project's tasks starts with 64 and 4, as it always did."""
    node = sum(c.row_nbytes for c in node_columns(state_dim, context_depth, context_dtype))
    cell = (context_depth + 1) * (state_dim + 1) * 8 + 12  # centres and radii (float64), 3 int32
    return first_capacity(FIRST_CAPACITY, node, 2), first_capacity(FIRST_CELLS, cell, 1)


class NodeStorage:
    """Node ``j`` of the map is row ``j`` of every structure below; these methods keep them in
    step. The map (GWRReplay) sets the attributes and gives :meth:`_nodes`."""

    _counts: np.ndarray  # [nodes, linked transitions]: int64, so that compiled code updates them
    _args: tuple | None  # the tables as the compiled input takes them (None: gather them again)
    nodes: NodeTable
    cells: CellIndex
    temporal: SlabGraph
    neighbours: NeighbourEdges
    sampler: Sampler
    alpha: np.ndarray
    reserved: tuple[int, int, int] | None
    _chains: Chains

    n = property(lambda self: int(self._counts[0]), lambda self, v: self._counts.__setitem__(0, v))
    _n_trans = property(lambda self: int(self._counts[1]), lambda self, v: self._counts.__setitem__(1, v))

    def _nodes(self) -> tuple:
        raise NotImplementedError

    def _input(self, x: np.ndarray, ch: Chain, link: tuple[np.ndarray, float, float] | None) -> None:
        raise NotImplementedError

    def _bmus(self, target: np.ndarray) -> tuple[int, int, float]:
        raise NotImplementedError

    def _dist(self, target: np.ndarray, rows: np.ndarray | slice) -> np.ndarray:
        raise NotImplementedError

    # the node arrays and sampling index under their older names (tests read them)
    _w = property(lambda self: self.nodes.w)
    _ctx = property(lambda self: self.nodes.ctx)
    _h = property(lambda self: self.nodes.h)
    _done = property(lambda self: self.nodes.done)
    _src_list = property(lambda self: self.sampler.src_list)
    _n_src = property(lambda self: self.sampler.n_src)
    _trans_src = property(lambda self: self.sampler.trans_src)

    # -- the map as an index of states (mapreplay.memory.coverage): fixed bytes, no transitions

    def learn(self, state: np.ndarray) -> int:
        """Input one float32 state (checked by the caller) with no temporal edge, as Algorithm 2
        inputs an episode's first state; returns its node: the BMU, moved toward it, or the node
        inserted for it. A reserved map at its node limit refuses to insert (``RuntimeError``)."""
        ch = self._chains.stream(0)
        self._input(state, ch, None)
        return ch.prev

    def nearest(self, j: int) -> tuple[int, float]:
        """The node nearest node ``j`` (other than ``j``; Gamma-GWR distance of its position and
        contexts, exact: the BMU search) and its distance."""
        nodes = self.nodes
        target = np.concatenate([nodes.w[j][None], nodes.ctx[j].astype(np.float32)])
        b, s, dist = self._bmus(target)
        if b != j:  # another node at distance 0 (ties go to the lower index)
            return b, dist
        return s, float(self._dist(target, np.array([s]))[0])

    def reserve(self, nodes: int, edge_records: int, cells: int) -> None:
        """Allocate every structure once, at a fixed size, and keep it: ``nodes`` nodes,
        ``edge_records`` neighbourhood edges and ``cells`` search cells. Past them nothing grows:
        more nodes are refused (the caller removes some first: :meth:`remove_node`), a new edge
        with every record live takes the oldest edge's place, and a full search cell is not split
        (the search stays exact). So ``nbytes`` is fixed from here on, as a byte budget needs."""
        for name, value, low in (
            ("nodes", nodes, self.n),
            ("edge_records", edge_records, 16),
            ("cells", cells, 1),
        ):
            if (
                isinstance(value, bool)
                or not isinstance(value, (int, np.integer))
                or not low <= value < 2**31
            ):
                raise ValueError(f"{name} must be an integer from {low} to 2**31 - 1; got {value!r}")
        nodes = max(int(nodes), self.nodes.capacity)  # (a new map has its first capacity already)
        if nodes != self.nodes.capacity:
            self._grow_nodes(nodes, exact=True)
        self.neighbours.reserve_records(int(edge_records))
        self.cells.reserve_cells(int(cells))
        self.reserved = (int(nodes), int(edge_records), int(cells))
        self._args = None

    def remove_node(self, r: int) -> int:
        """Remove node ``r`` with its neighbourhood and temporal edges; the last node takes its
        index (swap-removal). Returns the index the last node had."""
        if not 0 <= r < self.n:
            raise ValueError(f"node {r} does not exist (the map has {self.n})")
        self.neighbours.disconnect_all(r)
        last = self.n - 1
        self._remove_node(r)
        return last

    def _grow_nodes(self, need: int, exact: bool = False) -> None:
        if self.reserved is not None and need > self.reserved[0]:
            raise RuntimeError(
                f"the map's {self.reserved[0]} reserved nodes are all in use: remove one first"
            )
        self._args = None
        new = self.nodes.grow(need, exact)
        self.cells.grow_nodes(new)
        self.temporal.grow_nodes(new)
        self.neighbours.grow_nodes(new)
        self.sampler.grow_nodes(new)

    def _new_node(self, x: np.ndarray, C: np.ndarray, done: float, cell: int = 0) -> int:
        if self.n == self.nodes.capacity:
            self._grow_nodes(self.n + 1)
        r, nodes = self.n, self.nodes
        nodes.w[r] = x
        nodes.ctx[r] = C  # c_{r,k} = C_k
        nodes.h[r] = 1.0
        nodes.done[r] = done  # Eq. 2
        self.n += 1
        self.cells.insert(r, cell, self._nodes(), self.alpha, self.n)
        self._args = None  # (a split may have grown the cells)
        return r

    def _out_count(self, j: int) -> int:
        """sum_i T^C[j, i]: the transitions linked out of ``j``."""
        return int(self.temporal.data["count"][self.temporal.slots(j)].sum())

    def _remove_node(self, r: int) -> None:
        """Remove node ``r`` and its temporal edges (Algorithm 2 line 14); the last node
        takes its index, and every structure that named it is renamed."""
        self._args = None
        T = self.temporal
        # temporal edges into r
        slots, _ = T.live_slots()
        into = slots[T.nbr[slots] == r]
        srcs = T.sources()[T.nbr[slots] == r]
        for p, slot in zip(srcs.tolist(), into.tolist()):
            if p == r:
                continue  # a self-loop goes with r's own edges below
            c = int(T.data["count"][slot])
            T.remove(p, r)
            self._n_trans -= c
            self.sampler.unlinked(p, c, T.deg[p] == 0)
        # temporal edges out of r
        if T.deg[r] > 0:
            c = self._out_count(r)
            self._n_trans -= c
            self.sampler.unlinked(r, c, True)
        T.clear(r)
        last = self.n - 1
        self._chains.node_removed(r, last)  # a chain at r starts afresh; one at last follows it
        self.cells.remove(r, last)
        if r != last:  # swap-remove: move the last node into the hole
            self.nodes.move_row(last, r)
            self.sampler.renamed(last, r, T.deg[last] > 0)
            T.move_node(last, r)
            self.neighbours.move_node(last, r)
        self.n -= 1
