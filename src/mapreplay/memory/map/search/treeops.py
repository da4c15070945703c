"""The node tree's upkeep, compiled with numba: building it, and following the nodes that are
new, move or go (:mod:`~mapreplay.memory.map.search.tree` is the tree and its search)."""

from __future__ import annotations

import math

import numba
import numpy as np

from mapreplay.memory.map.search.tree import key_of

LEAF = 24  # a leaf holds LEAF to 2 LEAF - 1 nodes when the tree is built (tree.LEAF_MAX at most)...
LEAF_PROJECTED = 12  # ...and for projected keys (on the tasks' maps 10-30 % faster than 24)


@numba.njit(cache=True)
def _select(ids, Y, a, b, m, dim):
    """Reorder ``ids[a:b]`` and ``Y[a:b]`` so that row m holds the key of rank m - a along ``dim``,
    none larger before it and none smaller after (Hoare partitions)."""
    while b - a > 1:
        p, r, t = Y[a, dim], Y[(a + b) // 2, dim], Y[b - 1, dim]
        piv = max(min(p, r), min(max(p, r), t))  # median of three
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
def keys_of(n, w, ctx32, ctx16, half, A, maxnorm, Y):
    """Every node's key into ``Y`` (``maxnorm`` raised to cover the projected ones)."""
    for j in range(n):
        key_of(j, w, ctx32, ctx16, half, A, maxnorm, Y[j])


@numba.njit(cache=True)
def kept_keys(n, spos, keys, dkeys, Y):
    """Every node's key as the tree keeps it (projected keys), into row j of ``Y``: its slot's
    (``keys[b, slot]``, block by block) or its dirty list entry's copy."""
    B, kc = keys.shape[0], keys.shape[2]
    for j in range(n):
        p = spos[j]
        if p >= 0:
            for b in range(B):
                for c in range(kc):
                    Y[j, b * kc + c] = keys[b, p, c]
        else:
            Y[j] = dkeys[-2 - p]


@numba.njit(cache=True)
def build(ids, Y, depth, weight, lo, hi, lstart, snode, spos, keys):
    """The tree of ``2^depth`` leaves over nodes ``ids`` with keys ``Y`` (float32, a row each; both
    reordered in place): median splits along the widest side of each subtree's region (each
    coordinate's width times its ``weight``, its block's alpha), every box
    then made exact (leaves from their keys, the others from their children), the slots written
    (``snode``, ``spos``, projected ``keys``)."""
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
            if weight[c] * (reg[t, 1, c] - reg[t, 0, c]) > widest:
                dim, widest = c, weight[c] * (reg[t, 1, c] - reg[t, 0, c])
        m = (a + b) // 2
        _select(ids, Y, a, b, m, dim)
        cut = Y[m, dim] if b > a else reg[t, 0, dim]
        for u in (2 * t + 1, 2 * t + 2):
            for e in range(2):
                for c in range(k):
                    reg[u, e, c] = reg[t, e, c]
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
    B, kc = keys.shape[0], keys.shape[2]
    for s in range(n):
        snode[s] = ids[s]
        spos[ids[s]] = s
        for b in range(B if keys.shape[1] else 0):
            for c in range(kc):
                keys[b, s, c] = Y[s, b * kc + c]


@numba.njit(cache=True)
def leaf_of(s, lstart):
    """The leaf whose run holds slot s (binary search; an empty leaf shares its start)."""
    a, b = 0, len(lstart) - 1  # lstart[a] <= s < lstart[b]
    while b - a > 1:
        m = (a + b) // 2
        if lstart[m] <= s:
            a = m
        else:
            b = m
    return a


@numba.njit(cache=True)
def moved(js, w, ctx32, ctx16, half, A, maxnorm, lo, hi, lstart, spos, keys, dkeys):
    """Nodes ``js`` moved: their keys follow (kept ones recomputed: a dirty node's copy, a
    projected key), and the boxes from a tree member's leaf up grow to hold it."""
    L = len(lstart) - 1
    k = lo.shape[1]
    key = np.empty(k, np.float32)
    for j in js:
        p = spos[j]
        key_of(j, w, ctx32, ctx16, half, A, maxnorm, key)
        if p < 0:
            dkeys[-2 - p] = key
            continue
        if A.shape[1] > 0:
            for b in range(keys.shape[0]):
                for c in range(keys.shape[2]):
                    keys[b, p, c] = key[b * keys.shape[2] + c]
        t = L - 1 + leaf_of(p, lstart)
        while True:
            inside = True
            for c in range(k):
                if key[c] < lo[t, c]:
                    lo[t, c], inside = key[c], False
                if key[c] > hi[t, c]:
                    hi[t, c], inside = key[c], False
            if inside or t == 0:
                break  # a box that holds it has ancestors that do
            t = (t - 1) // 2


@numba.njit(cache=True)
def add_dirty(j, w, ctx32, ctx16, half, A, maxnorm, spos, dirty, dkeys, meta):
    """Node j is new: the last of the dirty list (``meta[0]`` its length), with its key."""
    m = meta[0]
    dirty[m] = j
    spos[j] = -2 - m
    key_of(j, w, ctx32, ctx16, half, A, maxnorm, dkeys[m])
    meta[0] = m + 1


@numba.njit(cache=True)
def removed(r, last, snode, spos, dirty, dkeys, meta):
    """Node r is gone and node ``last`` takes its index (swap-removal): r's slot is freed (or its
    dirty entry taken by the list's last), and ``last``'s slot or entry is renamed r."""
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
