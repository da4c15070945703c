"""The search's fallback where cells prune little: a lower bound from projected positions.

Where the states fill many dimensions (HalfCheetah's 17) the cells' bounds rule out few cells:
the search would measure most nodes in full. For an orthonormal ``P`` (``k`` rows, the top
principal components of the positions) and every vector ``v``, ``||P v|| <= ||v||``, so

    dist_j >= alpha_0 ||x - w_j|| >= alpha_0 ||P x - P w_j||,

and a pass over the stored ``P w_j`` (``k`` values a node, ``k = min(8, d)``) rules out all but
a few nodes; the others are measured exactly (:func:`~mapreplay.memory.search._consider`). Any
orthonormal ``P`` keeps the search exact, so when ``P`` is computed (the first time the map
needs the fallback, again whenever the map has doubled since) changes no result; projections are
derived data, never saved: a loaded map computes them when its search first needs them (its
:attr:`nbytes` lacks them until then).

Floating point: ``P`` comes from ``eigh`` of a symmetric d x d matrix, orthonormal to ~1e-15,
so ``||P v|| <= (1 + 1e-14) ||v||``; ``P w_j`` and ``P x`` are summed in float64 from the stored
float32 positions, each component off by at most ~``d eps (||x|| or ||w_j||)`` with ``eps =
1.1e-16``, so ``||P x - P w_j||`` as computed differs from the exact ``||P (x - w_j)||`` by at most
~``sqrt(k) d eps (||x|| + ||w_j||)`` (< 1e-12 (||x|| + ||w_j||) while ``d < 1000``) and the
exact value exceeds ``||x - w_j||`` by at most the relative 1e-14; :func:`node_dist`'s float64
sum is below the exact ``alpha_0 ||x - w_j||`` by a relative ~``d eps`` at most. The bound is
therefore shrunk by a relative 1e-9 (``_WIDEN``, as the cells' bounds) and by an absolute
``1e-11 (||x|| + ||w_j||)`` (``_SLACK``), each orders of magnitude above those errors, so it
stays below every node's distance as :func:`node_dist` computes it.
"""

from __future__ import annotations

import math

import numba
import numpy as np

COMPONENTS = 8  # k: 8 leave ~0.4 % of HalfCheetah's nodes to measure, 4 leave ~3 %
SAMPLE = 2000  # positions the components are computed from
MIN_CELLS = 32  # fewer cells are measured fast enough: no projections kept (nor their bytes)
_WIDEN = 1e-9  # relative narrowing of the bound (the errors above are ~1e-14 relative)
_SLACK = 1e-11  # absolute narrowing per unit of ||x|| + ||w_j|| (the errors are < 1e-12 of it)


@numba.njit(cache=True)
def project(js, w, P, proj):
    """``proj[j] = (P w_j, ||w_j||)`` for every j in ``js``, in float64 from the stored w."""
    k, d = P.shape
    for j in js:
        s = 0.0
        for i in range(d):
            s += np.float64(w[j, i]) * np.float64(w[j, i])
        for c in range(k):
            t = 0.0
            for i in range(d):
                t += P[c, i] * np.float64(w[j, i])
            proj[j, c] = t
        proj[j, k] = math.sqrt(s)


@numba.njit(cache=True)
def query(x, P):
    """``(P x, ||x||)`` for the input's position ``x`` (float64)."""
    k, d = P.shape
    y = np.empty(k + 1)
    s = 0.0
    for i in range(d):
        s += x[i] * x[i]
    for c in range(k):
        t = 0.0
        for i in range(d):
            t += P[c, i] * x[i]
        y[c] = t
    y[k] = math.sqrt(s)
    return y


@numba.njit(cache=True)
def candidates(x, P, proj, n, alpha0, limit):
    """The nodes (ascending) whose lower bound of ``alpha_0 ||x - w_j||`` as :func:`node_dist`
    computes it (see above) does not exceed ``limit``, and their bounds."""
    y = query(x, P)
    k = P.shape[0]
    idx, lb = np.empty(n, np.int64), np.empty(n)
    m = 0
    for j in range(n):
        s = 0.0
        for c in range(k):
            diff = y[c] - proj[j, c]
            s += diff * diff
        b = alpha0 * (math.sqrt(s) * (1.0 - _WIDEN) - _SLACK * (y[k] + proj[j, k]))
        if b <= limit:
            idx[m], lb[m] = j, b
            m += 1
    return idx[:m], lb[:m]


def components(w: np.ndarray, n: int, k: int) -> np.ndarray:
    """``k`` orthonormal rows (float64): the top principal directions of an evenly spaced
    sample of at most :data:`SAMPLE` of the ``n`` positions (deterministic: no random state)."""
    X = w[: n : max(1, -(-n // SAMPLE))].astype(np.float64)
    X -= X.mean(axis=0)
    _, vecs = np.linalg.eigh(X.T @ X)  # orthonormal columns, ascending eigenvalues
    return np.ascontiguousarray(vecs[:, ::-1][:, :k].T)


class Projection:
    """``P`` and the projections ``(P w_j, ||w_j||)`` of one map's nodes (float64, ``k + 1`` a
    node), kept up to date by the cell index where positions change. Empty until the search
    first needs the fallback."""

    def __init__(self, dim: int, node_capacity: int):
        self.dim, self.n_at = dim, 0  # n_at: the nodes P was computed from (0: none yet)
        self.P = np.zeros((0, dim), np.float64)
        self.proj = np.zeros((0, 1), np.float64)
        self._capacity = node_capacity

    @property
    def active(self) -> bool:
        return self.n_at > 0

    @property
    def nbytes(self) -> int:
        return self.P.nbytes + self.proj.nbytes

    def used_nbytes(self, n: int) -> int:
        return self.P.nbytes + n * self.proj.shape[1] * 8 if self.active else 0

    def grow_nodes(self, capacity: int) -> None:
        self._capacity = capacity
        if self.active:
            new = np.zeros((capacity, self.proj.shape[1]), np.float64)
            new[: len(self.proj)] = self.proj
            self.proj = new

    def refresh(self, w: np.ndarray, n: int) -> None:
        """Compute ``P`` if there is none or the map has doubled since, and then every node's
        projection (O(n k d))."""
        if self.active and n < 2 * self.n_at:
            return
        k = min(COMPONENTS, self.dim)
        self.P = components(w, n, k)
        self.proj = np.zeros((self._capacity, k + 1), np.float64)
        self.n_at = max(n, 1)
        project(np.arange(n), w, self.P, self.proj)

    def moved(self, js: np.ndarray, w: np.ndarray) -> None:
        if self.n_at:
            project(js, w, self.P, self.proj)

    def inserted(self, j: int, w: np.ndarray) -> None:
        if self.n_at:
            project(np.array([j]), w, self.P, self.proj)

    def renamed(self, last: int, r: int) -> None:
        """The last node takes index r (swap-remove): its position, hence its projection."""
        if self.n_at:
            self.proj[r] = self.proj[last]

    def check(self, w: np.ndarray, n: int) -> bool:
        """Every stored projection is what :func:`project` computes from the node's position."""
        if not self.active:
            return True
        want = np.zeros_like(self.proj)
        project(np.arange(n), w, self.P, want)
        return bool(np.array_equal(want[:n], self.proj[:n]))
