"""The node tree's state (:class:`NodeTree`): the key's kind, the directions of projected keys,
the boxes, slots and bytes of the tree, the dirty list, and when to build it. The kernels, and
why the search through it is exact, are in :mod:`~mapreplay.memory.map.search.tree` and
:mod:`~mapreplay.memory.map.search.treeops`. Derived data: never saved; a map builds it once its
cells are seen to prune little (and a loaded map, when it sees that again)."""

from __future__ import annotations

import math

import numpy as np

from mapreplay.memory.map.search.tree import key_of
from mapreplay.memory.map.search.treeops import LEAF, LEAF_PROJECTED, build, kept_keys, keys_of

POSITION_KEYS = 8  # up to this d a key is made of its blocks themselves; beyond, projected
COMPONENTS = 8  # a projected block's coordinates in a key
KEY_BLOCKS = 2  # the blocks in a key: the position and the first context
SAMPLE = 2000  # nodes the projection's directions are computed from
NEVER = 2**62
# meta's entries: dirty nodes; the dirty list's length at which the tree is built again; the
# nodes at which it is (projected keys: the map has doubled); cell searches and poor ones seen
DIRTY, DIRTY_AT, NODES_AT, SEARCHES, POOR = range(5)
WINDOW = 256  # cell searches between two looks at whether the cells prune little
POOR_SHARE = 8  # ...they do when more than 1/8 of those opened more than 1/16 of the cells


def dirty_limit(n: int) -> int:
    """The dirty list's length that makes the tree be built again: 6 sqrt(n), from 256 to 2048
    (a search reads every dirty node, contiguously; a build costs O(n log n))."""
    return min(2048, max(256, 6 * math.isqrt(max(n, 1))))


class NodeTree:
    """The node tree of a map of ``dim``-vectors with ``blocks`` = K + 1 blocks; empty (``active``
    False) until :meth:`build` is first called.

    Per node: its slot, both ways (``snode``, ``spos``: int32 each) and, for projected keys, the key
    (``k`` float32); per leaf of 24 to 47 nodes (12 to 23 for projected keys: their slots are read
    from contiguous keys, a smaller leaf reads fewer), two boxes of ``2 k`` float32 (its own and,
    on average, an inner one). At d = 4 (keys of 8 coordinates): 8 bytes, at most 2 * 64 / 24 = 5.3
    bytes of boxes, and the dirty list's (``6 sqrt(n)`` entries of 36 bytes): under the position's
    own 16 bytes a node from a few thousand nodes on."""

    def __init__(self, dim: int, blocks: int, node_capacity: int):
        self.dim, self.blocks = dim, blocks
        self.projected = dim > POSITION_KEYS
        self.B = min(KEY_BLOCKS, blocks)  # the blocks in a key
        self.kc = min(COMPONENTS, dim) if self.projected else dim  # a block's coordinates in a key
        self.k = self.B * self.kc
        self.leaf = LEAF_PROJECTED if self.projected else LEAF  # nodes a leaf holds at least, when built
        self.n_at = 0  # nodes when the directions were computed (0: never)
        self.n_built = 0  # nodes at the last build
        # the projections (B, kc, dim) come with the first build: none until then (a map of 65,536-d
        # states would hold 8 MB of zeros for a tree it may never build)
        self.A = np.zeros((self.B, 0, dim), np.float64)
        self.maxnorm = np.zeros(self.B, np.float64)
        self.depth = 0
        self.lo = self.hi = np.zeros((1, self.k), np.float32)
        self.lstart = np.zeros(2, np.int64)
        self.snode = np.zeros(0, np.int32)
        self.spos = np.zeros(0, np.int32)
        self.keys = np.zeros((self.B, 0, self.kc), np.float32)  # block-major: keys[b, slot]
        self.dirty = np.zeros(0, np.int32)
        self.dkeys = np.zeros((0, self.k), np.float32)
        self.meta = np.array([0, NEVER, NEVER, 0, 0], np.int64)
        self.builds = 0
        self._capacity = node_capacity

    @property
    def active(self) -> bool:
        return len(self.spos) > 0

    @property
    def n_dirty(self) -> int:
        return int(self.meta[DIRTY])

    def _arrays(self) -> tuple[np.ndarray, ...]:
        return (self.A, self.maxnorm, self.lo, self.hi, self.lstart, self.snode, self.spos, self.keys,
                self.dirty, self.dkeys, self.meta)  # fmt: skip

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in self._arrays()) if self.active else 0

    def used_nbytes(self, n: int) -> int:
        """Bytes of the first ``n`` nodes' slots and keys, and of everything per tree (the rest of
        :attr:`nbytes` is unused capacity)."""
        if not self.active:
            return 0
        per_node = self.snode.nbytes + self.spos.nbytes + self.keys.nbytes
        fixed = sum(a.nbytes for a in self._arrays()) - per_node
        return fixed + n * (8 + 4 * self.k * self.projected)

    def grow_nodes(self, capacity: int) -> None:
        self._capacity = capacity
        if self.active:
            for name in ("snode", "spos"):
                old = getattr(self, name)
                new = np.full(capacity, -1, np.int32)
                new[: len(old)] = old
                setattr(self, name, new)
            if self.projected:
                keys = np.zeros((self.B, capacity, self.kc), np.float32)
                keys[:, : self.keys.shape[1]] = self.keys
                self.keys = keys

    def args(self) -> tuple:
        """What the kernels take, in order: A, maxnorm, lo, hi, lstart, snode, spos, keys, dirty, dkeys,
        meta, depth."""
        return (*self._arrays(), self.depth)

    def watch(self, nodes_from: int) -> None:
        """An empty tree: the map looks at how its cells prune once it has ``nodes_from`` nodes."""
        if not self.active:
            self.meta[NODES_AT], self.meta[SEARCHES], self.meta[POOR] = nodes_from, 0, 0

    def due(self, n: int) -> bool:
        """Whether :meth:`build` should run now (an empty tree: the window of cell searches is
        full, and more than a share of them pruned little; its counts start again)."""
        meta = self.meta
        if self.active:
            return bool(meta[DIRTY] >= meta[DIRTY_AT] or n >= meta[NODES_AT])
        if n < meta[NODES_AT] or meta[SEARCHES] < WINDOW:
            return False
        poor = meta[POOR] * POOR_SHARE > meta[SEARCHES]
        meta[SEARCHES], meta[POOR] = 0, 0
        return bool(poor)

    def build(self, nodes: tuple, alpha: np.ndarray, n: int) -> None:
        """The tree over every node ``0..n-1`` (with new directions for projected keys, if there are
        none or the map has doubled since: any orthonormal rows keep the search exact)."""
        w, ctx32, ctx16, half = nodes
        first = not self.active
        if first:
            self.spos = np.full(self._capacity, -1, np.int32)
            self.snode = np.full(self._capacity, -1, np.int32)
            if self.projected:
                self.keys = np.zeros((self.B, self._capacity, self.kc), np.float32)
        ids = np.arange(n, dtype=np.int64)
        if not self.projected:
            Y = np.zeros((n, self.k), np.float32)  # (build reorders it)
            keys_of(n, w, ctx32, ctx16, half, self.A, self.maxnorm, Y)
        elif first or n >= 2 * self.n_at:
            self.A = directions(nodes, n, self.B, self.kc)
            self.maxnorm = np.zeros(self.B, np.float64)
            Y = np.zeros((n, self.k), np.float32)
            keys_of(n, w, ctx32, ctx16, half, self.A, self.maxnorm, Y)
            self.n_at = max(n, 1)
        else:  # the keys as they are: the tree's slots, then the dirty list (one compiled pass)
            Y = np.zeros((n, self.k), np.float32)
            kept_keys(n, self.spos, self.keys, self.dkeys, Y)
        self.depth = int(math.floor(math.log2(n / self.leaf))) if n >= 2 * self.leaf else 0
        L = 1 << self.depth
        if self.lo.shape[0] != 2 * L - 1:
            self.lo = np.zeros((2 * L - 1, self.k), np.float32)
            self.hi = np.zeros((2 * L - 1, self.k), np.float32)
            self.lstart = np.zeros(L + 1, np.int64)
        size = dirty_limit(n) + 1  # one input adds one node at most before the next build
        if len(self.dirty) < size:
            self.dirty = np.zeros(size, np.int32)
            self.dkeys = np.zeros((size, self.k), np.float32)
        self.meta[:] = 0, dirty_limit(n), 2 * self.n_at if self.projected else NEVER, 0, 0
        self.n_built = n
        weight = np.repeat(alpha[: self.B], self.kc)  # a coordinate's width counts times its block's alpha
        build(ids, Y, self.depth, weight, self.lo, self.hi, self.lstart, self.snode, self.spos, self.keys)
        self.builds += 1

    def check(self, nodes: tuple, alpha: np.ndarray, n: int) -> bool:
        """Every node ``0..n-1`` once in a slot (its key what it should be and inside every box on
        its leaf's path) or in the dirty list (its key's copy what it should be), and ``maxnorm``
        covers every projected key."""
        if not self.active:
            return True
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
                key = self._key(nodes, alpha, j, self.keys[:, s].reshape(-1) if self.projected else None)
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
            if self._key(nodes, alpha, j, self.dkeys[m]) is None:
                return False
        return bool((seen == 1).all())

    def _key(self, nodes: tuple, alpha: np.ndarray, j: int, stored: np.ndarray | None) -> np.ndarray | None:
        """Node j's key as it should be (None if the stored copy differs, or ``maxnorm`` misses it)."""
        want = np.zeros(self.k, np.float32)
        norm = self.maxnorm.copy()
        key_of(j, *nodes, self.A, norm, want)
        if (norm > self.maxnorm).any() or (stored is not None and not np.array_equal(stored, want)):
            return None
        return want


def directions(nodes: tuple, n: int, B: int, k: int) -> np.ndarray:
    """For each of the first ``B`` blocks, ``k`` orthonormal rows (float64): the top principal
    directions of that block's values in an evenly spaced sample of at most :data:`SAMPLE` nodes
    (no random state)."""
    w, ctx32, ctx16, half = nodes
    pick = np.arange(0, n, max(1, -(-n // SAMPLE)))
    ctx = ctx16.view(np.float16) if half else ctx32
    out = np.zeros((B, k, w.shape[1]))
    for b in range(B):
        X = (w[pick] if b == 0 else ctx[pick, b - 1]).astype(np.float64)
        X -= X.mean(axis=0)
        _, vecs = np.linalg.eigh(X.T @ X)  # orthonormal columns, ascending eigenvalues
        out[b] = vecs[:, ::-1][:, :k].T
    return out
