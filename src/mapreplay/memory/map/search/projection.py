"""The projection pass's state (:class:`Projection`): the orthonormal directions, the nodes'
projected rows sorted into a grid, and the nodes changed since. The kernels, and why the pass is
exact, are in :mod:`~mapreplay.memory.map.search.scan`."""

from __future__ import annotations

import numpy as np

from mapreplay.memory.map.search.scan import (
    COMPONENTS,
    DIRTY_MAX,
    components,
    grid_cell,
    layout,
    mark_dirty,
    project_rows,
    sort_rows,
)


class Projection:
    """``P``, the snapshot of the nodes' projections ``P w_j`` on its grid, and the dirty list,
    kept up to date by the cell index where positions change. Empty until the search first
    needs the fallback.

    Per node: the snapshot's row (``k`` float32), node id (int32) and the node's slot (int32),
    and a dirty flag (1 byte); per grid cell, where its run starts (int64)."""

    def __init__(self, dim: int, node_capacity: int):
        self.dim, self.n_at = dim, 0  # n_at: the nodes P was computed from (0: none yet)
        self.P = np.zeros((0, dim), np.float64)
        self.maxnorm = np.zeros(1, np.float64)
        self.geo, self.shape = np.array([0.0, 0.0, 1.0]), np.array([1, 1], np.int64)
        self.cstart = np.zeros(3, np.int64)
        self.snode = np.zeros(0, np.int32)
        self.srows = np.zeros((0, 0), np.float32)
        self.spos = np.zeros(0, np.int32)
        self.is_dirty = np.zeros(0, np.uint8)
        self.dirty, self.drows = np.zeros(0, np.int64), np.zeros((0, 0), np.float32)
        self.n_dirty, self.n = 0, 0
        self._capacity = node_capacity

    @property
    def active(self) -> bool:
        return self.n_at > 0

    def _arrays(self) -> tuple[np.ndarray, ...]:
        return (self.P, self.maxnorm, self.cstart, self.snode, self.srows, self.spos, self.is_dirty,
                self.dirty, self.drows)  # fmt: skip

    @property
    def nbytes(self) -> int:
        if not self.active:
            return 0
        return sum(a.nbytes for a in self._arrays()) + self.geo.nbytes + self.shape.nbytes

    def used_nbytes(self, n: int) -> int:
        if not self.active:
            return 0
        k = self.srows.shape[1]
        fixed = self.P.nbytes + self.maxnorm.nbytes + self.cstart.nbytes + self.geo.nbytes + self.shape.nbytes
        return fixed + self.dirty.nbytes + self.drows.nbytes + n * (4 * k + 4 + 4 + 1)

    def grow_nodes(self, capacity: int) -> None:
        self._capacity = capacity
        if self.active:
            for name, fill in (("snode", -1), ("spos", -1), ("is_dirty", 0)):
                old = getattr(self, name)
                new = np.full(capacity, fill, old.dtype)
                new[: len(old)] = old
                setattr(self, name, new)
            srows = np.zeros((capacity, self.srows.shape[1]), np.float32)
            srows[: len(self.srows)] = self.srows
            self.srows = srows

    def refresh(self, w: np.ndarray, n: int) -> None:
        """Compute ``P`` if there is none or the map has doubled since, then every node's
        projection (O(n k d)), the grid and the snapshot."""
        if self.active and n < 2 * self.n_at:
            return
        k = min(COMPONENTS, self.dim)
        self.P = components(w, n, k)
        self.maxnorm = np.zeros(1, np.float64)
        self.n_at, self.n = max(n, 1), n
        rows = np.zeros((n, k), np.float32)
        project_rows(np.arange(n), w, self.P, rows, self.maxnorm)
        self.geo, self.shape = layout(rows, n)
        cap = self._capacity
        self.snode, self.spos = np.full(cap, -1, np.int32), np.full(cap, -1, np.int32)
        self.srows, self.is_dirty = np.zeros((cap, k), np.float32), np.zeros(cap, np.uint8)
        self.dirty, self.n_dirty = np.zeros(DIRTY_MAX + 64, np.int64), 0
        self.drows = np.zeros((DIRTY_MAX + 64, k), np.float32)
        self.cstart = np.zeros(int(self.shape.prod()) + 2, np.int64)
        sort_rows(np.arange(n), rows, self.geo, self.shape, self.cstart, self.snode, self.srows, self.spos)

    def rebuild(self, w: np.ndarray) -> None:
        """The snapshot again, from its live rows and the dirty nodes' rows."""
        n = self.n
        used = int(self.cstart[-1])
        live = np.flatnonzero(self.snode[:used] >= 0)
        dirty = self.dirty[: self.n_dirty].copy()
        nodes = np.concatenate([self.snode[live].astype(np.int64), dirty])
        rows = np.concatenate([self.srows[live], self.drows[: self.n_dirty]])
        if len(nodes) != n:
            raise RuntimeError(f"projection snapshot out of step: {len(nodes)} rows for {n} nodes")
        self.is_dirty[dirty] = 0
        self.n_dirty = 0
        self.snode[:] = -1
        sort_rows(nodes, rows, self.geo, self.shape, self.cstart, self.snode, self.srows, self.spos)

    def changed(self, js: np.ndarray, w: np.ndarray, n: int) -> None:
        """Nodes ``js`` moved or are new (the map now holds ``n``)."""
        if not self.n_at:
            return
        js = np.asarray(js, np.int64)
        if self.n_dirty + len(js) > len(self.dirty):  # (before n counts a new node)
            if self.n_dirty:
                self.rebuild(w)
            if len(js) > len(self.dirty):
                self.dirty = np.zeros(len(js) + DIRTY_MAX, np.int64)
                self.drows = np.zeros((len(self.dirty), self.srows.shape[1]), np.float32)
        self.n = n
        self.n_dirty = mark_dirty(js, w, self.P, self.maxnorm, self.snode, self.spos, self.is_dirty,
                                  self.dirty, self.drows, self.n_dirty)  # fmt: skip
        if self.n_dirty >= DIRTY_MAX:
            self.rebuild(w)

    def removed(self, r: int, last: int) -> None:
        """Node r is gone, and the last node ``last`` takes index r (swap-remove: its position,
        hence its projection, moves with it)."""
        if not self.n_at:
            return
        self._forget(r)
        if r != last:
            if self.is_dirty[last]:
                self.dirty[int(np.flatnonzero(self.dirty[: self.n_dirty] == last)[0])] = r
                self.is_dirty[last], self.is_dirty[r] = 0, 1
            else:
                s = int(self.spos[last])
                self.snode[s], self.spos[r], self.spos[last] = r, s, -1
        self.n = last

    def _forget(self, j: int) -> None:
        if self.is_dirty[j]:
            m, last = int(np.flatnonzero(self.dirty[: self.n_dirty] == j)[0]), self.n_dirty - 1
            self.dirty[m], self.drows[m] = self.dirty[last], self.drows[last]
            self.n_dirty -= 1
            self.is_dirty[j] = 0
        else:
            self.snode[self.spos[j]] = -1
            self.spos[j] = -1

    def search_args(self) -> tuple:
        """What :func:`scan` takes after the node tables and alpha."""
        return (self.P, self.maxnorm[0], self.geo, self.shape, self.cstart, self.snode, self.srows,
                self.dirty, self.drows, self.n_dirty)  # fmt: skip

    def check(self, w: np.ndarray, n: int) -> bool:
        """Every node is once in the snapshot (its row what :func:`project_rows` computes from
        its position, in the grid cell of that row) or in the dirty list, and ``maxnorm`` covers
        every node's ``||w_j||``."""
        if not self.active:
            return True
        k = self.srows.shape[1]
        want, norm = np.zeros((n, k), np.float32), np.zeros(1, np.float64)
        project_rows(np.arange(n), w, self.P, want, norm)
        seen = np.zeros(n, np.int64)
        G = int(self.shape.prod())
        for g in range(G + 1):
            for s in range(int(self.cstart[g]), int(self.cstart[g + 1])):
                j = int(self.snode[s])
                if j < 0:
                    continue
                cell = grid_cell(float(self.srows[s, 0]), float(self.srows[s, 1]), self.geo, self.shape)
                if j >= n or self.spos[j] != s or cell != g:
                    return False
                if not np.array_equal(self.srows[s], want[j]):
                    return False
                seen[j] += 1
        dirty = self.dirty[: self.n_dirty]
        seen[dirty[dirty < n]] += 1
        flags_ok = np.array_equal(np.flatnonzero(self.is_dirty[:n]), np.sort(dirty))
        if not (flags_ok and (dirty < n).all() and np.array_equal(self.drows[: self.n_dirty], want[dirty])):
            return False
        return bool((seen == 1).all() and flags_ok and norm[0] <= self.maxnorm[0])
