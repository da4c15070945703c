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
members of the few cells the bound cannot rule out, instead of a pass over all N positions. Where
the cells are seen to prune little (the states agents visit), the map is searched through its node
tree instead (:mod:`~mapreplay.memory.map.search.tree`).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mapreplay.memory.map.search.distance import block_value, consider, pair_dist, visit_cell

_WIDEN = 1e-9  # relative widening of radii and narrowing of bounds (float64 error is ~1e-16)
# the nodes in index order instead of cell by cell once more than 1/8 of the cells stay open
SCAN_SHARE = 8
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


@numba.njit(cache=True, inline="always")
def _take(c, s, nearest, nearest_e, best_s):
    """Cell c, of squared distance s, against the nearest so far (its root ``nearest_e`` and its
    square ``best_s``): a root only below that square, since a square at or above it has a root
    at or above the nearest's (the root is monotone), which a strict ``<`` never takes."""
    if s < best_s:
        e = math.sqrt(s)
        if e < nearest_e:
            return c, e, s
    return nearest, nearest_e, best_s


@numba.njit(cache=True)
def nearest_cell(T, centres, n_cells):
    """The cell whose position centre is nearest the input (the lowest of equals): where a node
    inserted for it goes. Four cells at a time: four independent sums, so that one cell's chain
    of additions does not wait on another's. Each is summed in coordinate order, and the cells are
    taken in index order, as a pass one cell at a time would: the same roots, the same cell."""
    d = T.shape[1]
    nearest, nearest_e, best_s = 0, math.inf, math.inf
    c = 0
    while c + 4 <= n_cells:
        s0 = s1 = s2 = s3 = 0.0
        for i in range(d):
            t = T[0, i]
            e0, e1 = t - centres[0, c, i], t - centres[0, c + 1, i]
            e2, e3 = t - centres[0, c + 2, i], t - centres[0, c + 3, i]
            s0 += e0 * e0
            s1 += e1 * e1
            s2 += e2 * e2
            s3 += e3 * e3
        nearest, nearest_e, best_s = _take(c, s0, nearest, nearest_e, best_s)
        nearest, nearest_e, best_s = _take(c + 1, s1, nearest, nearest_e, best_s)
        nearest, nearest_e, best_s = _take(c + 2, s2, nearest, nearest_e, best_s)
        nearest, nearest_e, best_s = _take(c + 3, s3, nearest, nearest_e, best_s)
        c += 4
    while c < n_cells:
        s = 0.0
        for i in range(d):
            diff = T[0, i] - centres[0, c, i]
            s += diff * diff
        nearest, nearest_e, best_s = _take(c, s, nearest, nearest_e, best_s)
        c += 1
    return nearest


@numba.njit(cache=True)
def search_cells(T, w, ctx32, ctx16, half, alpha, centres, radii, head, nxt, cell_of, n_cells, n):
    """See the module docstring. Returns (b, s, dist_b, how many cells stayed open after the
    first). Every cell's position bound (d operations
    a cell); the cell of lowest bound is measured, of equal bounds the one whose centre is nearest
    (on HalfCheetah's states many cells' bounds are 0, and the lowest-indexed of them left a second
    best 3.7 times the final one); then the cells whose bound does not exceed the second best, in
    order of bound, until one exceeds it (it only falls), each measured unless its context blocks'
    bound added exceeds it too. Where more than :data:`SCAN_SHARE` of the cells stay open (states
    of high intrinsic dimension: the coverage memory's map, which keeps no node tree) the nodes are
    read instead in index order, contiguously, those of cells whose bound exceeds the second best
    skipped: the same nodes, without the scattered reads of each cell's list."""
    K1, d = T.shape
    lb0 = np.empty(n_cells)
    first, first_lb, first_e = 0, math.inf, math.inf
    for c in range(n_cells):
        s = 0.0
        for i in range(d):
            diff = T[0, i] - centres[0, c, i]
            s += diff * diff
        e = math.sqrt(s)
        lb0[c] = alpha[0] * (e - radii[c, 0]) * (1.0 - _WIDEN) if e > radii[c, 0] else 0.0
        if lb0[c] < first_lb or (lb0[c] == first_lb and e < first_e):
            first, first_lb, first_e = c, lb0[c], e  # the lowest bound, then the nearest centre
    best = np.array([-1.0, -1.0, math.inf, math.inf])
    visit_cell(first, T, w, ctx32, ctx16, half, alpha, head, nxt, best)
    # then the cells whose bound does not exceed that second best, in order (few: sort only them)
    todo = np.empty(n_cells, np.int64)
    m = 0
    for c in range(n_cells):
        if c != first and lb0[c] <= best[3]:
            todo[m] = c
            m += 1
    if m > n_cells // SCAN_SHARE:
        for j in range(n):
            if cell_of[j] != first and lb0[cell_of[j]] <= best[3]:
                consider(j, T, w, ctx32, ctx16, half, alpha, best)
        return int(best[0]), int(best[1]), best[2], m
    for c in todo[:m][np.argsort(lb0[todo[:m]])]:
        if lb0[c] > best[3]:
            break  # the second best only falls: every later cell's bound is at least as large
        if K1 > 1:
            lb = (lb0[c] / (1.0 - _WIDEN) + _cell_bound(T, centres, radii, alpha, c, 1)) * (1.0 - _WIDEN)
            if lb > best[3]:
                continue
        visit_cell(c, T, w, ctx32, ctx16, half, alpha, head, nxt, best)
    return int(best[0]), int(best[1]), best[2], m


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
            diff = block_value(w, ctx32, ctx16, half, j, k, i) - centres[k, c, i]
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
                centres[k, c, i] += block_value(w, ctx32, ctx16, half, j, k, i)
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
                centres[k, c, i] = block_value(w, ctx32, ctx16, half, j, k, i)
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
                diff = block_value(w, ctx32, ctx16, half, j, k, i) - centres[k, c, i]
                e += diff * diff
            s += alpha[k] * math.sqrt(e)
        if s > far:
            a, far = j, s
    b, far = a, -1.0
    for j in members:
        s = pair_dist(w, ctx32, ctx16, half, alpha, j, a)
        if s > far:
            b, far = j, s
    head[c], head[new], count[c], count[new] = -1, -1, 0, 0
    for j in members[::-1]:  # lists keep ascending index order
        to = (
            new
            if pair_dist(w, ctx32, ctx16, half, alpha, j, b) < pair_dist(w, ctx32, ctx16, half, alpha, j, a)
            else c
        )
        nxt[j] = head[to]
        head[to] = j
        count[to] += 1
        cell_of[j] = to
    remeasure(c, w, ctx32, ctx16, half, centres, radii, head, nxt, count)
    remeasure(new, w, ctx32, ctx16, half, centres, radii, head, nxt, count)
