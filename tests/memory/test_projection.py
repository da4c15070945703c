"""The search's projection-bound fallback: exact against brute force where it is taken, and its
projections kept equal to ``P w`` wherever positions change."""

from __future__ import annotations

import numpy as np
import pytest

from mapreplay import GWRReplay
from mapreplay.memory.distance import _consider, brute_force
from mapreplay.memory.projection import (
    BLOCK,
    COMPONENTS,
    MIN_CELLS,
    components,
    limit,
    project,
    scan,
    squared,
)
from mapreplay.memory.search import CellIndex

F32 = np.float32
D = 20


def _stream(seed: int, n: int = 1200) -> np.ndarray:
    """States of high intrinsic dimension (the cells' bounds prune little), then revisits."""
    rng = np.random.default_rng(seed)
    first = rng.normal(scale=0.3, size=(n, D)).astype(F32)
    again = (first[rng.integers(0, n, n)] + rng.normal(scale=0.03, size=(n, D))).astype(F32)
    return np.concatenate([first, again])


def _feed(maps: list[GWRReplay], stream: np.ndarray) -> None:
    for t in range(len(stream) - 1):
        for m in maps:
            m.add(stream[t], [0.0], stream[t + 1], float(t % 3), False)


CASES = {
    "float32": {},
    "high eps_b": {"eps_b": 0.6, "eps_n": 0.2, "habituation_threshold": 1.0},
    "float16": {"context_dtype": "float16"},
    "remove isolated": {"remove_isolated_nodes": True, "max_edge_age": 1, "eps_b": 0.5},
}


@pytest.mark.parametrize("case", CASES)
def test_fallback_is_taken_and_exact(case, monkeypatch):
    kw = {"activation_threshold": 0.5, **CASES[case]}
    fast, slow = GWRReplay(D, 1, seed=0, **kw), GWRReplay(D, 1, seed=0, **kw)
    slow._brute_below = 10**9  # brute force decides (the cells still run, and are overruled)
    swaps, remove = [], CellIndex.remove

    def counted(self, r, last):
        swaps.append(r < last)
        remove(self, r, last)

    monkeypatch.setattr(CellIndex, "remove", counted)
    _feed([fast, slow], _stream(1))
    assert (sum(swaps) > 100) == kw.get("remove_isolated_nodes", False)  # swap-removals, if any
    cells = fast.cells
    assert cells.fallbacks > 100 and cells.n_cells >= MIN_CELLS and cells.proj.active
    assert len(fast) == len(slow) > 300
    np.testing.assert_array_equal(fast.positions[: len(fast)], slow.positions[: len(slow)])
    np.testing.assert_array_equal(fast.nodes.ctx[: len(fast)], slow.nodes.ctx[: len(slow)])
    np.testing.assert_array_equal(fast.nodes.h[: len(fast)], slow.nodes.h[: len(slow)])
    # direct queries near nodes and far from them: every one takes the fallback here
    rng = np.random.default_rng(2)
    nodes, n = fast._nodes(), len(fast)
    for scale in (0.0, 0.01, 0.3, 3.0):
        for j in rng.integers(0, n, 40):
            x = fast.positions[j] + rng.normal(scale=scale, size=D)
            T = np.concatenate([x[None], rng.normal(scale=0.3, size=(fast.K, D))]).astype(F32)
            T = T.astype(np.float64)
            before = cells.fallbacks
            assert cells.search(T, nodes, fast.alpha)[:3] == brute_force(T, *nodes, fast.alpha, n)
            assert cells.fallbacks == before + 1


def test_ties_go_to_the_lower_index_in_the_fallback():
    mem = GWRReplay(D, 1, seed=0, activation_threshold=0.5)
    _feed([mem], _stream(3))
    n, nodes = len(mem), mem._nodes()
    T = np.concatenate([mem.positions[n - 1][None], mem.nodes.ctx[n - 1].astype(F32)]).astype(np.float64)
    mem.nodes.w[5] = mem.nodes.w[n - 1]  # two nodes at distance 0: the lower index wins
    mem.nodes.ctx[5] = mem.nodes.ctx[n - 1]
    mem.cells.moved(np.array([5]), nodes)
    before = mem.cells.fallbacks
    b, s, dist, _ = mem.cells.search(T, nodes, mem.alpha)
    assert mem.cells.fallbacks == before + 1
    assert (b, s, dist) == (5, n - 1, 0.0) == brute_force(T, *nodes, mem.alpha, n)


@pytest.mark.parametrize("case", ["float32", "remove isolated"])
def test_projections_equal_P_w_after_a_stream(case):
    mem = GWRReplay(D, 1, seed=0, activation_threshold=0.5, **CASES[case])
    _feed([mem], _stream(4))
    pr, n = mem.cells.proj, len(mem)
    P, cols = pr.P, pr.cols
    assert P.shape == (min(COMPONENTS, D), D) and cols.dtype == np.float32 and cols.shape[0] == len(P)
    np.testing.assert_allclose(P @ P.T, np.eye(len(P)), atol=1e-13)  # orthonormal rows
    assert pr.check(mem.positions, n)  # exactly what project() gives for every node
    w = mem.positions[:n].astype(np.float64)
    np.testing.assert_allclose(cols[:, :n], (w @ P.T).T, rtol=2**-24, atol=1e-12)  # P w_j in float32
    assert np.linalg.norm(w, axis=1).max() <= pr.maxnorm[0] * (1 + 1e-15)  # covers every node's norm
    # the bytes are counted: nbytes and the memory report include them
    assert mem.cells.nbytes >= cols.nbytes + pr.acc.nbytes + P.nbytes
    report = mem.memory_report()
    assert sum(report.values()) == mem.nbytes
    assert report["search and sampling indexes"] >= n * (len(P) + 1) * 4


def test_recomputed_when_the_map_doubles_and_after_load(tmp_path):
    mem = GWRReplay(D, 1, seed=0, activation_threshold=0.5)
    stream = _stream(5, 2500)
    n_at = []
    for t in range(0, len(stream) - 1, 50):
        _feed([mem], stream[t : t + 51])
        n_at.append(mem.cells.proj.n_at)
    steps = sorted(set(n_at) - {0})
    assert len(steps) >= 2 and all(b >= 2 * a for a, b in zip(steps, steps[1:]))  # doubled, each
    assert mem.cells.proj.check(mem.positions, len(mem))
    mem.save(tmp_path / "m.npz")
    back = GWRReplay.load(tmp_path / "m.npz")
    assert not back.cells.proj.active  # derived data: not in the file, computed when needed
    assert back.nbytes == mem.nbytes - mem.cells.proj.nbytes
    stream = _stream(6)
    _feed([mem, back], stream)
    assert back.cells.proj.active and back.cells.proj.check(back.positions, len(back))
    assert back.nbytes == mem.nbytes
    np.testing.assert_array_equal(mem.positions[: len(mem)], back.positions[: len(back)])
    np.testing.assert_array_equal(mem.sample(32).states, back.sample(32).states)


def test_components_are_orthonormal_even_from_few_or_equal_positions():
    w = np.ones((3, D), F32)
    P = components(w, 3, 8)
    np.testing.assert_allclose(P @ P.T, np.eye(8), atol=1e-13)
    cols, norm = np.zeros((8, 3), np.float32), np.zeros(1)
    project(np.arange(3), w, P, cols, norm)
    assert norm[0] == pytest.approx(np.sqrt(D), rel=1e-15)


def test_squared_and_limit_by_hand():
    """acc = ||fl32(P x) - cols||^2 in float32; the bar is (bound / alpha_0 + 1e-5 (||x|| +
    maxnorm)) / (1 - 1e-5) + 1e-30, squared."""
    P = np.eye(2, 3)
    cols = np.array([[1.0, 0.0, 3.0], [1.0, 0.0, -4.0]], np.float32)  # three nodes, k = 2
    acc = np.full(3, np.nan, np.float32)
    xnorm = squared(np.array([0.0, 0.0, 2.0]), P, cols, 3, acc)
    assert xnorm == 2.0
    np.testing.assert_array_equal(acc, np.array([2.0, 0.0, 25.0], np.float32))
    L = (1.0 / 0.5 + 1e-5 * (2.0 + 5.0)) / (1 - 1e-5) + 1e-30
    assert limit(1.0, 0.5, 2.0, 5.0) == pytest.approx(L * L, rel=1e-11)
    assert limit(np.inf, 0.5, 2.0, 5.0) == np.inf


def test_scan_skips_whole_blocks_and_reads_a_partial_last_one():
    """Nodes on a line, x = (n - 2.2, 0): with the second best already 1.2 (nodes n-1 and n-2
    measured first), the first two blocks of BLOCK nodes lie wholly beyond the bar and the
    partial last block holds the answer: n-2 at 0.2, then n-3 at 0.8 (not n-1 at 1.2)."""
    n = 2 * BLOCK + 7
    w = np.zeros((n, 2), F32)
    w[:, 0] = np.arange(n)
    ctx32, ctx16, alpha = np.zeros((n, 0, 2), F32), np.zeros((1, 1, 1), np.uint16), np.ones(1)
    P, cols, norm = np.eye(2), np.zeros((2, n), F32), np.zeros(1)
    project(np.arange(n), w, P, cols, norm)
    T = np.array([[n - 2.2, 0.0]])
    best = np.array([-1.0, -1.0, np.inf, np.inf])
    for j in (n - 1, n - 2):
        _consider(j, T, w, ctx32, ctx16, False, alpha, best)
    assert best[3] == pytest.approx(1.2)
    scan(T, w, ctx32, ctx16, False, alpha, P, cols, np.zeros(n, F32), norm[0], n, best)
    assert (int(best[0]), int(best[1])) == (n - 2, n - 3)
    assert (best[2], best[3]) == pytest.approx((0.2, 0.8))
    assert brute_force(T, w, ctx32, ctx16, False, alpha, n)[:2] == (n - 2, n - 3)


def test_fallback_is_exact_where_float32_projections_overflow():
    """States near 1e20 (the map admits up to 1e38): projected squares overflow float32 to inf
    or NaN; such nodes are measured, never skipped."""
    big = _stream(7) * np.float32(1e20)
    fast, slow = (GWRReplay(D, 1, seed=0, activation_threshold=0.5) for _ in range(2))
    slow._brute_below = 10**9
    _feed([fast, slow], big[:1500])
    assert fast.cells.fallbacks > 100 and fast.cells.proj.active
    assert not np.isfinite(fast.cells.proj.acc[: len(fast)]).all()  # the pass did overflow
    assert len(fast) == len(slow) > 300
    np.testing.assert_array_equal(fast.positions[: len(fast)], slow.positions[: len(slow)])
