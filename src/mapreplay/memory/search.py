"""The exact best-matching-unit search of the map: cells with stored radii, compiled with numba.

The Gamma-GWR distance of node ``j`` to an input ``T = (x, C_1..C_K)`` is a weighted sum of the
distances of its K+1 blocks, ``dist_j = sum_k alpha_k ||T_k - v_{j,k}||`` with ``v_{j,0} = w_j``
and ``v_{j,k} = c_{j,k}``. The nodes are partitioned into cells; a cell stores, per block, a
centre ``m_{c,k}`` and a radius ``r_{c,k}`` with ``||v_{j,k} - m_{c,k}|| <= r_{c,k}`` for every
member ``j``. By the triangle inequality, per block,

    dist_j >= lb_c = sum_k alpha_k max(0, ||T_k - m_{c,k}|| - r_{c,k})   for every j in c,

so the search measures first the cell of lowest bound (of those with the same bound, the one
whose position centre is nearest the input), then every cell whose bound does not exceed the
current second-best distance, and skips the others whole: a skipped node's distance is strictly
larger than the second best, so it is neither of the two best, ties included (ties go to the
lower index, as brute force's; the order nodes are measured in changes neither). Inside a cell a
node's distance is summed block by block and abandoned once the partial sum exceeds the second
best (each block adds a non-negative term, so a partial sum never exceeds the whole). Distances
are computed in float64 from the stored float32 (or float16) values; bounds are widened by a
relative 1e-9, far above float64's error.

Why it stays exact while nodes move: every node that moves (the BMU and its neighbours, each
update) has its block distances to its cell's centre measured again and the cell's radii raised
to cover them; radii never shrink except when a cell is re-measured from its members. A cell
whose members have moved as many times as it has members is re-measured (centres = means, radii
exact), so bounds stay tight at O(1) amortised cost per move; a cell that outgrows
``sqrt(N) / 2`` members (at least 32) is split in two around its two farthest members.

Cost: one pass over the cells' centres (a few sqrt(N) of them, the position block of each) and the
members of the few cells the bound cannot rule out, instead of a pass over all N positions (where
more than a sixty-fourth of the cells stay open, :mod:`~mapreplay.memory.projection`'s node bound
instead).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mapreplay.memory.base import grown
from mapreplay.memory.distance import _block, _pair_dist, _visit
from mapreplay.memory.projection import MIN_CELLS, Projection, scan

_WIDEN = 1e-9  # relative widening of radii and narrowing of bounds (float64 error is ~1e-16)
# the projection pass instead of the cells once more than 1/64 of the cells stay open: on
# HalfCheetah's 62k-node map (a_T .55) the pass is cheaper whenever the cells open more than a
# percent or two (1/16: 342 us a search, 1/32: 190, 1/64: 168, always: 184); on maps the cells
# prune well few cells open and the pass is never taken (measured with the linear pass, before
# the grid of projection.py, which is cheaper still: not re-tuned since)
OPEN_SHARE = 64
# ...but the projections (41 bytes a node) are only made once more than 1/16 stay open: on the
# benchmark's random walk a few searches open more than 1/64, and the pass would cost bytes there
# for nothing
PROJECT_SHARE = 16
MIN_SPLIT = 32  # small cells: a visit reads its members' rows scattered over the tables, a miss each


@numba.njit(cache=True)
def _cell_bound(T, centres, radii, alpha, c, first_block):
    """sum over blocks k >= first_block of alpha_k max(0, ||T_k - m_{c,k}|| - r_{c,k})."""
    K1, d = T.shape
    bound = 0.0
    for k in range(first_block, K1 if first_block else 1):
        s = 0.0
        for i in range(d):
            diff = T[k, i] - centres[k, c, i]
            s += diff * diff
        e = math.sqrt(s)
        if e > radii[c, k]:
            bound += alpha[k] * (e - radii[c, k])
    return bound


@numba.njit(cache=True)
def search_cells(T, w, ctx32, ctx16, half, alpha, centres, radii, head, nxt, n_cells, grid, n):
    """See the module docstring. Returns (b, s, dist_b, the cell whose position centre is nearest
    the input: a new node for it joins that cell, how many cells stayed open after the first).
    Every cell's position bound (d operations a cell); the cell of lowest bound is measured, of
    equal bounds the one whose centre is nearest (on HalfCheetah's states many cells' bounds are
    0, and the lowest-indexed of them, taken before, left a second best 3.7 times the final one:
    the pass then measured 506 nodes a search instead of 72); then the
    cells whose bound does not exceed the second best, in order of bound, until one exceeds it
    (it only falls), each measured unless its context blocks' bound added exceeds it too."""
    K1, d = T.shape
    lb0 = np.empty(n_cells)
    nearest, nearest_e = 0, math.inf
    first, first_lb, first_e = 0, math.inf, math.inf
    for c in range(n_cells):
        s = 0.0
        for i in range(d):
            diff = T[0, i] - centres[0, c, i]
            s += diff * diff
        e = math.sqrt(s)
        if e < nearest_e:  # the cell whose position centre is nearest: where a new node goes
            nearest, nearest_e = c, e
        lb0[c] = alpha[0] * (e - radii[c, 0]) * (1.0 - _WIDEN) if e > radii[c, 0] else 0.0
        if lb0[c] < first_lb or (lb0[c] == first_lb and e < first_e):
            first, first_lb, first_e = c, lb0[c], e  # the lowest bound, then the nearest centre
    best = np.array([-1.0, -1.0, math.inf, math.inf])
    _visit(first, T, w, ctx32, ctx16, half, alpha, head, nxt, best)
    # then the cells whose bound does not exceed that second best, in order (few: sort only them)
    todo = np.empty(n_cells, np.int64)
    m = 0
    for c in range(n_cells):
        if c != first and lb0[c] <= best[3]:
            todo[m] = c
            m += 1
    if m > n_cells // OPEN_SHARE and grid[0].shape[0]:  # the cells prune little: projections instead
        P, maxnorm, geo, shape, cstart, snode, srows, dirty, drows, n_dirty = grid
        scan(T, w, ctx32, ctx16, half, alpha, P, maxnorm, geo, shape, cstart, snode, srows, dirty, drows,
             n_dirty, n, best)  # fmt: skip
        return int(best[0]), int(best[1]), best[2], nearest, m
    for c in todo[:m][np.argsort(lb0[todo[:m]])]:
        if lb0[c] > best[3]:
            break  # the second best only falls: every later cell's bound is at least as large
        if K1 > 1:
            lb = (lb0[c] / (1.0 - _WIDEN) + _cell_bound(T, centres, radii, alpha, c, 1)) * (1.0 - _WIDEN)
            if lb > best[3]:
                continue
        _visit(c, T, w, ctx32, ctx16, half, alpha, head, nxt, best)
    return int(best[0]), int(best[1]), best[2], nearest, m


@numba.njit(cache=True)
def cover(js, w, ctx32, ctx16, half, centres, radii, cell_of):
    """Raise the radii of the cells of nodes ``js`` so that they cover the nodes as they are."""
    for j in js:
        _cover_one(j, cell_of[j], w, ctx32, ctx16, half, centres, radii)


@numba.njit(cache=True, inline="always")
def _cover_one(j, c, w, ctx32, ctx16, half, centres, radii):
    """Raise cell c's radius of each block to node j's distance to its centre (widened)."""
    K1, d = centres.shape[0], centres.shape[2]
    for k in range(K1):
        s = 0.0
        for i in range(d):
            diff = _block(w, ctx32, ctx16, half, j, k, i) - centres[k, c, i]
            s += diff * diff
        e = math.sqrt(s) * (1.0 + _WIDEN) + 1e-300
        if e > radii[c, k]:
            radii[c, k] = e


@numba.njit(cache=True)
def remeasure(c, w, ctx32, ctx16, half, centres, radii, head, nxt, count):
    """Centres of cell c = its members' means, radii exact (then widened)."""
    K1, d = centres.shape[0], centres.shape[2]
    if count[c] == 0:
        return
    centres[:, c] = 0.0
    j = head[c]
    while j >= 0:
        for k in range(K1):
            for i in range(d):
                centres[k, c, i] += _block(w, ctx32, ctx16, half, j, k, i)
        j = nxt[j]
    centres[:, c] /= count[c]
    radii[c] = 0.0
    j = head[c]
    while j >= 0:
        _cover_one(j, c, w, ctx32, ctx16, half, centres, radii)
        j = nxt[j]


@numba.njit(cache=True)
def moved(js, w, ctx32, ctx16, half, centres, radii, head, nxt, count, moves, cell_of):
    """Nodes ``js`` moved: their cells' radii cover them again, and a cell whose members have
    moved as often as it has members (at least 8) is re-measured."""
    cover(js, w, ctx32, ctx16, half, centres, radii, cell_of)
    for j in js:
        c = cell_of[j]
        moves[c] += 1
        if moves[c] >= max(count[c], 8):
            remeasure(c, w, ctx32, ctx16, half, centres, radii, head, nxt, count)
            moves[c] = 0


@numba.njit(cache=True)
def link(j, c, w, ctx32, ctx16, half, centres, radii, head, nxt, count, cell_of):
    """Node j joins cell c (an empty cell is centred on it) and the radii cover it."""
    K1, d = centres.shape[0], centres.shape[2]
    if count[c] == 0:
        for k in range(K1):
            for i in range(d):
                centres[k, c, i] = _block(w, ctx32, ctx16, half, j, k, i)
        radii[c] = 0.0
    nxt[j] = head[c]
    head[c] = j
    count[c] += 1
    cell_of[j] = c
    cover(np.array([j]), w, ctx32, ctx16, half, centres, radii, cell_of)


@numba.njit(cache=True)
def split(c, new, w, ctx32, ctx16, half, alpha, centres, radii, head, nxt, count, cell_of):
    """Split cell c in two around two far-apart members (``a``, the member farthest from the
    centre, and ``b``, the member farthest from ``a``): the members nearer ``b`` go to the empty
    cell ``new``. Both cells are then re-measured."""
    members = np.empty(count[c], np.int64)
    j, m = head[c], 0
    while j >= 0:
        members[m] = j
        m += 1
        j = nxt[j]
    K1, d = centres.shape[0], centres.shape[2]
    # seed a: the member farthest from the centre; seed b: the member farthest from a
    a, far = members[0], -1.0
    for j in members:
        s = 0.0
        for k in range(K1):
            e = 0.0
            for i in range(d):
                diff = _block(w, ctx32, ctx16, half, j, k, i) - centres[k, c, i]
                e += diff * diff
            s += alpha[k] * math.sqrt(e)
        if s > far:
            a, far = j, s
    b, far = a, -1.0
    for j in members:
        s = _pair_dist(w, ctx32, ctx16, half, alpha, j, a)
        if s > far:
            b, far = j, s
    head[c], head[new], count[c], count[new] = -1, -1, 0, 0
    for j in members[::-1]:  # lists keep ascending index order
        to = new if _pair_dist(w, ctx32, ctx16, half, alpha, j, b) < _pair_dist(
            w, ctx32, ctx16, half, alpha, j, a
        ) else c
        nxt[j] = head[to]
        head[to] = j
        count[to] += 1
        cell_of[j] = to
    remeasure(c, w, ctx32, ctx16, half, centres, radii, head, nxt, count)
    remeasure(new, w, ctx32, ctx16, half, centres, radii, head, nxt, count)


class CellIndex:
    """The cells of one map, and the per-node links that list each cell's members.

    Per node: ``cell_of`` and ``nxt`` (the next member of its cell, -1 at the end), int32.
    Per cell: centres and radii of the K+1 blocks (float64; centres block-major, ``(K+1, cells,
    d)``, so the search's pass over every position centre reads one contiguous array), the
    first member, the member count and the moves since it was last measured; ``proj``, the
    fallback's projected positions (:mod:`~mapreplay.memory.projection`)."""

    def __init__(self, blocks: int, dim: int, node_capacity: int, cell_capacity: int = 4):
        self.blocks, self.dim = blocks, dim
        self.cell_of = np.zeros(node_capacity, np.int32)
        self.nxt = np.full(node_capacity, -1, np.int32)
        self.n_cells, self.n, self.fallbacks = 1, 0, 0
        self.proj = Projection(dim, node_capacity)
        self._alloc_cells(cell_capacity)
        # a map with a fixed byte budget (GWRReplay.reserve): at most this many cells (a full
        # cell is then not split: the search stays exact, only slower), and no projections
        self.max_cells: int | None = None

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
        return sum(a.nbytes for a in arrays) + self.proj.nbytes

    def used_nbytes(self, n: int) -> int:
        per_cell = self.centres[:, 0].nbytes + self.radii[0].nbytes + 12
        return n * 8 + self.n_cells * per_cell + self.proj.used_nbytes(n)

    def grow_nodes(self, capacity: int) -> None:
        for name, fill in (("cell_of", 0), ("nxt", -1)):
            old = getattr(self, name)
            new = np.full(capacity, fill, np.int32)
            new[: len(old)] = old
            setattr(self, name, new)
        self.proj.grow_nodes(capacity)

    def reserve_cells(self, capacity: int) -> None:
        """Allocate exactly ``capacity`` cells (at least those in use) and make no more."""
        if capacity < self.n_cells:
            raise ValueError(f"cannot reserve {capacity} search cells: {self.n_cells} are in use")
        if capacity != len(self.head):
            self._alloc_cells(capacity)
        self.max_cells = capacity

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
                link(j, int(np.argmin(d2)), *nodes, self.centres, self.radii, self.head, self.nxt,  # type: ignore[call-arg]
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
        self.proj.changed(np.array([j]), nodes[0], n)
        link(j, c, *nodes, self.centres, self.radii, self.head, self.nxt, self.count, self.cell_of)  # type: ignore[call-arg]
        if self.count[c] > max(MIN_SPLIT, math.isqrt(n) // 2) and (new := self._reserve_cell(c, nodes)) >= 0:
            split(c, new, *nodes, alpha, self.centres, self.radii, self.head, self.nxt, self.count,  # type: ignore[call-arg]
                  self.cell_of)  # fmt: skip
            self.moves[c] = self.moves[new] = 0

    def moved(self, js: np.ndarray, nodes: tuple) -> None:
        """Nodes ``js`` moved: their cells' radii cover them again; a cell whose members have
        moved as often as it has members is re-measured."""
        self.proj.changed(js, nodes[0], self.n)
        moved(js, *nodes, self.centres, self.radii, self.head, self.nxt, self.count, self.moves,  # type: ignore[call-arg]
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
        self.proj.removed(r, last)
        if r != last:
            self.nxt[r], self.cell_of[r] = self.nxt[last], self._relink(last, r)

    def search(self, T: np.ndarray, nodes: tuple, alpha: np.ndarray) -> tuple[int, int, float, int]:
        P = self.proj
        b, s, dist, c, opened = search_cells(T, *nodes, alpha, self.centres, self.radii, self.head,  # type: ignore[call-arg]
                                             self.nxt, self.n_cells, P.search_args(), self.n)  # fmt: skip
        self.fallbacks += P.active and opened > self.n_cells // OPEN_SHARE  # (the pass was taken)
        if opened > self.n_cells // PROJECT_SHARE and self.n_cells >= MIN_CELLS and self.max_cells is None:
            P.refresh(nodes[0], self.n)  # P for the next search, if none yet or the map has doubled
            # (any orthonormal P is exact: when it is computed changes no result)
        return b, s, dist, c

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
        self.n, self.proj = n, Projection(self.dim, node_capacity)  # derived: computed when needed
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


_NO_F32 = np.zeros((1, 1, 1), np.float32)
_NO_F16 = np.zeros((1, 1, 1), np.uint16)


