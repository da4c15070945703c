"""The Gamma-GWR distance of a node to an input, compiled with numba: the kernels that read the
node tables (positions ``w`` float32; contexts float32, or float16 given by their bits).

``dist_j = sum_k alpha_k ||T_k - v_{j,k}||`` (Eq. 1's distance, Euclidean, not squared) with
``v_{j,0} = w_j`` and ``v_{j,k} = c_{j,k}``, summed block by block in float64. The search
(:mod:`~mapreplay.memory.map.search`: the cells, the node tree) keeps a running top two,
``best = [b1, b2, d1, d2]``, with ties to the lower index as brute force.
"""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(cache=True, inline="always")
def half_value(h: np.uint16) -> float:
    """An IEEE float16, given by its bits, as a float64 (numba has no float16 arrays)."""
    bits = np.int64(h)
    sign = -1.0 if bits & 0x8000 else 1.0
    e = (bits >> 10) & 0x1F
    m = bits & 0x3FF
    if e == 0:
        return sign * m * 2.0**-24  # subnormal
    if e == 31:
        return sign * math.inf if m == 0 else math.nan
    return sign * (1.0 + m / 1024.0) * 2.0 ** (e - 15)


@numba.njit(cache=True, inline="always")
def block_value(w, ctx32, ctx16, half, j, k, i):
    """Component i of block k of node j (k = 0: the position)."""
    if k == 0:
        return np.float64(w[j, i])
    if half:
        return half_value(ctx16[j, k - 1, i])
    return np.float64(ctx32[j, k - 1, i])


@numba.njit(cache=True)
def node_dist(T, w, ctx32, ctx16, half, alpha, j, limit):
    """dist_j, or a partial sum above ``limit`` once it is certain to exceed it: after a block, or
    inside one every 4 coordinates (from d = 8) once the block's sum of squares so far exceeds
    ``reach``, past which its term alone takes the total over ``limit`` by a relative 1e-9 and
    1e-12 of ``limit`` at least (far above the rounding of the root, the product and the sum)."""
    K1, d = T.shape
    total = 0.0
    for k in range(K1):
        s = 0.0
        reach = math.inf
        if d >= 8 and limit < math.inf:
            r = ((limit - total) * (1.0 + 1e-9) + 1e-12 * limit) / alpha[k]
            reach = r * r if r < 1e150 else math.inf
        for i in range(d):
            diff = T[k, i] - block_value(w, ctx32, ctx16, half, j, k, i)
            s += diff * diff
            if i % 4 == 3 and s > reach:
                return total + alpha[k] * math.sqrt(s)
        total += alpha[k] * math.sqrt(s)
        if total > limit:
            return total
    return total


@numba.njit(cache=True)
def brute_force(T, w, ctx32, ctx16, half, alpha, n):
    """The two best nodes of all ``n`` by (distance, index), and the best's distance."""
    if T.shape[0] == 1:
        return _brute_positions(T, w, alpha[0], n)
    b1, b2, d1, d2 = -1, -1, math.inf, math.inf
    for j in range(n):
        dist = node_dist(T, w, ctx32, ctx16, half, alpha, j, math.inf)
        if dist < d1:
            b2, d2, b1, d1 = b1, d1, j, dist
        elif dist < d2:
            b2, d2 = j, dist
    return b1, b2, d1


FILTER_DIM = 100_000  # the float32 filter of _brute_positions up to this d (its error bound's range)


@numba.njit(cache=True, fastmath={"reassoc", "contract"})
def _sum_sq32(t32, w, j):
    """``sum_i (t32_i - w_ji)^2`` in float32, in any order (vectorised): the filter's estimate,
    within ``(d + 3) 2^-24`` of the true sum relatively, plus ``(d + 3) 2^-149`` (underflow); an
    overflow gives inf."""
    s = np.float32(0.0)
    for i in range(w.shape[1]):
        x = t32[i] - w[j, i]
        s += x * x
    return s


@numba.njit(cache=True)
def _brute_positions(T, w, alpha0, n):
    """:func:`brute_force` of a map without contexts (K = 0: the coverage memory's), the same
    arithmetic as :func:`node_dist` with no limit (float64 differences of the float32 positions,
    squared and summed in order, rooted, weighted; ``0.0 + x`` is ``x``) without its per-block
    and per-coordinate branches, and only for the nodes that pass a float32 filter.

    **The filter, and why it stays exact.** Where the input is made of float32 values (a state,
    or a node's position) each node's sum of squares is first estimated in float32, summed in any
    order (so vectorised): ``|e - S| <= g S + a`` for the true sum ``S``, with ``g = γ_{d+3}``
    (one rounding in each difference, square and sum; Higham, Lemma 3.1) and ``a = (d + 3) 2^-149``
    (underflow). A node whose estimate exceeds ``B = (s_2 + a) (1 + g) / (1 - g) (1 + 1e-8) + a``,
    ``s_2`` the float64 sum of the running second best, has ``S > s_2 (1 + 1e-8)``, so its float64
    sum (within ``(d + 2) 2^-53 < 1e-10`` of ``S``) exceeds ``s_2`` by more than a relative
    ``9e-9``, and its rooted, weighted distance exceeds the second best's even after rounding:
    it is neither of the two best (the second best only falls), and skipping it changes nothing.
    An estimate that overflowed is never skipped. Were denormals flushed to zero (``train``
    flushes them for DDPG's update only), a term below float32's normal range would become 0
    (the estimate falls: fewer nodes skipped), subnormal coordinates read as 0 would move a term
    above it by a relative 2^-60 at most (far inside the 1e-8), and a skipped node's sum, above
    ``a``, is far from float64's subnormals. An 18-d map: about 5 ns a node against 17."""
    d = w.shape[1]
    t = T[0]
    t32 = np.empty(d, np.float32)
    exact32 = d <= FILTER_DIM
    for i in range(d):
        t32[i] = np.float32(t[i])
        exact32 = exact32 and np.float64(t32[i]) == t[i]
    g = (d + 3) * 2.0**-24 / (1.0 - (d + 3) * 2.0**-24)
    a = (d + 3) * 2.0**-149
    grow = (1.0 + g) / (1.0 - g) * (1.0 + 1e-8)
    b1, b2, d1, d2 = -1, -1, math.inf, math.inf
    s1, s2, bound = math.inf, math.inf, math.inf
    for j in range(n):
        if exact32:
            e = np.float64(_sum_sq32(t32, w, j))
            if e > bound and e < math.inf:
                continue
        s = 0.0
        for i in range(d):
            diff = t[i] - np.float64(w[j, i])
            s += diff * diff
        dist = alpha0 * math.sqrt(s)
        if dist < d1:
            b2, d2, s2 = b1, d1, s1
            b1, d1, s1 = j, dist, s
        elif dist < d2:
            b2, d2, s2 = j, dist, s
        else:
            continue
        bound = (s2 + a) * grow + a
    return b1, b2, d1


@numba.njit(cache=True)
def visit_cell(c, T, w, ctx32, ctx16, half, alpha, head, nxt, best):
    """Measure the members of cell c against the running top two ``best`` = [b1, b2, d1, d2]."""
    j = head[c]
    while j >= 0:
        consider(j, T, w, ctx32, ctx16, half, alpha, best)
        j = nxt[j]


@numba.njit(cache=True)
def consider(j, T, w, ctx32, ctx16, half, alpha, best):
    """Node j against the running top two ``best`` = [b1, b2, d1, d2] (each node at most once)."""
    if j == best[0] or j == best[1]:
        return
    dist = node_dist(T, w, ctx32, ctx16, half, alpha, j, best[3])
    b1, b2, d1, d2 = int(best[0]), int(best[1]), best[2], best[3]
    if dist < d1 or (dist == d1 and j < b1):
        best[0], best[1], best[2], best[3] = j, b1, dist, d1
    elif dist < d2 or (dist == d2 and j < b2):
        best[1], best[3] = j, dist


@numba.njit(cache=True)
def pair_dist(w, ctx32, ctx16, half, alpha, a, b):
    K1, d = alpha.shape[0], w.shape[1]
    total = 0.0
    for k in range(K1):
        s = 0.0
        for i in range(d):
            diff = block_value(w, ctx32, ctx16, half, a, k, i) - block_value(w, ctx32, ctx16, half, b, k, i)
            s += diff * diff
        total += alpha[k] * math.sqrt(s)
    return total


@numba.njit(cache=True)
def next_context(w, ctx32, ctx16, half, b, beta, out):
    """Gamma-GWR's global context for the next input, in float32 as numpy would compute it:
    ``C_1 = beta c_{b,1} + (1 - beta) w_b``, ``C_k = beta c_{b,k} + (1 - beta) c_{b,k-1}``."""
    K, d = out.shape
    one_minus = np.float32(1.0) - beta
    for k in range(K):
        for i in range(d):
            prev = np.float32(block_value(w, ctx32, ctx16, half, b, k, i))
            out[k, i] = beta * np.float32(block_value(w, ctx32, ctx16, half, b, k + 1, i)) + one_minus * prev


@numba.njit(cache=True)
def distances(T, w, ctx32, ctx16, half, alpha, rows):
    """dist_j for every j in ``rows`` (brute force, for tests and small maps)."""
    out = np.empty(len(rows))
    for m in range(len(rows)):
        out[m] = node_dist(T, w, ctx32, ctx16, half, alpha, rows[m], math.inf)
    return out
