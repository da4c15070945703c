"""The search's node tree: a k-d tree over each node's key, compiled with numba (the keys and the
search; :mod:`~mapreplay.memory.map.search.treeops` builds the tree and keeps it up to date).

A node's key is made of its first ``B`` blocks (``B = min(2, K + 1)``: the position ``w_j`` and the
first context ``c_{j,1}``), and its distance to the input's key bounds ``dist_j`` from below block
by block: ``sum_{b < B} alpha_b ||T_b - v_{j,b}||`` is the start of ``dist_j``'s sum. The first
context is what a state's place in its trajectory leaves (C_1 is mostly the previous BMU's
position): on the four tasks' maps (a_T 0.96 / 0.55), within the final second-best distance of an
input lie 70 to 212 nodes by their position alone but 4.6 to 8.4 by position and first context.
Two kinds of key (:class:`~mapreplay.memory.map.search.nodetree.NodeTree` picks one by ``d``):

- **the blocks themselves** (``d <= 8``), read from the node table (no copy is kept); a leaf's
  slot is bounded by its position's term, then, if that is within the bar, by the first
  context's term added (the same two terms ``node_dist`` sums first, so the bound is its partial
  sum after two blocks);
- **projected** (``d > 8``): ``fl32(A_b v_{j,b})`` for each block, kept per node, where ``A_b`` has
  ``k = 8`` orthonormal rows (the top principal directions of a sample of the nodes' block b).
  For any ``v``, ``||A_b v|| <= ||v||``, so the bound holds as well.

The tree is complete: ``2^depth`` leaves of 24 to 47 nodes when it is built, each a run of *slots*
(``lstart[l]`` to ``lstart[l + 1]``; a free one has ``snode`` -1); tree node ``t`` (heap order:
children ``2t + 1``, ``2t + 2``) keeps the box ``lo[t], hi[t]`` (float32) of every key below it.
``snode[slot]`` is the node in a slot, ``spos[j]`` node j's slot, or ``-2 - m`` when j is the m-th
of the **dirty** list: the nodes new since the tree was built, with a copy of their keys
(``dkeys``), which every search reads first (they are near the latest inputs). A node that moves
keeps its slot: its key is recomputed and the boxes on its leaf's path grow to hold it.

Why the search is exact. A box's distance to the input's key is, block by block, at most that of
every key inside it, so a subtree whose bound exceeds the second best so far holds no node the
search needs; nor does a key whose bound does. *Keys that are the blocks*: bounds are computed as
:func:`~mapreplay.memory.map.search.distance.node_dist` computes the same blocks' terms (float64
differences of float32 values, squared and summed in order, rooted, weighted, added), and a box's
coordinate gap is at most the member's computed difference, rounding being monotone: a box's or a
key's computed bound is at most the member's computed ``dist_j`` (a slot's is ``node_dist``'s own
partial sum after one or two blocks: its later terms, never negative, can only add). A key or a
slot is first ruled out by its squared position gap alone where that passes the *reach*,
``((d_2 / alpha_0) (1 + 1e-9))^2``: past it the position's term as computed already exceeds the
second best ``d_2`` (the widening is far above the rounding of the root and the product), so the
whole bound would too, and the same keys are ruled out without a root. *Projected
keys* carry float32 rounding: each block's root is taken down by :data:`SLACK` (relative, and per
unit of the input's and the largest node's norm of that block), ten times the errors (below
1e-6), and a bound must exceed the second best by a relative 1e-12; a dirty key's block-0 gap
is cut the same way, by :func:`_reach0` (that term inverted), while a leaf's slots are bounded
whole, without a branch. A node skipped is then
farther than the second best: neither of the two best, ties included.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mapreplay.memory.map.search.distance import block_value, consider

SLACK = 1e-5  # projected keys: relative, and per unit of ||T_b|| + max_j ||v_{j,b}||
LEAF_MAX = 64  # a leaf holds at most this many slots (treeops.LEAF: 24 to 47 when built)


@numba.njit(cache=True)
def key_of(j, w, ctx32, ctx16, half, A, maxnorm, out):
    """Node j's key into ``out`` (float32): its first blocks, or their projections (``maxnorm[b]``
    raised to cover ``||v_{j,b}||``)."""
    B, d = maxnorm.shape[0], w.shape[1]
    if A.shape[1] == 0:
        for b in range(B):
            for i in range(d):
                out[b * d + i] = np.float32(block_value(w, ctx32, ctx16, half, j, b, i))
        return
    k = A.shape[1]
    for b in range(B):
        norm = 0.0
        for c in range(k):
            out[b * k + c] = 0.0
        acc = np.zeros(k)
        for i in range(d):
            v = block_value(w, ctx32, ctx16, half, j, b, i)
            norm += v * v
            for c in range(k):
                acc[c] += A[b, c, i] * v
        for c in range(k):
            out[b * k + c] = np.float32(acc[c])
        maxnorm[b] = max(maxnorm[b], math.sqrt(norm))


@numba.njit(cache=True)
def input_key(T, A, B):
    """The input's key as float64 values, and each block's norm (projected keys)."""
    d = T.shape[1]
    norms = np.zeros(B)
    if A.shape[1] == 0:
        y = np.empty(B * d)
        for b in range(B):
            for i in range(d):
                y[b * d + i] = T[b, i]
        return y, norms
    k = A.shape[1]
    y = np.empty(B * k)
    for b in range(B):
        s = 0.0
        for i in range(d):
            s += T[b, i] * T[b, i]
        norms[b] = math.sqrt(s)
        for c in range(k):
            t = 0.0
            for i in range(d):
                t += A[b, c, i] * T[b, i]
            y[b * k + c] = np.float64(np.float32(t))
    return y, norms


@numba.njit(cache=True, inline="always")
def _gap(y, a, b):
    """The distance from ``y`` to ``[a, b]`` (``a <= b``): ``a - y`` below, ``y - b`` above, else 0,
    without a branch (an input's coordinates fall on either side unpredictably: branches cost a
    search more than the arithmetic). At most one term is positive, and adding 0 is exact."""
    return max(a - y, 0.0) + max(y - b, 0.0)


@numba.njit(cache=True, inline="always")
def _projected_term(g, b, alpha, norms, maxnorm):
    """Projected keys: block b's term of a bound from its squared gap ``g``, its root taken down by
    the slack; 0 for a key that overflowed float32 (no bound from it). No branch: r's sign is a
    coin toss near the input."""
    r = math.sqrt(g) * (1.0 - SLACK) - SLACK * (norms[b] + maxnorm[b])
    return alpha[b] * max(r, 0.0) if g < math.inf else 0.0


@numba.njit(cache=True, inline="always")
def _bound(g, alpha, norms, maxnorm, projected):
    """The lower bound of a box's or a key's ``dist_j`` from its blocks' squared gaps ``g``."""
    total = 0.0
    for b in range(g.shape[0]):
        if projected:
            total += _projected_term(g[b], b, alpha, norms, maxnorm)
        else:
            total += alpha[b] * math.sqrt(g[b])
    return total * (1.0 - 1e-12) if projected else total


@numba.njit(cache=True, inline="always")
def _box_bound(y, lo, hi, t, g, alpha, norms, maxnorm, projected):
    m = y.shape[0] // g.shape[0]
    for b in range(g.shape[0]):
        s = 0.0
        for c in range(b * m, (b + 1) * m):
            e = _gap(y[c], np.float64(lo[t, c]), np.float64(hi[t, c]))
            s += e * e
        g[b] = s
    return _bound(g, alpha, norms, maxnorm, projected)


@numba.njit(cache=True, inline="always")
def _key_bound(y, keys, s, g0, g, alpha, norms, maxnorm, projected):
    """A dirty key's bound (its copy: one row of ``k`` coordinates), its block-0 gap ``g0`` given
    (:func:`_row_gap`, summed once)."""
    m = y.shape[0] // g.shape[0]
    g[0] = g0
    for b in range(1, g.shape[0]):
        g[b] = _row_gap(y, keys, s, b * m, m)
    return _bound(g, alpha, norms, maxnorm, projected)


@numba.njit(cache=True, inline="always")
def _reach_blocks(best3, alpha0):
    """Keys that are the blocks: the squared position gap past which the position's term alone,
    ``alpha_0 sqrt(g)`` as computed, exceeds ``best3`` (widened by a relative 1e-9 over the
    rounding of the root, the product and this bound's own; inf, no cut, where ``best3`` is not
    positive and finite or the root would underflow)."""
    if not (best3 > 0.0 and alpha0 > 0.0):
        return math.inf
    r = best3 / alpha0 * (1.0 + 1e-9)
    return r * r if 1e-150 < r < 1e150 else math.inf


@numba.njit(cache=True, inline="always")
def _reach(best3, alpha, norms, maxnorm, projected):
    """The squared block-0 gap past which a key's bound exceeds ``best3`` whatever its other blocks."""
    return _reach0(best3, alpha, norms, maxnorm) if projected else _reach_blocks(best3, alpha[0])


@numba.njit(cache=True, inline="always")
def _row_gap(y, keys, s, a, m):
    """A dirty key's squared gap over coordinates ``a .. a + m - 1`` (one block), summed in order."""
    acc = 0.0
    for c in range(a, a + m):
        diff = y[c] - np.float64(keys[s, c])
        acc += diff * diff
    return acc


@numba.njit(cache=True, inline="always")
def _slot_bound(y, keys, s, alpha, norms, maxnorm):
    """A projected slot's bound, its blocks read from ``keys[b, s]`` (block-major: a leaf's block-0
    coordinates lie together), every block summed and no branch taken: :func:`_bound`'s value."""
    kc = keys.shape[2]
    total = 0.0
    for b in range(keys.shape[0]):
        acc = 0.0
        for c in range(kc):
            diff = y[b * kc + c] - np.float64(keys[b, s, c])
            acc += diff * diff
        total += _projected_term(acc, b, alpha, norms, maxnorm)
    return total * (1.0 - 1e-12)


@numba.njit(cache=True, inline="always")
def _reach0(best3, alpha, norms, maxnorm):
    """Projected keys: the squared block-0 gap past which block 0's term alone exceeds ``best3``
    (:func:`_bound`'s term, ``alpha_0 (sqrt(g) (1 - S) - S (||T_0|| + M_0)) (1 - 1e-12)``, inverted
    and widened by a relative 1e-9 over its rounding)."""
    R = (best3 / (alpha[0] * (1.0 - 1e-12)) + SLACK * (norms[0] + maxnorm[0])) / (1.0 - SLACK)
    return R * R * (1.0 + 1e-9)


@numba.njit(cache=True)
def tree_search(T, w, ctx32, ctx16, half, alpha, A, maxnorm, lo, hi, lstart, snode, keys, dirty, dkeys,
                n_dirty, depth, best):  # fmt: skip
    """The two best of every node into ``best`` = [b1, b2, d1, d2] (which may hold candidates:
    the map's step puts the chain's previous BMU there, near the input on a trajectory): the dirty
    nodes, newest first, then the tree depth first, nearer child first, every box and key tested
    against the second best so far (see above), which only falls. The order nodes are measured in
    changes what is pruned, never the result: a node within the final second best is within every
    earlier one, so it is measured, and :func:`consider` is a total order (ties to the lower index)
    that measuring a node twice leaves as it was."""
    projected = A.shape[1] > 0
    B = maxnorm.shape[0]
    y, norms = input_key(T, A, B)
    for c in range(y.shape[0]):
        if not math.isfinite(y[c]):  # the input's key overflowed: no bound holds
            for m in range(n_dirty):
                consider(dirty[m], T, w, ctx32, ctx16, half, alpha, best)
            for s in range(lstart[-1]):
                if snode[s] >= 0:
                    consider(snode[s], T, w, ctx32, ctx16, half, alpha, best)
            return
    g = np.empty(B)
    d = w.shape[1]
    near = np.empty(
        lstart[-1] + 1 if depth == 0 else 2 * LEAF_MAX, np.int64
    )  # a leaf's members within the bar
    # the newest first: nearest the latest inputs, they lower the bar soonest
    # each read first by its block-0 gap alone (squared, against the reach: no root), which rules
    # out the same keys as their whole bound would (the reach is crossed only where that block's
    # term alone exceeds the bar); most dirty keys are far from the input
    kc = y.shape[0] // B
    reach = _reach(best[3], alpha, norms, maxnorm, projected)
    for m in range(n_dirty - 1, -1, -1):
        g0 = _row_gap(y, dkeys, m, 0, kc)
        if g0 > reach and g0 < math.inf:
            continue
        if _key_bound(y, dkeys, m, g0, g, alpha, norms, maxnorm, projected) <= best[3]:
            consider(dirty[m], T, w, ctx32, ctx16, half, alpha, best)
            reach = _reach(best[3], alpha, norms, maxnorm, projected)
    L = 1 << depth
    stack = np.empty(depth + 2, np.int64)
    bounds = np.empty(depth + 2)
    stack[0], bounds[0], top = 0, _box_bound(y, lo, hi, 0, g, alpha, norms, maxnorm, projected), 1
    while top:
        top -= 1
        t = stack[top]
        if bounds[top] > best[3]:
            continue
        if t < L - 1:
            c1, c2 = 2 * t + 1, 2 * t + 2
            g1 = _box_bound(y, lo, hi, c1, g, alpha, norms, maxnorm, projected)
            g2 = _box_bound(y, lo, hi, c2, g, alpha, norms, maxnorm, projected)
            if g1 <= g2:  # the nearer child on top: searched first
                stack[top], bounds[top], stack[top + 1], bounds[top + 1] = c2, g2, c1, g1
            else:
                stack[top], bounds[top], stack[top + 1], bounds[top + 1] = c1, g1, c2, g2
            top += 2
            continue
        # a leaf: its members' bounds first, from contiguous keys or their positions (loads that
        # do not wait on one another), then the members within the bar measured in full
        m = 0
        reach0 = math.inf if projected else _reach_blocks(best[3], alpha[0])  # (projected: no cut)
        for s in range(lstart[t - (L - 1)], lstart[t - (L - 2)]):
            j = snode[s]
            if j < 0:
                continue
            if projected:  # no branch: which slots pass is a coin toss, a miss costs more than a block
                near[m] = j
                m += _slot_bound(y, keys, s, alpha, norms, maxnorm) <= best[3]
                continue
            else:  # node_dist's own first terms: the position's, then (within the bar) the first context's
                acc = 0.0
                for c in range(d):
                    diff = T[0, c] - np.float64(w[j, c])
                    acc += diff * diff
                if acc > reach0:
                    continue  # its position's term alone exceeds the bar (no root taken)
                bound = alpha[0] * math.sqrt(acc)
                if B > 1 and bound <= best[3]:
                    acc = 0.0
                    for c in range(d):
                        diff = T[1, c] - block_value(w, ctx32, ctx16, half, j, 1, c)
                        acc += diff * diff
                    bound += alpha[1] * math.sqrt(acc)
            if bound <= best[3]:
                near[m] = j
                m += 1
        for i in range(m):
            consider(near[i], T, w, ctx32, ctx16, half, alpha, best)
