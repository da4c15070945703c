"""Where a replayed transition starts (Section 4): the node ``s`` of a drawn ``s -> s'``.

A :class:`Sampler` keeps an index over the map's temporal edges, told by the map whenever a
transition is linked, transitions are forgotten (an edge removed with a node) or a node is
renamed (swap-removal). :meth:`Sampler.draw` gives the source nodes of a batch, and
:meth:`Sampler.draw_edges` each one's successor too, in proportion to ``T^C`` (the same for
both). Two samplers, one per ``sampling`` mode (chosen once, by the map):

- :class:`UniformNode` (the paper): ``s`` uniform over the nodes with an outgoing edge.
- :class:`EdgeCount` (the authors' code): ``s`` in proportion to its outgoing count
  ``sum_j T^C[s, j]``, so that a linked transition is drawn uniformly; it keeps one entry per
  linked transition (the source of each).

Both keep the source list (the nodes with an outgoing edge), which every map file holds.
"""

from __future__ import annotations

from typing import ClassVar

import numba
import numpy as np

from mapreplay.memory.base import grown
from mapreplay.memory.draws import LIMIT, below, generator_pointers
from mapreplay.memory.map.edges import SlabGraph
from mapreplay.memory.map.nodes import FIRST_CAPACITY

_EMPTY = np.zeros(0, np.int32)
_EMPTY.flags.writeable = False


class Sampler:
    """The sampler interface, and the source list both samplers keep: ``src_list[:n_src]``,
    the nodes with an outgoing temporal edge, in the order they gained their first one (a
    removed source's place goes to the last)."""

    mode: ClassVar[str]
    per_transition: ClassVar[bool] = False  # an entry per linked transition (saved: trans_capacity)

    def __init__(self, node_capacity: int):
        self.src_list = np.zeros(node_capacity, np.int32)
        self.meta = np.zeros(2, np.int64)  # the sources listed; (edge-count) the transitions listed
        self._pointers: tuple[np.random.Generator, int, int] | None = None  # (rng, its addresses)

    def __getstate__(self) -> dict:
        # a generator's addresses hold in this process only: an unpickled copy finds its own
        return {**self.__dict__, "_pointers": None}

    n_src = property(lambda self: int(self.meta[0]), lambda self, v: self.meta.__setitem__(0, v))

    @property
    def trans_src(self) -> np.ndarray:
        """The source of each linked transition (:class:`EdgeCount`; empty otherwise)."""
        return _EMPTY

    # -- kept up to date by the map ------------------------------------------------------------

    def grow_nodes(self, capacity: int) -> None:
        """The map's node capacity grew: the source list can hold every node."""
        old = self.src_list
        self.src_list = np.zeros(capacity, np.int32)
        self.src_list[: len(old)] = old

    def linked(self, p: int, first: bool) -> None:
        """A transition was linked out of node ``p`` (``first``: its first outgoing edge)."""
        if first:
            self.src_list[self.n_src] = p
            self.n_src += 1

    def unlinked(self, p: int, count: int, gone: bool) -> None:
        """``count`` transitions out of ``p`` are forgotten (``gone``: ``p`` has no outgoing
        edge left)."""
        if gone:
            pos = self._source_pos(p)
            self.src_list[pos] = self.src_list[self.n_src - 1]  # the last source takes the hole
            self.n_src -= 1

    def renamed(self, old: int, new: int, source: bool) -> None:
        """Node ``old`` is now called ``new`` (``source``: it has an outgoing edge)."""
        if source:
            self.src_list[self._source_pos(old)] = new

    def _source_pos(self, j: int) -> int:
        # O(N); only node removal asks, and no per-node position is kept for it
        return int(np.flatnonzero(self.src_list[: self.n_src] == j)[0])

    # -- drawing ----------------------------------------------------------------------------------

    def draw(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """The source nodes of ``size`` transitions (the map has at least one)."""
        pool = self._pool()
        return pool[rng.integers(0, len(pool), size=size)]

    def _pool(self) -> np.ndarray:
        """What a source is drawn uniformly from."""
        raise NotImplementedError

    def draw_edges(self, rng: np.random.Generator, T: SlabGraph, size: int) -> tuple[np.ndarray, np.ndarray]:
        """``size`` transitions of the temporal edges ``T``: their sources (:meth:`draw`) and
        the slots in ``T`` of their edges ``s -> s'``: successor j of s with probability
        ``T^C[s,j] / sum_i T^C[s,i]``, one integer below that sum drawn for each (none when
        every source has one edge).

        Drawn in one compiled call (:mod:`~mapreplay.memory.draws`): the same integers, in the
        same order, as :meth:`draw` and ``rng.integers(0, totals)``, so the same batches and the
        same generator state after."""
        pool, count = self._pool(), T.data["count"]
        if len(pool) > LIMIT:  # numpy's 64-bit draw: left to numpy
            return self._draw_edges_numpy(rng, T, size)
        if self._pointers is None or self._pointers[0] is not rng:
            self._pointers = (rng, *generator_pointers(rng))
        _, fn, state = self._pointers
        src, slots, totals, done = _draw_edges(fn, state, pool, T.start, T.deg, count, size)
        if done:
            return src, slots
        # an edge count above LIMIT: the sources are drawn, numpy draws the rest as it would have
        return src, _successors(src, T.start, T.deg, count, rng.integers(0, totals))

    def _draw_edges_numpy(
        self, rng: np.random.Generator, T: SlabGraph, size: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`draw_edges` in numpy calls (the integers every compiled draw equals)."""
        src = self.draw(rng, size)
        count = T.data["count"]
        totals, width = _slab_totals(src, T.start, T.deg, count)
        if width == 1:
            return src, T.start[src]
        return src, _successors(src, T.start, T.deg, count, rng.integers(0, totals))

    # -- size and file ----------------------------------------------------------------------------

    @property
    def nbytes(self) -> int:
        return self.src_list.nbytes + self.trans_src.nbytes

    def used_nbytes(self) -> int:
        """Bytes holding entries (the rest of :attr:`nbytes` is unused capacity)."""
        return self.n_src * 4

    @property
    def index_capacity(self) -> int:
        """The transition index's capacity (the header's ``trans_capacity``)."""
        return len(self.trans_src)

    def state(self) -> dict[str, np.ndarray]:
        return {"src_list": self.src_list[: self.n_src], "trans_src": self.trans_src}

    def restore(self, arrays: dict[str, np.ndarray], n: int, out: np.ndarray, index_capacity: int) -> None:
        """Take a loaded map's index (``out``: each node's outgoing count, checked against the
        edges); ``ValueError`` unless it is the one this map's edges give."""
        src = arrays["src_list"].astype(np.int64)
        if len(src) and (src.min() < 0 or src.max() >= n):
            raise ValueError("array 'src_list' names nodes that do not exist")
        if sorted(src.tolist()) != np.flatnonzero(out > 0).tolist():
            raise ValueError("array 'src_list' does not list exactly the nodes with temporal edges")
        self.src_list[: len(src)] = src
        self.n_src = len(src)


class UniformNode(Sampler):
    """The paper's sampling: ``s`` uniform over the nodes with an outgoing temporal edge."""

    mode = "uniform-node"

    def _pool(self) -> np.ndarray:
        return self.src_list[: self.n_src]


class EdgeCount(Sampler):
    """The authors' code's sampling: ``s`` with probability ``sum_j T^C[s,j] / sum T^C``, from
    ``trans_src[:n]``, one entry (the source node) per linked transition."""

    mode = "edge-count"
    per_transition = True

    def __init__(self, node_capacity: int):
        super().__init__(node_capacity)
        self._trans_src = np.zeros(FIRST_CAPACITY, np.int32)

    n = property(lambda self: int(self.meta[1]), lambda self, v: self.meta.__setitem__(1, v))

    @property
    def trans_src(self) -> np.ndarray:
        return self._trans_src

    def linked(self, p: int, first: bool) -> None:
        if first:
            self.src_list[self.n_src] = p
            self.n_src += 1
        if self.n == len(self._trans_src):
            old = self._trans_src
            self._trans_src = np.zeros(grown(len(old), self.n + 1), np.int32)
            self._trans_src[: len(old)] = old
        self._trans_src[self.n] = p
        self.n += 1

    def unlinked(self, p: int, count: int, gone: bool) -> None:
        live = self._trans_src[: self.n]
        hits = np.flatnonzero(live == p)[:count]  # any `count` of p's entries: they are alike
        keep = np.ones(len(live), bool)
        keep[hits] = False
        kept = live[keep]
        self._trans_src[: len(kept)] = kept
        self.n -= count
        super().unlinked(p, count, gone)

    def renamed(self, old: int, new: int, source: bool) -> None:
        super().renamed(old, new, source)
        ts = self._trans_src[: self.n]
        ts[ts == old] = new

    def _pool(self) -> np.ndarray:
        # a node drawn in proportion to its outgoing count: a uniform linked transition
        return self._trans_src[: self.n]

    def used_nbytes(self) -> int:
        return (self.n_src + self.n) * 4

    def state(self) -> dict[str, np.ndarray]:
        return {"src_list": self.src_list[: self.n_src], "trans_src": self._trans_src[: self.n]}

    def restore(self, arrays: dict[str, np.ndarray], n: int, out: np.ndarray, index_capacity: int) -> None:
        super().restore(arrays, n, out, index_capacity)
        ts = arrays["trans_src"]
        if len(ts) != int(out.sum()):
            raise ValueError("array 'trans_src' does not hold one entry per linked transition")
        if len(ts) and (ts.min() < 0 or ts.max() >= n):
            raise ValueError("array 'trans_src' names nodes that do not exist")
        if not np.array_equal(np.bincount(ts, minlength=n)[:n], out):
            raise ValueError("array 'trans_src' does not match the edge counts")
        self._trans_src = np.zeros(index_capacity, np.int32)
        self._trans_src[: len(ts)] = ts
        self.n = len(ts)


SAMPLERS: dict[str, type[Sampler]] = {s.mode: s for s in (UniformNode, EdgeCount)}


def make_sampler(mode: str, node_capacity: int) -> Sampler:
    """The sampler of ``sampling`` mode ``mode`` (resolved: ``uniform-node`` or ``edge-count``)."""
    return SAMPLERS[mode](node_capacity)


# -- compiled: each a few numpy calls fewer per batch, which after an agent update (cold caches)
# -- cost more than the arithmetic


@numba.njit(cache=True)
def _slab_totals(src, start, deg, count):
    """Each source's ``sum_i T^C[s,i]`` over its slab, and the largest out-degree among them."""
    totals = np.empty(len(src), np.int64)
    width = 0
    for b in range(len(src)):
        s = src[b]
        t = 0
        for i in range(start[s], start[s] + deg[s]):
            t += count[i]
        totals[b] = t
        width = max(width, deg[s])
    return totals, width


@numba.njit(cache=True)
def _draw_edges(fn, state, pool, start, deg, count, size):
    """:meth:`Sampler.draw_edges` in one call: ``size`` sources uniform over ``pool``, then, unless
    every one has a single edge, one integer below each one's count total (in that order, as
    numpy draws them), and the slots. ``done`` is False when some total exceeds ``LIMIT``: the
    sources are drawn and nothing else, and ``totals`` are given for numpy to draw from."""
    src = np.empty(size, np.int64)
    for b in range(size):
        src[b] = pool[below(fn, state, len(pool))]
    totals, width = _slab_totals(src, start, deg, count)
    if width == 1:
        slots = np.empty(size, np.int64)
        for b in range(size):
            slots[b] = start[src[b]]
        return src, slots, totals, True
    for b in range(size):
        if totals[b] > LIMIT:
            return src, src, totals, False  # (the second: a placeholder the caller replaces)
    u = np.empty(size, np.int64)
    for b in range(size):
        u[b] = below(fn, state, totals[b])
    return src, _successors(src, start, deg, count, u), totals, True


@numba.njit(cache=True)
def _successors(src, start, deg, count, u):
    """The slot of each source's edge whose running sum of ``T^C`` first exceeds ``u``."""
    slots = np.empty(len(src), np.int64)
    for b in range(len(src)):
        s = src[b]
        acc, slot = 0, start[s]
        for i in range(start[s], start[s] + deg[s]):
            acc += count[i]
            if acc > u[b]:
                slot = i
                break
        slots[b] = slot
    return slots


@numba.njit(cache=True)
def link_source(src_list, trans_src, meta, p, first):
    """:meth:`Sampler.linked` of node ``p`` (``trans_src`` empty for uniform-node; the caller has
    made room in it for edge-count)."""
    if first:
        src_list[meta[0]] = p
        meta[0] += 1
    if len(trans_src):
        trans_src[meta[1]] = p
        meta[1] += 1


@numba.njit(cache=True)
def gather_batch(src, slots, nbr, w, action, reward, done):
    """``(w_s, T^A[s,s'], w_s', T^R[s,s'], d_s')`` for each drawn edge, as new float32 arrays."""
    B, d, A = len(src), w.shape[1], action.shape[1]
    s, a, s2 = np.empty((B, d), np.float32), np.empty((B, A), np.float32), np.empty((B, d), np.float32)
    r, dn = np.empty((B, 1), np.float32), np.empty((B, 1), np.float32)
    for b in range(B):
        i, slot = src[b], slots[b]
        j = nbr[slot]
        s[b] = w[i]
        s2[b] = w[j]
        a[b] = action[slot]
        r[b, 0] = reward[slot]
        dn[b, 0] = done[j]
    return s, a, s2, r, dn
