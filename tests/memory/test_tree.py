"""The search's node tree: built where the cells prune little, exact against brute force, its
keys and boxes kept right wherever nodes come, move and go, its bytes counted."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mapreplay import GWRReplay
from mapreplay.memory.map.search.distance import brute_force, consider
from mapreplay.memory.map.search.nodetree import NEVER, NodeTree, directions, dirty_limit
from mapreplay.memory.map.search.tree import SLACK, _bound, _slot_bound, tree_search
from mapreplay.memory.map.search.treeops import LEAF, build

F32 = np.float32


def _stream(seed: int, d: int, n: int = 1200) -> np.ndarray:
    """States of high intrinsic dimension (the cells' bounds prune little), then revisits."""
    rng = np.random.default_rng(seed)
    first = rng.normal(scale=0.3, size=(n, d)).astype(F32)
    again = (first[rng.integers(0, n, n)] + rng.normal(scale=0.03, size=(n, d))).astype(F32)
    return np.concatenate([first, again])


def _feed(maps: list[GWRReplay], stream: np.ndarray) -> None:
    for t in range(len(stream) - 1):
        for m in maps:
            m.add(stream[t], [0.0], stream[t + 1], float(t % 3), False)


def _queries(mem: GWRReplay, rng: np.random.Generator, count: int, scale: float):
    for j in rng.integers(0, len(mem), count):
        x = mem.positions[j] + rng.normal(scale=scale, size=mem.state_dim)
        ctx = mem.nodes.ctx[j].astype(np.float64) + rng.normal(scale=scale, size=(mem.K, mem.state_dim))
        yield np.concatenate([x[None], ctx]).astype(F32).astype(np.float64)


CASES = {
    "float32": {},
    "high eps_b": {"eps_b": 0.6, "eps_n": 0.2, "habituation_threshold": 1.0},
    "float16": {"context_dtype": "float16"},
    "remove isolated": {"remove_isolated_nodes": True, "max_edge_age": 1, "eps_b": 0.5},
}


@pytest.mark.parametrize("d", [4, 20])
@pytest.mark.parametrize("case", CASES)
def test_the_tree_is_built_and_the_maps_are_brute_forces(case, d):
    """d = 4: keys are the position and first context themselves; d = 20: projected."""
    kw = {"activation_threshold": 0.5 if d == 20 else 0.9, **CASES[case]}
    fast, slow = GWRReplay(d, 1, seed=0, **kw), GWRReplay(d, 1, seed=0, **kw)
    fast.cells.tree_from = 64
    slow._brute_below = 10**9  # brute force decides
    _feed([fast, slow], _stream(1, d))
    tree = fast.cells.tree
    assert tree.active and tree.projected == (d > 8) and tree.builds >= 1
    assert len(fast) == len(slow) > 300
    for a, b in (
        (fast.positions, slow.positions),
        (fast.nodes.ctx, slow.nodes.ctx),
        (fast.nodes.h, slow.nodes.h),
    ):
        np.testing.assert_array_equal(a[: len(fast)], b[: len(slow)])
    assert tree.check(fast._nodes(), fast.alpha, len(fast))
    rng, nodes, n = np.random.default_rng(2), fast._nodes(), len(fast)
    for scale in (0.0, 0.01, 0.3, 3.0):
        for T in _queries(fast, rng, 30, scale):
            assert fast.cells.search(T, nodes, fast.alpha)[:3] == brute_force(T, *nodes, fast.alpha, n)


def test_ties_go_to_the_lower_index_in_the_tree():
    mem = GWRReplay(20, 1, seed=0, activation_threshold=0.5)
    mem.cells.tree_from = 64
    _feed([mem], _stream(3, 20))
    n, nodes = len(mem), mem._nodes()
    assert mem.cells.tree.active
    T = np.concatenate([mem.positions[n - 1][None], mem.nodes.ctx[n - 1].astype(F32)]).astype(np.float64)
    mem.nodes.w[5] = mem.nodes.w[n - 1]  # two nodes at distance 0: the lower index wins
    mem.nodes.ctx[5] = mem.nodes.ctx[n - 1]
    mem.cells.moved(np.array([5]), nodes)
    b, s, dist, _ = mem.cells.search(T, nodes, mem.alpha)
    assert (b, s, dist) == (5, n - 1, 0.0) == brute_force(T, *nodes, mem.alpha, n)


@pytest.mark.parametrize("case", ["float32", "remove isolated"])
def test_keys_boxes_and_bytes_after_a_stream(case):
    mem = GWRReplay(20, 1, seed=0, activation_threshold=0.5, **CASES[case])
    mem.cells.tree_from = 64
    _feed([mem], _stream(4, 20))
    t, n = mem.cells.tree, len(mem)
    assert t.A.shape == (2, 8, 20) and t.keys.dtype == np.float32 and t.keys.shape[::2] == (2, 8)
    for b in range(2):
        np.testing.assert_allclose(t.A[b] @ t.A[b].T, np.eye(8), atol=1e-13)  # orthonormal rows
    assert t.check(mem._nodes(), mem.alpha, n)  # every node once, its key what it is, in its boxes
    assert 0 <= t.n_dirty < dirty_limit(t.n_built)
    assert np.linalg.norm(mem.positions[:n].astype(np.float64), axis=1).max() <= t.maxnorm[0] * (1 + 1e-15)
    report = mem.memory_report()
    assert sum(report.values()) == mem.nbytes
    assert report["search and sampling indexes"] >= n * (4 + 4 + 4 * 16)


def test_at_d_4_the_tree_costs_less_than_the_positions():
    """The node tree of a map of 4-vectors: 8 bytes a node, at most 5.3 of boxes and the dirty list
    (fixed: a few bytes a node at 10k nodes, less beyond): under 16."""
    rng = np.random.default_rng(8)
    mem = GWRReplay(4, 1, seed=0, activation_threshold=0.99, habituation_threshold=1.0)
    mem.cells.tree_from = 64
    walk = (np.cumsum(rng.normal(scale=0.05, size=(12000, 4)), axis=0) % 1.0).astype(F32)
    for t in range(len(walk) - 1):
        mem.add(walk[t], [0.0], walk[t + 1], 0.0, False)
    t = mem.cells.tree
    assert t.active and not t.projected and t.keys.shape[1] == 0  # keys read from the node table
    n = len(mem)
    fixed = t.dirty.nbytes + t.dkeys.nbytes + t.lstart.nbytes + t.A.nbytes + t.maxnorm.nbytes + t.meta.nbytes
    assert (t.used_nbytes(n) - fixed) / n <= 8 + 2 * 2 * 8 * 4 / LEAF
    assert n > 10_000 and t.used_nbytes(n) / n <= 16.0


def test_the_tree_waits_for_cells_that_prune_little():
    """A map whose cells rule out all but a few (bench_memory.py's walk at d = 17: the first cell
    measured rules out the others) keeps no tree, and no bytes for it; a reserved map never
    builds one."""
    rng = np.random.default_rng(9)
    mem = GWRReplay(17, 1, seed=0, activation_threshold=0.95, habituation_threshold=1.0)
    mem.cells.tree_from = 64
    walk = np.cumsum(0.1 * rng.standard_normal((3000, 17)), axis=0).astype(F32)
    for t in range(len(walk) - 1):
        mem.add(walk[t], [0.0], walk[t + 1], 0.0, False)
    assert len(mem) > 2000 and not mem.cells.tree.active and mem.cells.tree.nbytes == 0
    reserved = GWRReplay(20, 1, seed=0, activation_threshold=0.5, context_depth=0)
    reserved.reserve(3000, 6000, 300)
    assert reserved.cells.tree.meta[2] == NEVER
    _feed([reserved], _stream(5, 20)[:2000])
    assert not reserved.cells.tree.active


def test_projected_directions_again_when_the_map_doubles():
    mem = GWRReplay(20, 1, seed=0, activation_threshold=0.5)
    mem.cells.tree_from = 64
    stream = _stream(5, 20, 2500)
    n_at = []
    for t in range(0, len(stream) - 1, 50):
        _feed([mem], stream[t : t + 51])
        n_at.append(mem.cells.tree.n_at)
    steps = sorted(set(n_at) - {0})
    assert len(steps) >= 2 and all(b >= 2 * a for a, b in zip(steps, steps[1:]))  # doubled, each
    assert mem.cells.tree.check(mem._nodes(), mem.alpha, len(mem))


def test_directions_are_orthonormal_even_from_few_or_equal_values():
    w = np.ones((3, 20), F32)
    ctx = np.ones((3, 1, 20), F32)
    A = directions((w, ctx, np.zeros((1, 1, 1), np.uint16), False), 3, 2, 8)
    for b in range(2):
        np.testing.assert_allclose(A[b] @ A[b].T, np.eye(8), atol=1e-13)


def _line(n: int, step: float = 1.0):
    """n nodes on a line, w_j = (step j, 0), no contexts; a tree over them with position keys."""
    w = np.zeros((n, 2), F32)
    w[:, 0] = step * np.arange(n)
    nodes = (w, np.zeros((n, 0, 2), F32), np.zeros((1, 1, 1), np.uint16), False)
    tree = NodeTree(2, 1, n)
    tree.build(nodes, np.ones(1), n)
    return w, nodes, tree


def test_a_search_reads_the_dirty_nodes_and_the_leaves_within_the_bar():
    """x = (n - 2.25, 0) with the second best already 1.25 (nodes n-1 and n-2 measured): the
    answer is n-2 at 0.25, then n-3 at 0.75, and leaves far away are never read (their slots name
    nodes that do not exist). A dirty node is read from its key copy: node 5 moved next to the
    input, out of its slot and into the dirty list, becomes the best."""
    n = 200
    w, nodes, t = _line(n)
    alpha = np.ones(1)
    T = np.array([[n - 2.25, 0.0]])

    def run():
        best = np.array([-1.0, -1.0, np.inf, np.inf])
        for j in (n - 1, n - 2):
            consider(j, T, *nodes, alpha, best)
        tree_search(T, *nodes, alpha, t.A, t.maxnorm, t.lo, t.hi, t.lstart, t.snode, t.keys, t.dirty, t.dkeys,
                    t.n_dirty, t.depth, best)  # fmt: skip
        return (int(best[0]), int(best[1])), (best[2], best[3])

    assert run() == ((n - 2, n - 3), (0.25, 0.75))
    far = t.lstart[len(t.lstart) // 2]
    saved = t.snode[:far].copy()
    t.snode[:far] = 10**6
    assert run()[0] == (n - 2, n - 3)
    t.snode[:far] = saved
    t.snode[t.spos[5]] = -1  # node 5 leaves its slot for the dirty list, moved next to the input
    w[5] = (n - 2.125, 0.0)
    t.spos[5], t.dirty[0], t.dkeys[0, :2], t.meta[0] = -2, 5, w[5], 1
    assert run() == ((5, n - 2), (0.125, 0.25))
    assert run()[0] == brute_force(T, *nodes, alpha, n)[:2]


def test_a_key_is_ruled_out_by_its_position_gap_only_past_the_bar_whatever_alpha():
    """Nodes at (2j, 0), x = (200, 0), weight a: node 100 at 0, then 99 and 101 tied at 2a, so 99
    (the lower index). Started from (100, 101), the bar is 2a before anything is read, and node 99
    lies exactly on it (its squared gap 4 = (2a / a)^2): a search that rules keys out by their
    squared position gap must keep it, in a leaf's slot and in the dirty list alike, for a = 0.5
    and 4."""
    n = 200
    w, nodes, t = _line(n, 2.0)
    T = np.array([[200.0, 0.0]])

    def run(start, a):
        alpha, best = np.array([a]), np.array([-1.0, -1.0, np.inf, np.inf])
        for j in start:
            consider(j, T, *nodes, alpha, best)
        tree_search(T, *nodes, alpha, t.A, t.maxnorm, t.lo, t.hi, t.lstart, t.snode, t.keys, t.dirty, t.dkeys,
                    t.n_dirty, t.depth, best)  # fmt: skip
        return (int(best[0]), int(best[1])), (best[2], best[3])

    for a in (0.5, 4.0):
        for start in ((100, 101), (101, 100), (), (0,)):
            assert run(start, a) == ((100, 99), (0.0, 2 * a)), (a, start)
    t.snode[t.spos[99]] = -1  # node 99 out of its slot and into the dirty list, with its key
    t.spos[99], t.dirty[0], t.dkeys[0, :2], t.meta[0] = -2, 99, w[99], 1
    for a in (0.5, 4.0):
        for start in ((100, 101), (101, 100), ()):
            assert run(start, a) == ((100, 99), (0.0, 2 * a)), (a, start)
        assert brute_force(T, *nodes, np.array([a]), n) == (100, 99, 0.0)


def test_a_projected_slot_is_bounded_by_both_blocks_as_a_box_is():
    """Slot 0's key: block 0 (0, 0), block 1 (0, 1); the input's key (3, 4 | 0, 0), weights 1
    and 2: squared gaps 25 and 1, so the bound is (5 (1 - S) + 2 (1 - S)) (1 - 1e-12), S the
    slack, with no norms. A block whose gap overflowed adds nothing, nor one whose slack exceeds
    its gap (a norm of 1e6 takes 10 off its root of 1). Each equals the boxes' bound of the same
    gaps."""
    y = np.array([3.0, 4.0, 0.0, 0.0])
    keys = np.zeros((2, 3, 2), F32)
    keys[1, 0] = (0, 1)
    keys[1, 1] = (np.inf, 0)
    keys[1, 2] = (0, 1)
    alpha, zero = np.array([1.0, 2.0]), np.zeros(2)
    S = SLACK
    cases = [  # slot, norms, the gaps, the bound
        (
            0,
            zero,
            (25.0, 1.0),
            (0.0 + 1.0 * (5.0 * (1.0 - S) - 0.0) + 2.0 * (1.0 * (1.0 - S) - 0.0)) * (1.0 - 1e-12),
        ),
        (1, zero, (25.0, np.inf), (0.0 + 1.0 * (5.0 * (1.0 - S) - 0.0)) * (1.0 - 1e-12)),
        (2, np.array([0.0, 1e6]), (25.0, 1.0), (0.0 + 1.0 * (5.0 * (1.0 - S) - 0.0)) * (1.0 - 1e-12)),
    ]
    for slot, norms, gaps, want in cases:
        got = _slot_bound(y, keys, slot, alpha, norms, zero)
        assert got == want, slot
        assert got == _bound(np.array(gaps), alpha, norms, zero, True)


def test_a_search_started_from_any_node_gives_the_same_two_ties_to_the_lower_index():
    """x = (100.5, 0) lies halfway between nodes 100 and 101 and 1.5 from 99 and 102: the answer
    is (100, 101) at 0.5 wherever the search starts (the step starts from the previous BMU):
    from nothing, the higher of the tie, the lower, a far node, and both far ends; with nodes 0
    to 3 dirty (the oldest of the dirty list; the newest are read first), the same."""
    n = 200
    w, nodes, t = _line(n)
    alpha = np.ones(1)
    T = np.array([[100.5, 0.0]])

    def run(start):
        best = np.array([-1.0, -1.0, np.inf, np.inf])
        for j in start:
            consider(j, T, *nodes, alpha, best)
        tree_search(T, *nodes, alpha, t.A, t.maxnorm, t.lo, t.hi, t.lstart, t.snode, t.keys, t.dirty, t.dkeys,
                    t.n_dirty, t.depth, best)  # fmt: skip
        return (int(best[0]), int(best[1])), (best[2], best[3])

    starts = [(), (101,), (100,), (7,), (0, n - 1), (101, 100), (102, 99)]
    for start in starts:
        assert run(start) == ((100, 101), (0.5, 0.5)), start
    for m, j in enumerate((0, 1, 2, 3)):  # dirty: out of their slots, keys copied
        t.snode[t.spos[j]] = -1
        t.spos[j], t.dirty[m], t.dkeys[m, :2] = -2 - m, j, w[j]
    t.meta[0] = 4
    for start in starts:
        assert run(start) == ((100, 101), (0.5, 0.5)), start
    w[2] = t.dkeys[2, :2] = (100.5, 0.0)  # a dirty node moved to the input itself, then a tie with it
    assert run((101,)) == ((2, 100), (0.0, 0.5))
    w[3] = t.dkeys[3, :2] = (100.5, 0.0)
    assert run((3,)) == ((2, 3), (0.0, 0.0))


def test_a_slot_is_bounded_by_its_first_context_where_positions_do_not_tell():
    """Every node at the same position (0, 0), node j's first context (j, 0), its second (0, 0):
    against x = (0, 0) with contexts (30.25, 0), (0, 0), dist_j = |30.25 - j|, and only the first
    context's term tells nodes apart (the slots' bound takes it where the position's term is
    within the bar). The answer is (30, 31) at 0.25 and 0.75, from any start, in one leaf (40
    nodes) and in a tree of 16 leaves (400 nodes)."""
    for n in (40, 400):
        w = np.zeros((n, 2), F32)
        ctx = np.zeros((n, 2, 2), F32)
        ctx[:, 0, 0] = np.arange(n)
        nodes = (w, ctx, np.zeros((1, 1, 1), np.uint16), False)
        t = NodeTree(2, 3, n)
        t.build(nodes, np.ones(3), n)
        assert not t.projected and t.k == 4 and t.depth == (0 if n == 40 else 4)
        T = np.array([[0.0, 0.0], [30.25, 0.0], [0.0, 0.0]])
        for start in ((), (0,), (n - 1,), (0, n - 1), (31, 30)):
            best = np.array([-1.0, -1.0, np.inf, np.inf])
            for j in start:
                consider(j, T, *nodes, np.ones(3), best)
            tree_search(T, *nodes, np.ones(3), t.A, t.maxnorm, t.lo, t.hi, t.lstart, t.snode, t.keys,
                        t.dirty, t.dkeys, t.n_dirty, t.depth, best)  # fmt: skip
            assert (int(best[0]), int(best[1]), best[2], best[3]) == (30, 31, 0.25, 0.75), (n, start)
        assert brute_force(T, *nodes, np.ones(3), n) == (30, 31, 0.25)


def test_build_puts_every_node_in_one_slot_of_a_leaf_inside_every_box_above():
    rng = np.random.default_rng(6)
    n, k = 500, 3
    Y = rng.normal(size=(n, k)).astype(F32)
    keys0 = Y.copy()
    depth = 4
    lo, hi = np.zeros((31, k), F32), np.zeros((31, k), F32)  # 16 leaves
    lstart, snode, spos = np.zeros(17, np.int64), np.full(n, -1, np.int32), np.full(n, -1, np.int32)
    build(np.arange(n), Y, depth, np.ones(k), lo, hi, lstart, snode, spos, np.zeros((1, 0, k), F32))
    assert sorted(snode.tolist()) == list(range(n)) and (spos[snode] == np.arange(n)).all()
    sizes = np.diff(lstart)  # (n / 16 each)
    assert sizes.min() >= n // 16 - 1 and sizes.max() <= n // 16 + 1
    for leaf in range(16):
        for j in snode[lstart[leaf] : lstart[leaf + 1]]:
            t = 15 + leaf
            while True:
                assert (keys0[j] >= lo[t]).all() and (keys0[j] <= hi[t]).all()
                if t == 0:
                    break
                t = (t - 1) // 2


def test_keys_that_overflow_float32_are_measured_never_skipped():
    """States near 1e38 in every component (the map admits them): projected keys overflow float32
    to inf; such nodes bound nothing, and are measured."""
    big = np.clip(_stream(7, 20)[:1500] * np.float32(3e37), -9e37, 9e37).astype(F32)
    big[::7] = 9e37  # norms of 4e38 along the top direction: past float32's 3.4e38
    fast, slow = (GWRReplay(20, 1, seed=0, activation_threshold=0.5) for _ in range(2))
    fast.cells.tree_from = 64
    slow._brute_below = 10**9
    _feed([fast, slow], big)
    t = fast.cells.tree
    assert t.active and np.isinf(t.keys[:, : len(fast)]).any()
    assert len(fast) == len(slow) > 300
    np.testing.assert_array_equal(fast.positions[: len(fast)], slow.positions[: len(slow)])


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    remove=st.booleans(),
    eps_b=st.sampled_from([0.1, 0.6]),
    d=st.sampled_from([3, 12]),
)
def test_invariants_every_node_once_in_a_slot_or_dirty(seed, remove, eps_b, d):
    """Under random streams (nodes moving a little or a lot, some removed): every node is once in
    a slot, inside every box above it, or in the dirty list, every key what it should be, and the
    search is brute force's."""
    kw = {"remove_isolated_nodes": True, "max_edge_age": 1} if remove else {}
    mem = GWRReplay(d, 1, seed=seed, activation_threshold=0.5 if d > 8 else 0.97, eps_b=eps_b, **kw)
    mem.cells.tree_from = 64
    stream = _stream(seed, d)
    for t in range(0, len(stream) - 1, 600):
        _feed([mem], stream[t : t + 601])
        if not mem.cells.tree.active:  # (where the cells prune well enough: built here)
            mem.cells.tree.build(mem._nodes(), mem.alpha, len(mem))
            mem._args = None
        assert mem.cells.tree.check(mem._nodes(), mem.alpha, len(mem))
    nodes, n = mem._nodes(), len(mem)
    for T in _queries(mem, np.random.default_rng(seed), 10, 0.05):
        assert mem.cells.search(T, nodes, mem.alpha)[:3] == brute_force(T, *nodes, mem.alpha, n)
