"""The search's fallback where cells prune little: a lower bound from projected positions.

Where the states fill many dimensions (HalfCheetah's 17) the cells' bounds rule out few cells:
the search would measure most nodes in full. For an orthonormal ``P`` (``k`` rows, the top
principal components of the positions) and every vector ``v``, ``||P v|| <= ||v||``, so

    dist_j >= alpha_0 ||x - w_j|| >= alpha_0 ||P x - P w_j||,

and a pass over the stored ``P w_j`` (``k`` values a node, ``k = min(8, d)``) rules out all but
a few nodes; the others are measured exactly (:func:`~mapreplay.memory.distance._consider`). Any
orthonormal ``P`` keeps the search exact, so when ``P`` is computed (the first time the map
needs the fallback, again whenever the map has doubled since) changes no result; projections are
derived data, never saved: a loaded map computes them when its search first needs them (its
:attr:`nbytes` lacks them until then).

Layout: the projections are float32 and column-major, ``cols[c, j] = (P w_j)_c``, so the pass
(:func:`squared`) runs down k contiguous columns, which the compiler vectorises (8 float32 at a
time); with float64 rows it took twice as long on HalfCheetah's map. One scalar, ``maxnorm``,
is at least every node's ``||w_j||`` (raised whenever a node is projected, never lowered until
``P`` is recomputed), for the rounding slack below.

Floating point, with ``u = 2^-24`` (float32's unit roundoff): ``P`` comes from ``eigh`` of a
symmetric d x d matrix, orthonormal to ~1e-15, so ``||P v|| <= (1 + 1e-14) ||v||``; ``P w_j`` and
``P x`` are computed in float64 and rounded to float32, each component off by at most ``u
||w_j||`` or ``u ||x||``; the pass's difference, square and sum of k = 8 terms in float32 add a
relative ``(k + 2) u`` at most. So the computed ``sqrt(acc_j)`` is within a relative ``1e-6`` and an
absolute ``1e-6 (||x|| + ||w_j||)`` of the exact ``||P (x - w_j)||`` (``sqrt(k) u < 2e-7``,
``(k + 2) u < 6e-7``), and :func:`~mapreplay.memory.distance.node_dist`'s float64 sum is below the
exact ``alpha_0 ||x - w_j||`` by a relative ~``d 1.1e-16`` at most. A node is skipped only when
``acc_j`` exceeds the square of :func:`limit`'s ``L = (limit / alpha_0 + S (||x|| + maxnorm)) /
(1 - S) + 1e-30`` with ``S = 1e-5``, ten times those errors (the ``1e-30`` covers subnormal
rounding), so every skipped node's distance exceeds ``limit``. A non-finite ``acc_j`` (float32
overflows past 1.8e19 per component; the map admits values up to 1e38) never skips a node: it is
measured.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mapreplay.memory.distance import _consider

COMPONENTS = 8  # k: 8 leave ~0.4 % of HalfCheetah's nodes to measure, 4 leave ~3 %
SAMPLE = 2000  # positions the components are computed from
BLOCK = 512  # nodes a pass over the columns covers at once: 2 KiB of acc, in the L1 cache
MIN_CELLS = 32  # fewer cells are measured fast enough: no projections kept (nor their bytes)
_SLACK = 1e-5  # relative and absolute (per unit of ||x|| + max ||w_j||) slack; errors are < 1e-6
_TINY = 1e-30  # absolute slack for subnormal rounding (errors there are < 1e-44)


@numba.njit(cache=True)
def project(js, w, P, cols, maxnorm):
    """``cols[:, j] = P w_j`` (computed in float64 from the stored w, stored float32) for every
    j in ``js``, and ``maxnorm[0]`` raised to cover their ``||w_j||``."""
    k, d = P.shape
    for j in js:
        s = 0.0
        for i in range(d):
            s += np.float64(w[j, i]) * np.float64(w[j, i])
        for c in range(k):
            t = 0.0
            for i in range(d):
                t += P[c, i] * np.float64(w[j, i])
            cols[c, j] = np.float32(t)
        norm = math.sqrt(s)
        if norm > maxnorm[0]:
            maxnorm[0] = norm


@numba.njit(cache=True)
def projected(x, P):
    """``(fl32(P x), ||x||)``: the input as the pass compares it."""
    k, d = P.shape
    y = np.empty(k, np.float32)
    s = 0.0
    for i in range(d):
        s += x[i] * x[i]
    for c in range(k):
        t = 0.0
        for i in range(d):
            t += P[c, i] * x[i]
        y[c] = np.float32(t)
    return y, math.sqrt(s)


@numba.njit(cache=True, inline="always")
def _pass(y, cols, start, stop, acc):
    """``acc[j] = ||y - cols[:, j]||^2`` in float32 for ``start <= j < stop``, through views
    indexed from 0 (with offset indices the compiler does not vectorise the loop: 7x slower)."""
    a, m = acc[start:stop], stop - start
    for j in range(m):
        a[j] = 0.0
    for c in range(y.shape[0]):
        yc, col = y[c], cols[c, start:stop]
        for j in range(m):  # contiguous: vectorised
            diff = yc - col[j]
            a[j] += diff * diff


@numba.njit(cache=True)
def squared(x, P, cols, n, acc):
    """``acc[j] = ||fl32(P x) - cols[:, j]||^2`` in float32 for the n nodes; returns ``||x||``."""
    y, xnorm = projected(x, P)
    _pass(y, cols, 0, n, acc)
    return xnorm


@numba.njit(cache=True, inline="always")
def limit(bound, alpha0, xnorm, maxnorm):
    """The square that ``acc_j`` must exceed for node j to be skipped at a second-best distance
    ``bound`` (see above); infinite for an infinite bound."""
    L = (bound / alpha0 + _SLACK * (xnorm + maxnorm)) / (1.0 - _SLACK) + _TINY
    return L * L * (1.0 + 1e-12)


@numba.njit(cache=True)
def scan(T, w, ctx32, ctx16, half, alpha, P, cols, acc, maxnorm, n, best):
    """Every node against the running top two ``best`` (see above), in blocks of :data:`BLOCK`
    nodes: a block's projected squared distances in one vectorised pass (the block's ``acc``
    stays in the L1 cache), then, unless every one exceeds the bar, in ascending index order,
    every node not certainly farther than the second best measured; the second best only falls,
    and the bar with it (so a block skipped whole holds no node that a node-by-node scan would
    measure)."""
    y, xnorm = projected(T[0], P)
    bar = limit(best[3], alpha[0], xnorm, maxnorm)
    for start in range(0, n, BLOCK):
        stop = min(start + BLOCK, n)
        _pass(y, cols, start, stop, acc)
        hits, a = 0, acc[start:stop]
        for j in range(stop - start):  # a reduction the compiler vectorises (a view, as above)
            v = a[j]
            hits += (v <= bar) | (v != v) | (v == math.inf)  # not (v > bar and v < inf)
        if hits == 0:
            continue
        for j in range(start, stop):
            a = acc[j]
            if a > bar and a < math.inf:
                continue  # certainly farther than the second best (non-finite: measured)
            d2 = best[3]
            _consider(j, T, w, ctx32, ctx16, half, alpha, best)
            if best[3] < d2:
                bar = limit(best[3], alpha[0], xnorm, maxnorm)


def components(w: np.ndarray, n: int, k: int) -> np.ndarray:
    """``k`` orthonormal rows (float64): the top principal directions of an evenly spaced
    sample of at most :data:`SAMPLE` of the ``n`` positions (deterministic: no random state)."""
    X = w[: n : max(1, -(-n // SAMPLE))].astype(np.float64)
    X -= X.mean(axis=0)
    _, vecs = np.linalg.eigh(X.T @ X)  # orthonormal columns, ascending eigenvalues
    return np.ascontiguousarray(vecs[:, ::-1][:, :k].T)


class Projection:
    """``P`` and the projections ``P w_j`` of one map's nodes (float32, column-major: ``k`` values
    a node), kept up to date by the cell index where positions change; ``acc``, the pass's
    scratch (float32, one a node). Empty until the search first needs the fallback."""

    def __init__(self, dim: int, node_capacity: int):
        self.dim, self.n_at = dim, 0  # n_at: the nodes P was computed from (0: none yet)
        self.P = np.zeros((0, dim), np.float64)
        self.cols = np.zeros((0, 0), np.float32)
        self.acc = np.zeros(0, np.float32)
        self.maxnorm = np.zeros(1, np.float64)
        self._capacity = node_capacity

    @property
    def active(self) -> bool:
        return self.n_at > 0

    @property
    def nbytes(self) -> int:
        if not self.active:
            return 0
        return self.P.nbytes + self.cols.nbytes + self.acc.nbytes + self.maxnorm.nbytes

    def used_nbytes(self, n: int) -> int:
        k = self.cols.shape[0]
        return self.P.nbytes + n * (k + 1) * 4 + self.maxnorm.nbytes if self.active else 0

    def grow_nodes(self, capacity: int) -> None:
        self._capacity = capacity
        if self.active:
            cols = np.zeros((self.cols.shape[0], capacity), np.float32)
            cols[:, : self.cols.shape[1]] = self.cols
            self.cols, self.acc = cols, np.zeros(capacity, np.float32)

    def refresh(self, w: np.ndarray, n: int) -> None:
        """Compute ``P`` if there is none or the map has doubled since, and then every node's
        projection (O(n k d))."""
        if self.active and n < 2 * self.n_at:
            return
        k = min(COMPONENTS, self.dim)
        self.P = components(w, n, k)
        self.cols = np.zeros((k, self._capacity), np.float32)
        self.acc = np.zeros(self._capacity, np.float32)
        self.maxnorm = np.zeros(1, np.float64)
        self.n_at = max(n, 1)
        project(np.arange(n), w, self.P, self.cols, self.maxnorm)

    def moved(self, js: np.ndarray, w: np.ndarray) -> None:
        if self.n_at:
            project(js, w, self.P, self.cols, self.maxnorm)

    def inserted(self, j: int, w: np.ndarray) -> None:
        if self.n_at:
            project(np.array([j]), w, self.P, self.cols, self.maxnorm)

    def renamed(self, last: int, r: int) -> None:
        """The last node takes index r (swap-remove): its position, hence its projection."""
        if self.n_at:
            self.cols[:, r] = self.cols[:, last]

    def check(self, w: np.ndarray, n: int) -> bool:
        """Every stored projection is what :func:`project` computes from the node's position, and
        ``maxnorm`` covers every node's ``||w_j||``."""
        if not self.active:
            return True
        want, norm = np.zeros_like(self.cols), np.zeros(1, np.float64)
        project(np.arange(n), w, self.P, want, norm)
        return bool(np.array_equal(want[:, :n], self.cols[:, :n]) and norm[0] <= self.maxnorm[0])
