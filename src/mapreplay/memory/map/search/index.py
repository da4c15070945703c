"""The search cells of one map (:class:`CellIndex`): which node is in which cell, the cells'
centres and radii, and the calls the map makes when nodes are inserted, moved or removed; it also
keeps the map's node tree (:mod:`~mapreplay.memory.map.search.nodetree`), which searches a map
that is not reserved once it has :data:`TREE_FROM` nodes. The kernels, and why the search is
exact, are in :mod:`~mapreplay.memory.map.search.cells` and :mod:`~mapreplay.memory.map.search.tree`."""

from __future__ import annotations

import math

import numpy as np

from mapreplay.memory.base import grown
from mapreplay.memory.map.search.cells import MIN_SPLIT, cover, link, moved, nearest_cell, search_cells, split
from mapreplay.memory.map.search.nodetree import NEVER, POOR, SEARCHES, NodeTree
from mapreplay.memory.map.search.tree import tree_search
from mapreplay.memory.map.search.treeops import add_dirty, removed
from mapreplay.memory.map.search.treeops import moved as tree_moved

TREE_FROM = 1024  # nodes from which a map that is not reserved may be searched through its node tree
POOR_CELLS = 16  # a cell search prunes little when more than 1/16 of the cells stay open...
MIN_CELLS = 32  # ...in a map of this many cells at least (fewer are measured fast enough)

# stand-ins for the context table a map does not have (float32 or float16): the kernels take both
_NO_F32 = np.zeros((1, 1, 1), np.float32)
_NO_F16 = np.zeros((1, 1, 1), np.uint16)


class CellIndex:
    """The cells of one map, and the per-node links that list each cell's members.

    Per node: ``cell_of`` and ``nxt`` (the next member of its cell, -1 at the end), int32.
    Per cell: centres and radii of the K+1 blocks (float64; centres block-major, ``(K+1, cells,
    d)``, so the search's pass over every position centre reads one contiguous array), the
    first member, the member count and the moves since it was last measured; ``tree``, the node
    tree (derived, not saved)."""

    def __init__(self, blocks: int, dim: int, node_capacity: int, cell_capacity: int = 4):
        self.blocks, self.dim = blocks, dim
        self.cell_of = np.zeros(node_capacity, np.int32)
        self.nxt = np.full(node_capacity, -1, np.int32)
        self.meta = np.array([1, 0, -1], np.int64)  # cells in use, nodes, max_cells (-1: none)
        self.tree = NodeTree(dim, blocks, node_capacity)
        self._tree_from = TREE_FROM
        self.tree.watch(TREE_FROM)
        self._alloc_cells(cell_capacity)

    n_cells = property(lambda self: int(self.meta[0]), lambda self, v: self.meta.__setitem__(0, v))
    n = property(lambda self: int(self.meta[1]), lambda self, v: self.meta.__setitem__(1, v))

    @property
    def tree_from(self) -> int:
        """Nodes from which the node tree searches the map (tests lower it)."""
        return self._tree_from

    @tree_from.setter
    def tree_from(self, value: int) -> None:
        self._tree_from = value
        self.tree.watch(value if self.meta[2] < 0 else NEVER)

    @property
    def max_cells(self) -> int | None:
        """A map with a fixed byte budget (GWRReplay.reserve): at most this many cells (a full
        cell is then not split: the search stays exact, only slower), and no node tree."""
        return None if self.meta[2] < 0 else int(self.meta[2])

    def _alloc_cells(self, cap: int) -> None:
        k, grow = self.n_cells, hasattr(self, "centres")
        new: list[np.ndarray] = [np.zeros((self.blocks, cap, self.dim), np.float64),
                                 np.zeros((cap, self.blocks), np.float64), np.full(cap, -1, np.int32),
                                 np.zeros(cap, np.int32), np.zeros(cap, np.int32)]  # fmt: skip
        if grow:
            new[0][:, :k] = getattr(self, "centres")[:, :k]  # noqa: B009  (typed below)
            for arr, name in zip(new[1:], ("radii", "head", "count", "moves")):
                arr[:k] = getattr(self, name)[:k]
        self.centres, self.radii, self.head, self.count, self.moves = new

    @property
    def nbytes(self) -> int:
        arrays = (self.cell_of, self.nxt, self.centres, self.radii, self.head, self.count, self.moves)
        return sum(a.nbytes for a in arrays) + self.tree.nbytes

    def used_nbytes(self, n: int) -> int:
        per_cell = self.centres[:, 0].nbytes + self.radii[0].nbytes + 12
        return n * 8 + self.n_cells * per_cell + self.tree.used_nbytes(n)

    def grow_nodes(self, capacity: int) -> None:
        for name, fill in (("cell_of", 0), ("nxt", -1)):
            old = getattr(self, name)
            new = np.full(capacity, fill, np.int32)
            new[: len(old)] = old
            setattr(self, name, new)
        self.tree.grow_nodes(capacity)

    def reserve_cells(self, capacity: int) -> None:
        """Allocate exactly ``capacity`` cells (at least those in use) and make no more."""
        if capacity < self.n_cells:
            raise ValueError(f"cannot reserve {capacity} search cells: {self.n_cells} are in use")
        if capacity != len(self.head):
            self._alloc_cells(capacity)
        self.meta[2] = capacity
        self.tree.watch(NEVER)  # fixed bytes: no tree

    def _reserve_cell(self, splitting: int = -1, nodes: tuple = ()) -> int:
        """A cell for splitting cell ``splitting``: a new one; at :attr:`max_cells`, the cell
        with the fewest members (ties: the lowest), emptied into the cells whose position centres
        are nearest its members, if it has at most ``MIN_SPLIT // 4`` (else -1: no split)."""
        if self.max_cells is not None and self.n_cells >= self.max_cells:
            count = self.count[: self.n_cells].astype(np.int64)
            count[splitting] = np.iinfo(np.int64).max
            c = int(np.argmin(count))
            if count[c] > MIN_SPLIT // 4:
                return -1
            members = []
            j = int(self.head[c])
            while j >= 0:
                members.append(j)
                j = int(self.nxt[j])
            self.head[c], self.count[c] = -1, 0
            centres = self.centres[0, : self.n_cells]
            for j in members:
                d2 = ((centres - nodes[0][j].astype(np.float64)) ** 2).sum(axis=1)
                d2[c] = np.inf
                link(j, int(np.argmin(d2)), *nodes, self.centres, self.radii, self.head, self.nxt,
                     self.count, self.cell_of)  # fmt: skip
            return c
        if self.n_cells == len(self.head):
            self._alloc_cells(grown(len(self.head), self.n_cells + 1))
        self.n_cells += 1
        return self.n_cells - 1

    def arrays(self, w: np.ndarray, ctx: np.ndarray) -> tuple:
        """The node tables as the kernels take them: (w, ctx32, ctx16, half)."""
        if ctx.dtype == np.float16:
            return w, _NO_F32, ctx.view(np.uint16), True
        return w, ctx, _NO_F16, False

    def insert(self, j: int, c: int, nodes: tuple, alpha: np.ndarray, n: int) -> None:
        """Node j (already stored) joins cell c; a cell grown past its limit is split."""
        self.n = n
        tree = self.tree
        if tree.active:
            if tree.n_dirty == len(tree.dirty):
                tree.build(nodes, alpha, n - 1)  # (j is not in it yet: it joins the dirty list)
            add_dirty(j, *nodes, tree.A, tree.maxnorm, tree.spos, tree.dirty, tree.dkeys, tree.meta)
        link(j, c, *nodes, self.centres, self.radii, self.head, self.nxt, self.count, self.cell_of)
        if self.count[c] > max(MIN_SPLIT, math.isqrt(n) // 2) and (new := self._reserve_cell(c, nodes)) >= 0:
            split(c, new, *nodes, alpha, self.centres, self.radii, self.head, self.nxt, self.count,
                  self.cell_of)  # fmt: skip
            self.moves[c] = self.moves[new] = 0

    def moved(self, js: np.ndarray, nodes: tuple) -> None:
        """Nodes ``js`` moved: their cells' radii cover them again; a cell whose members have
        moved as often as it has members is re-measured; the tree's keys and boxes follow."""
        t = self.tree
        if t.active:
            tree_moved(js, *nodes, t.A, t.maxnorm, t.lo, t.hi, t.lstart, t.spos, t.keys, t.dkeys)
        moved(js, *nodes, self.centres, self.radii, self.head, self.nxt, self.count, self.moves,
              self.cell_of)  # fmt: skip

    def _relink(self, j: int, to: int) -> int:
        """What pointed at j (its cell's head, or the member before it) points at ``to``."""
        c = int(self.cell_of[j])
        prev, cur = -1, int(self.head[c])
        while cur != j:
            prev, cur = cur, int(self.nxt[cur])
        if prev < 0:
            self.head[c] = to
        else:
            self.nxt[prev] = to
        return c

    def remove(self, r: int, last: int) -> None:
        """Node r leaves its cell; the last node ``last`` then takes index r (swap-remove)."""
        self.count[self._relink(r, int(self.nxt[r]))] -= 1
        self.n = last
        t = self.tree
        if t.active:
            removed(r, last, t.snode, t.spos, t.dirty, t.dkeys, t.meta)
        if r != last:
            self.nxt[r], self.cell_of[r] = self.nxt[last], self._relink(last, r)

    def search(self, T: np.ndarray, nodes: tuple, alpha: np.ndarray) -> tuple[int, int, float, int]:
        """The two best nodes for the input ``T`` (float64), the best's distance, and the cell whose
        position centre is nearest the input (where a node inserted for it goes)."""
        t = self.tree
        if t.active:
            best = np.array([-1.0, -1.0, math.inf, math.inf])
            tree_search(T, *nodes, alpha, t.A, t.maxnorm, t.lo, t.hi, t.lstart, t.snode,
                        t.keys, t.dirty, t.dkeys, t.n_dirty, t.depth, best)  # fmt: skip
            b, s, dist = int(best[0]), int(best[1]), float(best[2])
        else:
            b, s, dist, opened = search_cells(T, *nodes, alpha, self.centres, self.radii, self.head, self.nxt,
                                              self.cell_of, self.n_cells, self.n)  # fmt: skip
            if self.n_cells >= MIN_CELLS:
                t.meta[SEARCHES] += 1
                t.meta[POOR] += opened > self.n_cells // POOR_CELLS
        return b, s, dist, int(nearest_cell(T, self.centres, self.n_cells))

    def keep_tree(self, nodes: tuple, alpha: np.ndarray) -> bool:
        """Build the node tree where it is due (:meth:`NodeTree.due`: in a map that is not reserved,
        from :data:`TREE_FROM` nodes, once its cells are seen to prune little; again at its dirty
        list's limit or, for projected keys, when the map has doubled); True if it was built."""
        t = self.tree
        if t.due(self.n):
            t.build(nodes, alpha, self.n)
            return True
        return False

    # -- persistence -------------------------------------------------------------------------
    def state(self, n: int) -> dict[str, np.ndarray]:
        k = self.n_cells
        arrays = {"cell_of": self.cell_of[:n], "cell_next": self.nxt[:n],
                  "cell_centres": self.centres[:, :k].transpose(1, 0, 2),  # (cell, block, dim) in files
                  "cell_radii": self.radii[:k], "cell_head": self.head[:k], "cell_count": self.count[:k],
                  "cell_moves": self.moves[:k],
                  "cell_capacity": np.array(len(self.head), np.int64)}  # fmt: skip
        return {key: a.copy() for key, a in arrays.items()}

    def restore(self, arrays: dict[str, np.ndarray], n: int, node_capacity: int) -> None:
        """Inverse of :meth:`state`; ``ValueError`` unless the cells hold every node exactly once
        and their radii cover their members."""
        k = len(arrays["cell_head"])
        cap = int(arrays["cell_capacity"])
        if not 1 <= k <= cap < 2**31:
            raise ValueError("the search cells' capacity does not fit their number")
        shapes = {"cell_of": (n,), "cell_next": (n,), "cell_head": (k,), "cell_count": (k,),
                  "cell_moves": (k,), "cell_centres": (k, self.blocks, self.dim),
                  "cell_radii": (k, self.blocks)}  # fmt: skip
        for key, shape in shapes.items():
            want = np.float64 if key in ("cell_centres", "cell_radii") else np.int32
            if arrays[key].shape != shape or arrays[key].dtype != want:
                raise ValueError(f"array {key!r} must have shape {shape} and dtype {np.dtype(want)}")
        if (arrays["cell_moves"] < 0).any():
            raise ValueError("search cells with a negative count of moves")
        self.cell_of = np.zeros(node_capacity, np.int32)
        self.nxt = np.full(node_capacity, -1, np.int32)
        self.cell_of[:n], self.nxt[:n] = arrays["cell_of"], arrays["cell_next"]
        self.n, self.tree = n, NodeTree(self.dim, self.blocks, node_capacity)  # derived: built when needed
        self.tree.watch(self._tree_from)
        self.n_cells = 0
        self._alloc_cells(cap)
        self.n_cells = k
        self.centres[:, :k] = arrays["cell_centres"].transpose(1, 0, 2)
        for name, key in (("radii", "cell_radii"), ("head", "cell_head"), ("count", "cell_count"),
                          ("moves", "cell_moves")):  # fmt: skip
            getattr(self, name)[:k] = arrays[key]
        self.check(n)

    def check(self, n: int) -> None:
        seen = np.zeros(n, np.int64)
        for c in range(self.n_cells):
            j, m = int(self.head[c]), 0
            while j >= 0:
                if j >= n or seen[j] or self.cell_of[j] != c:
                    raise ValueError(f"search cell {c} lists node {j} wrongly")
                seen[j] = 1
                m += 1
                j = int(self.nxt[j])
            if m != self.count[c]:
                raise ValueError(f"search cell {c} counts {self.count[c]} members, lists {m}")
        if not seen.all():
            raise ValueError("some nodes are in no search cell")
        radii = self.radii[: self.n_cells]
        finite = np.isfinite(self.centres[:, : self.n_cells]).all() and np.isfinite(radii).all()
        if not (finite and (radii >= 0).all()):
            raise ValueError("search cells with non-finite centres or radii, or negative radii")

    def covers(self, nodes: tuple, n: int) -> bool:
        """Every node lies within its cell's radii (the invariant that keeps the search exact)."""
        w, ctx32, ctx16, half = nodes
        radii = self.radii.copy()
        cover(np.arange(n), w, ctx32, ctx16, half, self.centres, radii, self.cell_of)
        return bool(np.array_equal(radii, self.radii))
