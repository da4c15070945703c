"""The node tree's state (:class:`NodeTree`): the key's kind, the directions of projected keys,
the tree's boxes and slots, and the dirty list. The kernels, and why the search through it is
exact, are in :mod:`~mapreplay.memory.map.search.tree`. Derived data: never saved, built when
the map first needs it (and after a load)."""

from __future__ import annotations

import math

import numpy as np

from mapreplay.memory.map.search.tree import LEAF, build, project_node, project_nodes

POSITION_KEYS = 8  # up to this d the key is the position itself; beyond, projected
COMPONENTS = 8  # k: a projected key's length
SAMPLE = 2000  # nodes the projection's directions are computed from
DIRTY_MIN = 256  # the dirty list's length at which the tree is built again, at least...


def dirty_limit(n: int) -> int:
    """...and at most 2048, about 4 sqrt(n) between: a search reads every dirty node, a build
    costs O(n log n), so the two balance near sqrt(n) (measured on the four tasks' streams)."""
    return min(2048, max(DIRTY_MIN, 4 * math.isqrt(max(n, 1))))


class NodeTree:
    """The tree of a map of ``dim``-vectors with ``blocks`` = K + 1 blocks; empty (``active``
    False) until :meth:`build` is first called.

    Per node: its slot ``snode`` and ``spos`` (int32 each) and, for projected keys, the key
    (``k`` float32); per leaf about 1/12 of a box of ``2 k`` float32 (two boxes per leaf, counting
    the inner tree nodes). At d = 4 that is 8 + at most 2 * 2 * 4 * 4 / 12 = 13.3 bytes a node."""

    def __init__(self, dim: int, blocks: int, node_capacity: int):
        self.dim, self.blocks = dim, blocks
        self.projected = dim > POSITION_KEYS
        self.k = min(COMPONENTS, dim * blocks) if self.projected else dim
        self.n_at = 0  # nodes when the directions were computed (0: never)
        self.n_at_build = 0  # nodes at the last build
        self.A = np.zeros((0, dim * blocks), np.float64)
        self.maxnorm = np.zeros(1, np.float64)
        self.depth = 0
        self.lo = self.hi = np.zeros((1, self.k), np.float32)
        self.lstart = np.zeros(2, np.int64)
        self.snode = np.zeros(0, np.int32)
        self.spos = np.zeros(0, np.int32)
        self.keys = np.zeros((0, self.k), np.float32)
        self.dirty = np.zeros(0, np.int64)
        self.dkeys = np.zeros((0, self.k), np.float32)
        self.meta = np.zeros(1, np.int64)  # the dirty list's length
        self.builds = 0
        self._capacity = node_capacity

    @property
    def active(self) -> bool:
        return len(self.spos) > 0

    @property
    def n_dirty(self) -> int:
        return int(self.meta[0])

    def _arrays(self) -> tuple[np.ndarray, ...]:
        return (self.A, self.maxnorm, self.lo, self.hi, self.lstart, self.snode, self.spos, self.keys,
                self.dirty, self.dkeys, self.meta)  # fmt: skip

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in self._arrays()) if self.active else 0

    def used_nbytes(self, n: int) -> int:
        """Bytes of the first ``n`` nodes' slots and keys and of everything per tree (the rest of
        :attr:`nbytes` is unused capacity)."""
        if not self.active:
            return 0
        fixed = sum(a.nbytes for a in self._arrays()) - self.snode.nbytes - self.spos.nbytes - self.keys.nbytes
        return fixed + n * (8 + self.keys.itemsize * self.k * self.projected)

    def grow_nodes(self, capacity: int) -> None:
        self._capacity = capacity
        if self.active:
            for name in ("snode", "spos"):
                old = getattr(self, name)
                new = np.full(capacity, -1, np.int32)
                new[: len(old)] = old
                setattr(self, name, new)
            if self.projected:
                keys = np.zeros((capacity, self.k), np.float32)
                keys[: len(self.keys)] = self.keys
                self.keys = keys

    def args(self) -> tuple:
        """What the kernels take, in their order: A, maxnorm, lo, hi, lstart, snode, spos, keys,
        dirty, dkeys, meta, depth."""
        return (*self._arrays(), self.depth)

    def needs_build(self, n: int) -> bool:
        """At the dirty list's limit (set at the last build), or the map has doubled since the
        projected keys' directions were computed."""
        return self.active and (self.n_dirty >= dirty_limit(self.n_at_build) or (self.projected and n >= 2 * self.n_at))

    def build(self, nodes: tuple, alpha: np.ndarray, n: int) -> None:
        """The tree over every node ``0..n-1`` (the directions too, if there are none or the map has
        doubled since they were computed: any orthonormal rows keep the search exact)."""
        w, ctx32, ctx16, half = nodes
        first = not self.active
        if first:
            self.spos = np.full(self._capacity, -1, np.int32)
            self.snode = np.full(self._capacity, -1, np.int32)
            if self.projected:
                self.keys = np.zeros((self._capacity, self.k), np.float32)
        fresh = self.projected and (first or n >= 2 * self.n_at)
        ids = np.arange(n, dtype=np.int64)
        if not self.projected:
            Y = w[:n].copy()  # (build reorders it)
        elif fresh:
            self.A = directions(nodes, alpha, n, self.k)
            self.maxnorm = np.zeros(1, np.float64)
            Y = np.zeros((n, self.k), np.float32)
            project_nodes(n, w, ctx32, ctx16, half, alpha, self.A, Y, self.maxnorm)
        else:  # the keys as they are: the tree's slots, then the dirty list
            Y = np.zeros((n, self.k), np.float32)
            slot = self.spos[:n]
            inside = slot >= 0
            Y[inside] = self.keys[slot[inside]]
            Y[~inside] = self.dkeys[-2 - slot[~inside]]
        if fresh or first:
            self.n_at = max(n, 1)
        self.depth = max(0, int(math.floor(math.log2(max(n, 1) / LEAF)))) if n >= LEAF else 0
        L = 1 << self.depth
        if self.lo.shape[0] != 2 * L - 1:
            self.lo = np.zeros((2 * L - 1, self.k), np.float32)
            self.hi = np.zeros((2 * L - 1, self.k), np.float32)
            self.lstart = np.zeros(L + 1, np.int64)
        size = dirty_limit(n) + 1  # one input adds one node at most before the next build
        if len(self.dirty) < size:
            self.dirty = np.zeros(size, np.int64)
            self.dkeys = np.zeros((size, self.k), np.float32)
        self.meta[0] = 0
        self.n_at_build = n
        build(ids, Y, self.depth, self.lo, self.hi, self.lstart, self.snode, self.spos, self.keys, self.projected)
        self.builds += 1

    def check(self, nodes: tuple, alpha: np.ndarray, n: int) -> bool:
        """Every node ``0..n-1`` once in a slot (its key what it should be, inside every box on its
        leaf's path) or in the dirty list, and ``maxnorm`` covers every projected node."""
        if not self.active:
            return True
        w = nodes[0]
        seen = np.zeros(n, np.int64)
        L = 1 << self.depth
        for leaf in range(L):
            for s in range(int(self.lstart[leaf]), int(self.lstart[leaf + 1])):
                j = int(self.snode[s])
                if j < 0:
                    continue
                if j >= n or self.spos[j] != s:
                    return False
                seen[j] += 1
                key = self._key(nodes, alpha, j, self.keys[s] if self.projected else None)
                if key is None:
                    return False
                t = L - 1 + leaf
                while True:
                    if (key < self.lo[t]).any() or (key > self.hi[t]).any():
                        return False
                    if t == 0:
                        break
                    t = (t - 1) // 2
        for m in range(self.n_dirty):
            j = int(self.dirty[m])
            if j >= n or self.spos[j] != -2 - m:
                return False
            seen[j] += 1
            if self._key(nodes, alpha, j, self.dkeys[m] if self.projected else None) is None:
                return False
        return bool((seen == 1).all())

    def _key(self, nodes: tuple, alpha: np.ndarray, j: int, stored: np.ndarray | None) -> np.ndarray | None:
        """Node j's key as it should be (None if the stored one differs, or ``maxnorm`` misses it)."""
        if not self.projected:
            return nodes[0][j]
        want = np.zeros(self.k, np.float32)
        norm = project_node(j, *nodes, alpha, self.A, want)
        if stored is None or not np.array_equal(stored, want) or norm > self.maxnorm[0]:
            return None
        return want


def directions(nodes: tuple, alpha: np.ndarray, n: int, k: int) -> np.ndarray:
    """``k`` orthonormal rows (float64): the top principal directions of the weighted values
    ``z_j`` of an evenly spaced sample of at most :data:`SAMPLE` nodes (no random state)."""
    w, ctx32, ctx16, half = nodes
    pick = np.arange(0, n, max(1, -(-n // SAMPLE)))
    blocks = [w[pick].astype(np.float64)]
    ctx = ctx16.view(np.float16) if half else ctx32
    for b in range(1, len(alpha)):
        blocks.append(ctx[pick, b - 1].astype(np.float64))
    Z = np.concatenate([alpha[b] * blocks[b] for b in range(len(alpha))], axis=1)
    Z -= Z.mean(axis=0)
    _, vecs = np.linalg.eigh(Z.T @ Z)  # orthonormal columns, ascending eigenvalues
    return np.ascontiguousarray(vecs[:, ::-1][:, :k].T)
