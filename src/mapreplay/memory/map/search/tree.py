"""The search's node tree: a k-d tree over each node's key, rebuilt now and then, compiled with numba.

The key of node ``j`` is a short vector whose distance to the input's key bounds ``dist_j`` from
below. Two kinds (:class:`~mapreplay.memory.map.search.nodetree.NodeTree` picks one by ``d``):

- **position** (``d <= 8``): the key is the position ``w_j`` itself, read from the node table (no
  copy is kept), and the bound is ``alpha_0 ||x - w_j||``, the distance's first term;
- **projected** (``d > 8``): the key is ``fl32(A z_j)``, kept per node, where ``z_j = (alpha_0 w_j,
  alpha_1 c_{j,1}, ..., alpha_K c_{j,K})`` is the node's values weighted by the Gamma-GWR weights
  and ``A`` has ``k = 8`` orthonormal rows (the top principal directions of a sample of the
  ``z_j``). For any ``v``, ``||A v|| <= ||v||``, and ``||z_T - z_j|| <= sum_k alpha_k ||T_k -
  v_{j,k}|| = dist_j`` (a sum of non-negative terms is at least their root sum of squares), so
  ``||A (z_T - z_j)|| <= dist_j``: contexts bound the search too.

The tree is complete: ``2^depth`` leaves of 12 to 23 nodes, each a run of *slots*
(``lstart[l]`` to ``lstart[l + 1]``); tree node ``t`` (heap order: children ``2t + 1``, ``2t + 2``)
keeps the box ``lo[t], hi[t]`` of every key below it. ``snode[slot]`` is the node in a slot (-1:
none), ``spos[j]`` node j's slot, or ``-2 - m`` when node j is the m-th of the **dirty** list: the
nodes new since the last build, which every search reads first (they are near the latest inputs).
A node that moves keeps its slot: its key is recomputed and the boxes on its leaf's path to the
root grow to hold it. A removed node's slot is emptied; the node that takes its index takes its
slot. At :func:`dirty_limit` dirty nodes the tree is built again from every node's key
(:func:`build`: median splits along the widest side of each box, O(n log n)).

Why the search is exact. A box's distance to the input's key is at most the distance of every
key inside it, so a subtree whose box is farther than the bar holds no node the search needs.
*Position keys*: the box's distance is computed as :func:`~mapreplay.memory.map.search.distance.node_dist`
computes the position term, ``alpha_0 sqrt(sum_i e_i^2)`` in float64 over i in order, with ``e_i
= lo_i - x_i`` or ``x_i - hi_i`` where x lies outside the box's side (0 inside); box edges are
members' float32 coordinates, and float64 rounding is monotone, so every ``e_i`` is at most the
computed ``|x_i - w_{j,i}|`` of every member, every sum and root at most the member's, and the
box's distance at most the member's computed position term, which is at most its computed
``dist_j`` (the other terms are added to it, and are non-negative). A subtree or node is skipped
only when that bound *exceeds* the second-best distance, so a skipped node is farther than the
second best: neither of the two best, ties included. *Projected keys* carry float32 rounding: the
bar is widened as :func:`limit` says (errors are below 1e-6 relative; the slack is 1e-5).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mapreplay.memory.map.search.distance import block_value, consider

LEAF = 12  # a leaf holds LEAF to 2 LEAF - 1 nodes when the tree is built
_SLACK = 1e-5  # projected keys: relative and absolute (per unit of ||z_T|| + max ||z_j||) slack
_TINY = 1e-30  # absolute slack for subnormal rounding


@numba.njit(cache=True)
def project_node(j, w, ctx32, ctx16, half, alpha, A, out):
    """``out = fl32(A z_j)`` (computed in float64) for node j; returns ``||z_j||``."""
    k = A.shape[0]
    K1, d = alpha.shape[0], w.shape[1]
    acc = np.zeros(k)
    norm = 0.0
    for b in range(K1):
        for i in range(d):
            v = alpha[b] * block_value(w, ctx32, ctx16, half, j, b, i)
            norm += v * v
            for c in range(k):
                acc[c] += A[c, b * d + i] * v
    for c in range(k):
        out[c] = np.float32(acc[c])
    return math.sqrt(norm)


@numba.njit(cache=True)
def project_nodes(n, w, ctx32, ctx16, half, alpha, A, Y, maxnorm):
    """Every node's key into ``Y[j]``, ``maxnorm[0]`` raised to cover their ``||z_j||``."""
    for j in range(n):
        maxnorm[0] = max(maxnorm[0], project_node(j, w, ctx32, ctx16, half, alpha, A, Y[j]))


@numba.njit(cache=True)
def project_input(T, alpha, A):
    """The input's key ``fl32(A z_T)``, as float64 values, and ``||z_T||``."""
    k = A.shape[0]
    K1, d = T.shape
    acc = np.zeros(k)
    norm = 0.0
    for b in range(K1):
        for i in range(d):
            v = alpha[b] * T[b, i]
            norm += v * v
            for c in range(k):
                acc[c] += A[c, b * d + i] * v
    y = np.empty(k)
    for c in range(k):
        y[c] = np.float64(np.float32(acc[c]))
    return y, math.sqrt(norm)


@numba.njit(cache=True, inline="always")
def limit(bound, znorm, maxnorm):
    """Projected keys: the square a key's float32 distance must exceed for its node to be skipped
    at a second best ``bound``: ``L = (bound + S (||z_T|| + maxnorm)) / (1 - S) + 1e-30``, S =
    1e-5, ten times the rounding of ``A z`` in float64 then float32 and of the float32 sums
    (below 1e-6 relative to ``||z_T|| + ||z_j||``); infinite for an infinite bound."""
    L = (bound + _SLACK * (znorm + maxnorm)) / (1.0 - _SLACK) + _TINY
    return L * L * (1.0 + 1e-12)


@numba.njit(cache=True, inline="always")
def _key(j, s, w, keys, projected, c):
    """Coordinate c of node j's key (slot s): its position, or its stored projection."""
    if projected:
        return np.float64(keys[s, c])
    return np.float64(w[j, c])


@numba.njit(cache=True, inline="always")
def _box_gap(y, lo, hi, t):
    """Squared distance of ``y`` to box t, summed over the coordinates in order (float64)."""
    g = 0.0
    for c in range(y.shape[0]):
        e = 0.0
        if y[c] < lo[t, c]:
            e = np.float64(lo[t, c]) - y[c]
        elif y[c] > hi[t, c]:
            e = y[c] - np.float64(hi[t, c])
        g += e * e
    return g


@numba.njit(cache=True, inline="always")
def _skip(g, best3, a0, znorm, maxnorm, projected):
    """A key (or a box) at squared distance g cannot hold either of the two best."""
    if projected:
        return g > limit(best3, znorm, maxnorm) and g < math.inf
    return a0 * math.sqrt(g) > best3


@numba.njit(cache=True)
def tree_search(T, w, ctx32, ctx16, half, alpha, A, maxnorm, lo, hi, lstart, snode, keys, dirty, dkeys,
                n_dirty, depth, best):  # fmt: skip
    """The two best of every node (``best`` = [b1, b2, d1, d2], maybe holding candidates already):
    the dirty nodes, then the tree depth first, the nearer child first, every box and key tested
    against the bar of the second best (see above), which only falls."""
    projected = A.shape[0] > 0
    if projected:
        y, znorm = project_input(T, alpha, A)
        for c in range(y.shape[0]):
            if not math.isfinite(y[c]):  # the input's key overflowed: no bound holds
                for m in range(n_dirty):
                    consider(dirty[m], T, w, ctx32, ctx16, half, alpha, best)
                for s in range(lstart[-1]):
                    if snode[s] >= 0:
                        consider(snode[s], T, w, ctx32, ctx16, half, alpha, best)
                return
    else:
        y, znorm = T[0].copy(), 0.0
    a0, mx = alpha[0], maxnorm[0]
    k = y.shape[0]
    for m in range(n_dirty):
        j = dirty[m]
        g = 0.0
        for c in range(k):
            diff = y[c] - (np.float64(dkeys[m, c]) if projected else np.float64(w[j, c]))
            g += diff * diff
        if not _skip(g, best[3], a0, znorm, mx, projected):
            consider(j, T, w, ctx32, ctx16, half, alpha, best)
    L = 1 << depth
    stack = np.empty(2 * depth + 2, np.int64)
    gaps = np.empty(2 * depth + 2)
    stack[0], gaps[0], top = 0, _box_gap(y, lo, hi, 0), 1
    while top:
        top -= 1
        t = stack[top]
        if _skip(gaps[top], best[3], a0, znorm, mx, projected):
            continue
        if t >= L - 1:  # a leaf: its keys one by one
            leaf = t - (L - 1)
            for s in range(lstart[leaf], lstart[leaf + 1]):
                j = snode[s]
                if j < 0:
                    continue
                g = 0.0
                for c in range(k):
                    diff = y[c] - _key(j, s, w, keys, projected, c)
                    g += diff * diff
                if not _skip(g, best[3], a0, znorm, mx, projected):
                    consider(j, T, w, ctx32, ctx16, half, alpha, best)
            continue
        c1, c2 = 2 * t + 1, 2 * t + 2
        g1, g2 = _box_gap(y, lo, hi, c1), _box_gap(y, lo, hi, c2)
        if g1 <= g2:  # the nearer child on top: searched first
            stack[top], gaps[top], stack[top + 1], gaps[top + 1] = c2, g2, c1, g1
        else:
            stack[top], gaps[top], stack[top + 1], gaps[top + 1] = c1, g1, c2, g2
        top += 2


@numba.njit(cache=True)
def _select(ids, Y, a, b, m, dim):
    """Reorder ``ids[a:b]`` and ``Y[a:b]`` so that slot m holds the key of rank m - a along ``dim``,
    smaller or equal ones before it and larger or equal ones after (Hoare partitions)."""
    while b - a > 1:
        p, q, r = Y[a, dim], Y[(a + b) // 2, dim], Y[b - 1, dim]
        piv = max(min(p, q), min(max(p, q), r))  # median of three
        i, j = a, b - 1
        while i <= j:
            while Y[i, dim] < piv:
                i += 1
            while Y[j, dim] > piv:
                j -= 1
            if i <= j:
                ids[i], ids[j] = ids[j], ids[i]
                for c in range(Y.shape[1]):
                    Y[i, c], Y[j, c] = Y[j, c], Y[i, c]
                i += 1
                j -= 1
        if m <= j:
            b = j + 1
        elif m >= i:
            a = i
        else:
            return


@numba.njit(cache=True)
def build(ids, Y, depth, lo, hi, lstart, snode, spos, keys, projected):
    """The tree of ``2^depth`` leaves over nodes ``ids`` with keys ``Y`` (float32, one row each;
    both reordered in place): median splits along the widest side of each subtree's region,
    then every box made exact (leaves from their keys, the others from their children), the slots
    written (``snode``, ``spos`` and, for projected keys, ``keys``)."""
    n, k = Y.shape
    L = 1 << depth
    seg = np.zeros((2 * L - 1, 2), np.int64)
    reg = np.empty((2 * L - 1, 2, k))  # the region each subtree's split cuts (not its tight box)
    seg[0, 1] = n
    for c in range(k):
        reg[0, 0, c], reg[0, 1, c] = math.inf, -math.inf
    for s in range(n):
        for c in range(k):
            reg[0, 0, c] = min(reg[0, 0, c], Y[s, c])
            reg[0, 1, c] = max(reg[0, 1, c], Y[s, c])
    for t in range(L - 1):
        a, b = seg[t, 0], seg[t, 1]
        dim, widest = 0, -1.0
        for c in range(k):
            if reg[t, 1, c] - reg[t, 0, c] > widest:
                dim, widest = c, reg[t, 1, c] - reg[t, 0, c]
        m = (a + b) // 2
        _select(ids, Y, a, b, m, dim)
        cut = Y[m, dim] if b > a else reg[t, 0, dim]
        for u in (2 * t + 1, 2 * t + 2):
            reg[u] = reg[t]
        reg[2 * t + 1, 1, dim], reg[2 * t + 2, 0, dim] = cut, cut
        seg[2 * t + 1, 0], seg[2 * t + 1, 1], seg[2 * t + 2, 0], seg[2 * t + 2, 1] = a, m, m, b
    for t in range(2 * L - 2, -1, -1):
        for c in range(k):
            lo[t, c], hi[t, c] = np.inf, -np.inf
        if t >= L - 1:
            for s in range(seg[t, 0], seg[t, 1]):
                for c in range(k):
                    lo[t, c] = min(lo[t, c], Y[s, c])
                    hi[t, c] = max(hi[t, c], Y[s, c])
        else:
            for c in range(k):
                lo[t, c] = min(lo[2 * t + 1, c], lo[2 * t + 2, c])
                hi[t, c] = max(hi[2 * t + 1, c], hi[2 * t + 2, c])
    for leaf in range(L):
        lstart[leaf] = seg[L - 1 + leaf, 0]
    lstart[L] = n
    snode[:] = -1
    for s in range(n):
        snode[s] = ids[s]
        spos[ids[s]] = s
        if projected:
            keys[s] = Y[s]


@numba.njit(cache=True)
def leaf_of(s, lstart):
    """The leaf whose run holds slot s (binary search)."""
    a, b = 0, len(lstart) - 1  # lstart[a] <= s < lstart[b]
    while b - a > 1:
        m = (a + b) // 2
        if lstart[m] <= s:
            a = m
        else:
            b = m
    while a + 1 < len(lstart) - 1 and lstart[a + 1] <= s:  # empty leaves share a start
        a += 1
    return a


@numba.njit(cache=True)
def moved(js, w, ctx32, ctx16, half, alpha, A, maxnorm, lo, hi, lstart, spos, keys, dkeys):
    """Nodes ``js`` moved: their keys follow (projected keys are recomputed), and the boxes on the
    path from a tree member's leaf to the root grow to hold its key."""
    projected = A.shape[0] > 0
    L = len(lstart) - 1
    for j in js:
        p = spos[j]
        if projected:
            row = dkeys[-2 - p] if p < 0 else keys[p]
            norm = project_node(j, w, ctx32, ctx16, half, alpha, A, row)
            maxnorm[0] = max(maxnorm[0], norm)
        if p < 0:
            continue  # dirty: read afresh by every search
        t = L - 1 + leaf_of(p, lstart)
        while True:
            inside = True
            for c in range(lo.shape[1]):
                v = keys[p, c] if projected else w[j, c]
                if v < lo[t, c]:
                    lo[t, c], inside = v, False
                if v > hi[t, c]:
                    hi[t, c], inside = v, False
            if inside or t == 0:
                break  # a box that holds it has ancestors that do
            t = (t - 1) // 2


@numba.njit(cache=True)
def add_dirty(j, w, ctx32, ctx16, half, alpha, A, maxnorm, spos, dirty, dkeys, meta):
    """Node j is new: the last of the dirty list (``meta[0]`` its length)."""
    m = meta[0]
    dirty[m] = j
    spos[j] = -2 - m
    if A.shape[0] > 0:
        maxnorm[0] = max(maxnorm[0], project_node(j, w, ctx32, ctx16, half, alpha, A, dkeys[m]))
    meta[0] = m + 1


@numba.njit(cache=True)
def removed(r, last, snode, spos, dirty, dkeys, meta):
    """Node r is gone and node ``last`` takes its index (swap-removal): r's slot is emptied (or
    its dirty entry taken by the last one), and ``last``'s slot or entry is renamed r."""
    p = spos[r]
    if p >= 0:
        snode[p] = -1
    else:
        m, e = -2 - p, meta[0] - 1
        dirty[m] = dirty[e]
        dkeys[m] = dkeys[e]
        spos[dirty[m]] = -2 - m
        meta[0] = e
    spos[r] = -1
    if r != last:
        p = spos[last]
        if p >= 0:
            snode[p] = r
        else:
            dirty[-2 - p] = r
        spos[r] = p
        spos[last] = -1
