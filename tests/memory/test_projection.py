"""The search's projection-bound fallback: exact against brute force where it is taken, and its
projections kept equal to ``P w`` wherever positions change."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mapreplay import GWRReplay
from mapreplay.memory.map.search import CellIndex
from mapreplay.memory.map.search.distance import brute_force, consider
from mapreplay.memory.map.search.scan import (
    COMPONENTS,
    DIRTY_MAX,
    MIN_CELLS,
    components,
    grid_cell,
    layout,
    limit,
    project_rows,
    projected,
    scan,
    sort_rows,
)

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
    P, srows = pr.P, pr.srows
    assert P.shape == (min(COMPONENTS, D), D) and srows.dtype == np.float32 and srows.shape[1] == len(P)
    np.testing.assert_allclose(P @ P.T, np.eye(len(P)), atol=1e-13)  # orthonormal rows
    assert pr.check(mem.positions, n)  # every node once, its row what project_rows() gives
    assert 0 <= pr.n_dirty < DIRTY_MAX
    w = mem.positions[:n].astype(np.float64)
    clean = np.flatnonzero(pr.is_dirty[:n] == 0)
    np.testing.assert_allclose(srows[pr.spos[clean]], w[clean] @ P.T, rtol=2**-24, atol=1e-12)  # float32
    assert np.linalg.norm(w, axis=1).max() <= pr.maxnorm[0] * (1 + 1e-15)  # covers every node's norm
    # the bytes are counted: nbytes and the memory report include them
    assert mem.cells.nbytes >= srows.nbytes + pr.snode.nbytes + pr.spos.nbytes + P.nbytes
    report = mem.memory_report()
    assert sum(report.values()) == mem.nbytes
    assert report["search and sampling indexes"] >= n * (len(P) + 2) * 4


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
    rows, norm = np.zeros((3, 8), np.float32), np.zeros(1)
    project_rows(np.arange(3), w, P, rows, norm)
    assert norm[0] == pytest.approx(np.sqrt(D), rel=1e-15)


def test_projected_and_limit_by_hand():
    """y = fl32(P x) and ||x||; the bar is (bound / alpha_0 + 1e-5 (||x|| + maxnorm)) / (1 - 1e-5)
    + 1e-30, squared."""
    y, xnorm = projected(np.array([3.0, 0.0, 4.0]), np.eye(2, 3))
    assert xnorm == 5.0 and y.dtype == np.float32
    np.testing.assert_array_equal(y, np.array([3.0, 0.0], np.float32))
    L = (1.0 / 0.5 + 1e-5 * (2.0 + 5.0)) / (1 - 1e-5) + 1e-30
    assert limit(1.0, 0.5, 2.0, 5.0) == pytest.approx(L * L, rel=1e-11)
    assert limit(np.inf, 0.5, 2.0, 5.0) == np.inf


def test_grid_layout_and_cells_by_hand():
    """100 rows spread over [0, 10) x [0, 5): cells of about PER_CELL = 32 rows, square, from the
    1st percentile; rows outside fall in the outermost cells; a row that is not finite goes to
    the extra cell G0 * G1."""
    rows = np.zeros((100, 2), F32)
    rows[:, 0] = np.linspace(0, 10, 100)
    rows[:, 1] = np.tile(np.linspace(0, 5, 10), 10)
    geo, shape = layout(rows, 100)
    lo0, hi0 = np.percentile(rows[:, 0].astype(np.float64), [1, 99])
    lo1, hi1 = np.percentile(rows[:, 1].astype(np.float64), [1, 99])
    width = np.sqrt((hi0 - lo0) * (hi1 - lo1) / (100 / 32))
    np.testing.assert_allclose(geo, [lo0, lo1, width])
    assert tuple(shape) == (int(np.ceil((hi0 - lo0) / width)), int(np.ceil((hi1 - lo1) / width))) == (3, 2)
    assert grid_cell(lo0 + 0.1, lo1 + 0.1, geo, shape) == 0
    assert grid_cell(lo0 + width + 0.1, lo1 + width + 0.1, geo, shape) == 1 * 2 + 1
    assert grid_cell(-100.0, 100.0, geo, shape) == 0 * 2 + 1  # clamped into the outermost cells
    assert grid_cell(100.0, -100.0, geo, shape) == 2 * 2 + 0
    assert grid_cell(np.inf, 0.0, geo, shape) == grid_cell(np.nan, 0.0, geo, shape) == 6


def _line(n: int):
    """n nodes on a line, w_j = (j, 0), no contexts; their projections (P = I) in a snapshot on a
    grid of cells 10 wide along the line."""
    w = np.zeros((n, 2), F32)
    w[:, 0] = np.arange(n)
    ctx32, ctx16, alpha = np.zeros((n, 0, 2), F32), np.zeros((1, 1, 1), np.uint16), np.ones(1)
    P, rows, norm = np.eye(2), np.zeros((n, 2), F32), np.zeros(1)
    project_rows(np.arange(n), w, P, rows, norm)
    geo, shape = np.array([0.0, -1.0, 10.0]), np.array([-(-n // 10), 1], np.int64)
    cstart, snode, srows, spos = (np.zeros(shape[0] + 2, np.int64), np.full(n, -1, np.int32),
                                  np.zeros((n, 2), F32), np.full(n, -1, np.int32))  # fmt: skip
    sort_rows(np.arange(n), rows, geo, shape, cstart, snode, srows, spos)
    return w, (ctx32, ctx16, False), alpha, (P, norm, geo, shape, cstart, snode, srows, spos)


def test_snapshot_sorts_nodes_by_grid_cell():
    w, _, _, (P, norm, geo, shape, cstart, snode, srows, spos) = _line(25)
    np.testing.assert_array_equal(cstart, [0, 10, 20, 25, 25])  # three cells, the extra one empty
    np.testing.assert_array_equal(snode, np.arange(25))
    np.testing.assert_array_equal(srows, w)
    np.testing.assert_array_equal(spos, np.arange(25))


def test_scan_reads_only_the_cells_within_the_bar_and_the_dirty_nodes():
    """x = (n - 2.25, 0) with the second best already 1.25 (nodes n-1 and n-2 measured): only the
    last cell lies within the bar, and it holds the answer, n-2 at 0.25 then n-3 at 0.75. A
    dirty node is read from its position, not from the snapshot: node 5 marked dirty and moved
    to (n - 2.125, 0) becomes the best, although its snapshot row was far away."""
    n = 45
    w, (ctx32, ctx16, half), alpha, (P, norm, geo, shape, cstart, snode, srows, spos) = _line(n)
    T = np.array([[n - 2.25, 0.0]])

    def run(dirty):
        best = np.array([-1.0, -1.0, np.inf, np.inf])
        for j in (n - 1, n - 2):
            consider(j, T, w, ctx32, ctx16, half, alpha, best)
        assert best[3] == 1.25
        drows = np.zeros((len(dirty), 2), F32)
        project_rows(np.array(dirty, np.int64), w, P, drows, np.zeros(1))  # as mark_dirty stores them
        scan(T, w, ctx32, ctx16, half, alpha, P, norm[0], geo, shape, cstart, snode, srows,
             np.array(dirty, np.int64), drows, len(dirty), n, best)  # fmt: skip
        return (int(best[0]), int(best[1])), (best[2], best[3])

    ids, dists = run([])
    assert ids == (n - 2, n - 3) and dists == (0.25, 0.75)
    snode[0:10] = 99999  # the first cells are never read: a node id there would break consider
    snode[10:40] = 99999
    assert run([])[0] == (n - 2, n - 3)
    snode[:40] = np.arange(40)
    snode[5], w[5] = -1, (n - 2.125, 0.0)  # node 5 moved (out of the snapshot) next to the input
    ids, dists = run([5])
    assert ids == (5, n - 2) and dists == (0.125, 0.25)
    assert ids == brute_force(T, w, ctx32, ctx16, half, alpha, n)[:2]


def test_projections_that_overflow_float32_are_always_measured():
    """d = 20: a node at 1e38 in every component projects to inf on P's first row (all
    1/sqrt(20)): it goes to the extra cell, which every search reads; an input there projects to
    inf as well, and then every node is measured."""
    d, n = 20, 30
    w = np.zeros((n, d), F32)
    w[:, 1] = np.arange(n)
    w[n - 1] = 1e38
    P = np.zeros((2, d))
    P[0] = 1 / np.sqrt(d)
    P[1, 0], P[1, 1] = 1 / np.sqrt(2), -1 / np.sqrt(2)  # orthogonal to the first row
    rows, norm = np.zeros((n, 2), F32), np.zeros(1)
    project_rows(np.arange(n), w, P, rows, norm)
    assert np.isinf(rows[n - 1, 0]) and np.isfinite(rows[: n - 1]).all()
    geo, shape = layout(rows, n)
    extra = int(shape.prod())
    cstart, snode, srows, spos = (np.zeros(extra + 2, np.int64), np.full(n, -1, np.int32),
                                  np.zeros((n, 2), F32), np.full(n, -1, np.int32))  # fmt: skip
    sort_rows(np.arange(n), rows, geo, shape, cstart, snode, srows, spos)
    assert list(snode[cstart[extra] : cstart[extra + 1]]) == [n - 1]
    ctx32, ctx16, alpha = np.zeros((n, 0, d), F32), np.zeros((1, 1, 1), np.uint16), np.ones(1)
    for x in (w[n - 1].astype(np.float64) * 0.999, w[3].astype(np.float64) + 0.25):
        T = x[None]
        best = np.array([-1.0, -1.0, np.inf, np.inf])
        consider(0, T, w, ctx32, ctx16, False, alpha, best)
        consider(1, T, w, ctx32, ctx16, False, alpha, best)
        scan(T, w, ctx32, ctx16, False, alpha, P, norm[0], geo, shape, cstart, snode, srows,
             np.zeros(0, np.int64), np.zeros((0, 2), F32), 0, n, best)  # fmt: skip
        assert (int(best[0]), int(best[1])) == brute_force(T, w, ctx32, ctx16, False, alpha, n)[:2]
    assert int(best[0]) == 3


def test_fallback_is_exact_where_float32_projections_overflow():
    """States near 1e20 (the map admits up to 1e38): projected squares overflow float32 to inf
    or NaN; such nodes are measured, never skipped."""
    big = _stream(7) * np.float32(1e20)
    fast, slow = (GWRReplay(D, 1, seed=0, activation_threshold=0.5) for _ in range(2))
    slow._brute_below = 10**9
    _feed([fast, slow], big[:1500])
    assert fast.cells.fallbacks > 100 and fast.cells.proj.active
    # projections past sqrt(float32 max) = 1.8e19: their squared distances overflow to inf
    assert np.abs(fast.cells.proj.srows[: len(fast)]).max() > 2e19
    assert len(fast) == len(slow) > 300
    np.testing.assert_array_equal(fast.positions[: len(fast)], slow.positions[: len(slow)])


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), remove=st.booleans(), eps_b=st.sampled_from([0.1, 0.6]))
def test_invariants_every_node_once_in_the_snapshot_or_dirty(seed, remove, eps_b):
    """Under random streams (nodes moving a little or a lot, some removed): every node is once
    in the snapshot, in the grid cell of its row, or in the dirty list, every row is P w_j, and
    the search is brute force's."""
    kw = {"remove_isolated_nodes": True, "max_edge_age": 1} if remove else {}
    mem = GWRReplay(D, 1, seed=seed, activation_threshold=0.5, eps_b=eps_b, **kw)
    stream = _stream(seed)
    for t in range(0, len(stream) - 1, 600):
        _feed([mem], stream[t : t + 601])
        pr = mem.cells.proj
        assert not pr.active or pr.check(mem.positions, len(mem))
    assert pr.active
    nodes, n = mem._nodes(), len(mem)
    rng = np.random.default_rng(seed)
    for j in rng.integers(0, n, 10):
        x = mem.positions[j] + rng.normal(scale=0.05, size=D)
        T = np.concatenate([x[None], rng.normal(scale=0.3, size=(mem.K, D))]).astype(F32).astype(np.float64)
        assert mem.cells.search(T, nodes, mem.alpha)[:3] == brute_force(T, *nodes, mem.alpha, n)
