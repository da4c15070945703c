"""The search's fallback where cells prune little: a lower bound from projected positions, on a grid.

Where the states fill many dimensions (HalfCheetah's 17) the cells' bounds rule out few cells:
the search would measure most nodes in full. For an orthonormal ``P`` (``k`` rows, the top
principal components of the positions) and every vector ``v``, ``||P v|| <= ||v||``, so

    dist_j >= alpha_0 ||x - w_j|| >= alpha_0 ||P x - P w_j|| >= alpha_0 ||P_2 x - P_2 w_j||

(``P_2``: the first two rows), and the projections rule out all but a few nodes; the others are
measured exactly (:func:`~mapreplay.memory.map.search.distance.consider`). Any orthonormal ``P`` keeps the
search exact, so when ``P`` is computed (the first time the map needs the fallback, again
whenever the map has doubled since) changes no result; projections are derived data, never
saved: a loaded map computes them when its search first needs them (its :attr:`nbytes` lacks
them until then).

Layout: a **snapshot** of every node's projection (float32 rows of ``k`` values) sorted by the
cell of a square grid over the first two components that holds it (``cstart[g]`` to
``cstart[g + 1]``; about :data:`PER_CELL` nodes a cell when the grid is laid out), so that a
search reads only the grid cells within the bar of the input, each a contiguous run of rows
(read node by node through a linked list the same nodes took 1.6x as long when the caches were
cold, as they are after an agent update). A grid cell's box bounds its rows' first two
coordinates, so ``alpha_0`` times the box's distance to ``P_2 x`` bounds every member at once. A node
that moves or is new leaves the snapshot (its slot is marked -1) and joins the **dirty** list,
with its projection as it is now (recomputed whenever it moves again), which a search reads
first (it holds the latest BMUs and their neighbours, near the next input);
once :data:`DIRTY_MAX` nodes are dirty, the snapshot is rebuilt from its live rows and the dirty
nodes' (a counting sort, O(n k)). A node whose projection is not finite (float32 overflows past
1.8e19 a component; the map admits values up to 1e38) is kept in an extra cell that every
search reads; an input whose projection is not finite measures every node.

Floating point, with ``u = 2^-24`` (float32's unit roundoff): ``P`` comes from ``eigh`` of a
symmetric d x d matrix, orthonormal to ~1e-15, so ``||P v|| <= (1 + 1e-14) ||v||``; ``P w_j`` and
``P x`` are computed in float64 and rounded to float32, each component off by at most ``u
||w_j||`` or ``u ||x||``; a node's float32 difference, square and sum of k = 8 terms add a
relative ``(k + 2) u`` at most, and a box's distance (float64, from float32 coordinates and box
edges widened by 1e-9 relative) is below the exact distance of its members' stored rows. So
the computed ``sqrt(acc_j)`` (and a box's distance) is within a relative ``1e-6`` and an absolute
``1e-6 (||x|| + ||w_j||)`` of (or below) the exact ``||P (x - w_j)||``, and
:func:`~mapreplay.memory.map.search.distance.node_dist`'s float64 sum is below the exact ``alpha_0 ||x -
w_j||`` by a relative ~``d 1.1e-16`` at most. A node (or a grid cell) is skipped only when its
squared distance exceeds the square of :func:`limit`'s ``L = (limit / alpha_0 + S (||x|| +
maxnorm)) / (1 - S) + 1e-30`` with ``S = 1e-5``, ten times those errors (the ``1e-30`` covers
subnormal rounding), so every skipped node's distance exceeds ``limit``. ``maxnorm`` is at least
every node's ``||w_j||`` (raised whenever a node is projected, never lowered until ``P`` is
recomputed).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mapreplay.memory.map.search.distance import consider

COMPONENTS = 8  # k: 8 leave ~0.1 % of HalfCheetah's nodes to measure, 4 leave ~1 %
SAMPLE = 2000  # positions the components are computed from
MIN_CELLS = 32  # fewer cells are measured fast enough: no projections kept (nor their bytes)
PER_CELL = 32  # nodes a grid cell holds on average when the grid is laid out
DIRTY_MAX = 256  # nodes that changed since the snapshot, read one by one, before it is rebuilt
_SLACK = 1e-5  # relative and absolute (per unit of ||x|| + max ||w_j||) slack; errors are < 1e-6
_TINY = 1e-30  # absolute slack for subnormal rounding (errors there are < 1e-44)
_BOX_WIDEN = 1e-9  # grid-cell edges widened (relative): a row on an edge lies in the box


@numba.njit(cache=True)
def project_rows(js, w, P, rows, maxnorm):
    """``rows[m] = fl32(P w_j)`` (computed in float64 from the stored w) for ``j = js[m]``, and
    ``maxnorm[0]`` raised to cover their ``||w_j||``."""
    k, d = P.shape
    for m in range(len(js)):
        j = js[m]
        s = 0.0
        for i in range(d):
            s += np.float64(w[j, i]) * np.float64(w[j, i])
        for c in range(k):
            t = 0.0
            for i in range(d):
                t += P[c, i] * np.float64(w[j, i])
            rows[m, c] = np.float32(t)
        norm = math.sqrt(s)
        if norm > maxnorm[0]:
            maxnorm[0] = norm


@numba.njit(cache=True)
def projected(x, P):
    """``(fl32(P x), ||x||)``: the input as the search compares it."""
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
def limit(bound, alpha0, xnorm, maxnorm):
    """The square that a node's ``acc_j`` must exceed for it to be skipped at a second-best
    distance ``bound`` (see above); infinite for an infinite bound."""
    L = (bound / alpha0 + _SLACK * (xnorm + maxnorm)) / (1.0 - _SLACK) + _TINY
    return L * L * (1.0 + 1e-12)


@numba.njit(cache=True, inline="always")
def _squared(y, rows, m):
    """``||y - rows[m]||^2`` in float32."""
    acc = np.float32(0.0)
    for c in range(y.shape[0]):
        diff = y[c] - rows[m, c]
        acc += diff * diff
    return acc


@numba.njit(cache=True)
def grid_cell(r0, r1, geo, shape):
    """The grid cell of a row whose first two coordinates are (r0, r1): row-major over
    ``shape = (G0, G1)`` from ``geo = (origin_0, origin_1, width)``, the outermost cells reaching to
    infinity; ``G0 * G1`` (the extra cell every search reads) when either is not finite."""
    if not (math.isfinite(r0) and math.isfinite(r1)):
        return shape[0] * shape[1]
    a = min(max(math.floor((r0 - geo[0]) / geo[2]), 0.0), shape[0] - 1.0)
    b = min(max(math.floor((r1 - geo[1]) / geo[2]), 0.0), shape[1] - 1.0)
    return int(a) * shape[1] + int(b)


@numba.njit(cache=True, inline="always")
def _edge_gap(y, i, G, origin, width):
    """How far ``y`` lies outside grid column (or row) ``i`` of ``G`` (0 inside), in float64."""
    lo = origin + i * width if i > 0 else -math.inf
    hi = origin + (i + 1) * width if i < G - 1 else math.inf
    pad = _BOX_WIDEN * (abs(origin) + (G + 1) * width)
    if y < lo - pad:
        return lo - pad - y
    if y > hi + pad:
        return y - hi - pad
    return 0.0


@numba.njit(cache=True)
def scan(
    T,
    w,
    ctx32,
    ctx16,
    half,
    alpha,
    P,
    maxnorm,
    geo,
    shape,
    cstart,
    snode,
    srows,
    dirty,
    drows,
    n_dirty,
    n,
    best,
):
    """Every node against the running top two ``best`` (see above): the dirty nodes, then the grid
    cells whose box lies within the bar, then the extra cell; in each, every node not certainly
    farther than the second best is measured. The second best only falls, and the bar with it."""
    y, xnorm = projected(T[0], P)
    for c in range(y.shape[0]):
        if not math.isfinite(y[c]):  # the input's projection overflowed: no bound holds
            for j in range(n):
                consider(j, T, w, ctx32, ctx16, half, alpha, best)
            return
    bar = limit(best[3], alpha[0], xnorm, maxnorm)
    for m in range(n_dirty):  # their projections as they are now, not the snapshot's
        a = _squared(y, drows, m)
        if a > bar and a < math.inf:
            continue
        d2 = best[3]
        consider(dirty[m], T, w, ctx32, ctx16, half, alpha, best)
        if best[3] < d2:
            bar = limit(best[3], alpha[0], xnorm, maxnorm)
    G0, G1 = shape[0], shape[1]
    span = math.sqrt(bar)  # the first two coordinates of a node to measure lie within this
    lo0, hi0, lo1, hi1 = 0, G0 - 1, 0, G1 - 1
    if span < math.inf:
        lo0 = int(min(max(math.floor((y[0] - span - geo[0]) / geo[2]) - 1.0, 0.0), G0 - 1.0))
        hi0 = int(min(max(math.floor((y[0] + span - geo[0]) / geo[2]) + 1.0, 0.0), G0 - 1.0))
        lo1 = int(min(max(math.floor((y[1] - span - geo[1]) / geo[2]) - 1.0, 0.0), G1 - 1.0))
        hi1 = int(min(max(math.floor((y[1] + span - geo[1]) / geo[2]) + 1.0, 0.0), G1 - 1.0))
    for a0 in range(lo0, hi0 + 1):
        e0 = _edge_gap(np.float64(y[0]), a0, G0, geo[0], geo[2])
        for a1 in range(lo1, hi1 + 1):
            e1 = _edge_gap(np.float64(y[1]), a1, G1, geo[1], geo[2])
            if e0 * e0 + e1 * e1 > bar:
                continue  # every row in this box is farther than the bar
            g = a0 * G1 + a1
            for s in range(cstart[g], cstart[g + 1]):
                j = snode[s]
                if j < 0:
                    continue  # moved since the snapshot: read from the dirty list
                a = _squared(y, srows, s)
                if a > bar and a < math.inf:
                    continue
                d2 = best[3]
                consider(j, T, w, ctx32, ctx16, half, alpha, best)
                if best[3] < d2:
                    bar = limit(best[3], alpha[0], xnorm, maxnorm)
    for s in range(cstart[G0 * G1], cstart[G0 * G1 + 1]):  # projections that are not finite
        if snode[s] >= 0:
            consider(snode[s], T, w, ctx32, ctx16, half, alpha, best)


@numba.njit(cache=True)
def sort_rows(nodes, rows, geo, shape, cstart, snode, srows, spos):
    """The snapshot: ``nodes`` (with their ``rows``) in grid-cell order, ascending index within a
    cell; ``spos[j]``, node j's slot."""
    cells = shape[0] * shape[1] + 1
    of = np.empty(len(nodes), np.int64)
    cstart[:] = 0
    for m in range(len(nodes)):
        of[m] = grid_cell(np.float64(rows[m, 0]), np.float64(rows[m, 1]), geo, shape)
        cstart[of[m] + 1] += 1
    for g in range(cells):
        cstart[g + 1] += cstart[g]
    fill = cstart[:cells].copy()
    for m in range(len(nodes)):
        s = fill[of[m]]
        fill[of[m]] += 1
        snode[s] = nodes[m]
        srows[s] = rows[m]
        spos[nodes[m]] = s


@numba.njit(cache=True)
def mark_dirty(js, w, P, maxnorm, snode, spos, is_dirty, dirty, drows, n_dirty):
    """Nodes ``js`` changed: out of the snapshot, into the dirty list with their projections
    (``drows``, as :func:`project_rows` computes them), ``maxnorm`` raised to cover their
    ``||w_j||``; returns the list's new length."""
    one = np.empty(1, np.int64)
    for j in js:
        m = n_dirty
        if is_dirty[j]:
            for i in range(n_dirty):  # (a short list: DIRTY_MAX at most)
                if dirty[i] == j:
                    m = i
                    break
        else:
            if spos[j] >= 0:
                snode[spos[j]] = -1
                spos[j] = -1
            is_dirty[j] = 1
            dirty[m] = j
            n_dirty += 1
        one[0] = j
        project_rows(one, w, P, drows[m : m + 1], maxnorm)
    return n_dirty


def components(w: np.ndarray, n: int, k: int) -> np.ndarray:
    """``k`` orthonormal rows (float64): the top principal directions of an evenly spaced
    sample of at most :data:`SAMPLE` of the ``n`` positions (deterministic: no random state)."""
    X = w[: n : max(1, -(-n // SAMPLE))].astype(np.float64)
    X -= X.mean(axis=0)
    _, vecs = np.linalg.eigh(X.T @ X)  # orthonormal columns, ascending eigenvalues
    return np.ascontiguousarray(vecs[:, ::-1][:, :k].T)


def layout(rows: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The grid over the first two coordinates of ``rows``: ``geo = (origin_0, origin_1,
    width)`` and ``shape = (G0, G1)``, square cells over the central 98 % of each coordinate,
    about :data:`PER_CELL` nodes a cell (a grid of one cell where the rows do not spread)."""
    r = rows[:n, :2].astype(np.float64)
    r = r[np.isfinite(r).all(axis=1)]
    if len(r) < 2:
        return np.array([0.0, 0.0, 1.0]), np.array([1, 1], np.int64)
    lo, hi = np.percentile(r, 1, axis=0), np.percentile(r, 99, axis=0)
    extent = np.maximum(hi - lo, 0.0)
    cells = max(1.0, len(r) / PER_CELL)
    if extent.min() > 0:
        width = math.sqrt(extent[0] * extent[1] / cells)
    else:  # the rows lie on a line (or a point): cells along it
        width = max(extent.max(), 1.0) / cells
    if not (math.isfinite(width) and width > 0):
        return np.array([0.0, 0.0, 1.0]), np.array([1, 1], np.int64)
    G = np.minimum(np.maximum(np.ceil(extent / width), 1), 4096).astype(np.int64)
    return np.array([lo[0], lo[1], width]), G
