"""The cell search: exact against brute force on every kind of map, and its invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from brute import top2
from mapreplay import GWRReplay
from mapreplay.memory.map.search import MIN_SPLIT
from mapreplay.memory.map.search.distance import brute_force, distances

F32 = np.float32


def _brute(mem: GWRReplay, target: np.ndarray) -> tuple[int, int, float]:
    return brute_force(target.astype(np.float64), *mem._nodes(), mem.alpha, len(mem))


def _queries(mem: GWRReplay, rng: np.random.Generator, m: int, scale: float):
    d, K = mem.state_dim, mem.K
    pos = mem.positions[rng.integers(0, len(mem), m)]
    for x in (pos + rng.normal(scale=scale, size=pos.shape)).astype(F32):
        yield np.concatenate([x[None], rng.normal(scale=scale, size=(K, d)).astype(F32)])


def _walk(mem: GWRReplay, rng: np.random.Generator, steps: int, scale: float, pull: float = 1.0) -> None:
    """A random walk; ``pull`` < 1 draws it back to the origin, so that it revisits."""
    s = rng.normal(size=mem.state_dim).astype(F32)
    for _ in range(steps):
        s2 = (pull * s + rng.normal(scale=scale, size=mem.state_dim)).astype(F32)
        mem.add(s, rng.uniform(-1, 1, mem.action_dim), s2, float(rng.normal()), False)
        s = s2


def test_brute_force_is_the_two_smallest_by_distance_then_index():
    mem = GWRReplay(1, 1, context_depth=0)
    mem._w[:2] = [[2.0], [0.0]]
    for x in ([1.0], [3.0], [-1.0]):  # nodes 2, 3, 4
        mem._new_node(np.array(x, F32), np.zeros((0, 1), F32), 0.0)
    # at 1.0: nodes 0 (2.0), 1 (0.0) and 2 (1.0) are at 1, 1, 0: BMU 2, then 0 before 1 (ties)
    assert _brute(mem, np.array([[1.0]], F32)) == (2, 0, 0.0)
    assert mem._bmus(np.array([[1.0]], F32)) == (2, 0, 0.0)
    assert mem._bmus(np.array([[-0.5]], F32)) == (1, 4, 0.5)


def test_brute_force_without_contexts_takes_the_positions_alone():
    # K = 0 (the coverage memory's map) has its own pass: by hand, alpha_0 = 1 and a tie
    mem = GWRReplay(2, 1, context_depth=0)
    mem._w[:2] = [[3.0, 4.0], [0.0, 0.0]]
    for x in ([6.0, 8.0], [0.0, 0.0], [3.0, 0.0]):  # nodes 2, 3, 4
        mem._new_node(np.array(x, F32), np.zeros((0, 2), F32), 0.0)
    assert list(mem.alpha) == [1.0]
    # at (0, 0): nodes 1 and 3 at 0 (1 first: ties to the lower index), 4 at 3, 0 at 5, 2 at 10
    assert _brute(mem, np.array([[0.0, 0.0]], F32)) == (1, 3, 0.0)
    # at (3, 1): node 4 at 1, node 0 at 3, nodes 1 and 3 at sqrt(10)
    assert _brute(mem, np.array([[3.0, 1.0]], F32)) == (4, 0, 1.0)
    assert _brute(mem, np.array([[6.0, 9.0]], F32)) == (2, 0, 1.0)


@pytest.mark.parametrize("d", [1, 3, 18])
def test_brute_force_without_contexts_is_the_general_distance_bit_for_bit(d):
    # the same float64 sums as node_dist's, so the same two nodes and the same distance, ties included
    rng = np.random.default_rng(d)
    mem = GWRReplay(d, 1, context_depth=0)
    for _ in range(300):
        mem._new_node(rng.normal(size=d).astype(F32), np.zeros((0, d), F32), 0.0)
    mem._w[7] = mem._w[3]  # a tie
    for q in range(60):
        x = mem._w[3] if q % 5 == 0 else (mem._w[q] + rng.normal(scale=0.1, size=d)).astype(F32)
        T = x[None].astype(np.float64)
        want = top2(distances(T, *mem._nodes(), mem.alpha, np.arange(len(mem))), None)
        assert _brute(mem, x[None]) == want


def test_exact_on_a_200k_node_map():
    """Nodes placed straight into the map (a random walk with contexts), 200k of them: the
    search against brute force on queries near and far from the nodes."""
    rng = np.random.default_rng(0)
    d, K, n = 6, 2, 200_000
    mem = GWRReplay(d, 1, context_depth=K, seed=0)
    walk = np.cumsum(rng.normal(scale=0.05, size=(n, d)), axis=0).astype(F32)
    ctx = (walk[:, None, :] + rng.normal(scale=0.05, size=(n, K, d))).astype(F32)
    for j in range(n - 2):
        mem._new_node(walk[j], ctx[j], 0.0, mem.cells.cell_of[j // 2] if j else 0)
    assert len(mem) == n and mem.cells.n_cells > 100
    mem.cells.check(n)
    assert mem.cells.covers(mem._nodes(), n)
    for scale in (0.01, 0.5, 5.0):
        for target in _queries(mem, rng, 20, scale):
            assert mem._bmus(target) == _brute(mem, target)


@pytest.mark.parametrize(
    "kwargs, scale",
    [
        (dict(activation_threshold=0.9, eps_b=0.9, eps_n=0.5), 0.3),  # nodes that move a lot
        (dict(activation_threshold=0.9, remove_isolated_nodes=True, max_edge_age=2), 0.05),  # removal
        (dict(activation_threshold=0.97, context_depth=4), 0.05),  # dense: contexts decide
        (dict(activation_threshold=0.8, context_depth=0), 0.3),  # plain GWR
        (dict(activation_threshold=0.9, context_dtype="float16"), 0.3),
    ],
)
def test_exact_against_brute_force_while_the_map_grows(kwargs, scale):
    rng = np.random.default_rng(1)
    mem = GWRReplay(4, 1, habituation_threshold=1.0, seed=0, **kwargs)
    for _ in range(6):
        _walk(mem, rng, 400, scale, pull=0.95)
        n = len(mem)
        mem.cells.check(n)
        assert mem.cells.covers(mem._nodes(), n)
        for target in _queries(mem, rng, 25, scale):
            assert mem._bmus(target) == _brute(mem, target)
    if kwargs.get("remove_isolated_nodes"):
        assert mem.num_transitions < 2400  # nodes (and their transitions) were removed
    assert mem.cells.n_cells > 1 and len(mem) > 300


def test_same_map_with_the_search_and_with_brute_force():
    rng = np.random.default_rng(2)
    fast, slow = GWRReplay(5, 1, seed=0), GWRReplay(5, 1, seed=0)
    slow._brute_below = 10**9
    walk = np.cumsum(rng.normal(scale=0.3, size=(3000, 5)), axis=0).astype(F32)
    for t in range(len(walk) - 1):
        for m in (fast, slow):
            m.add(walk[t], [0.0], walk[t + 1], 0.0, False)
    assert len(fast) == len(slow) > 1000
    np.testing.assert_array_equal(fast.positions, slow.positions)
    assert all(np.array_equal(a, b) for a, b in zip(fast.sample(64), slow.sample(64)))


def test_cells_split_past_their_limit_and_stay_consistent_through_save(tmp_path):
    rng = np.random.default_rng(4)
    mem = GWRReplay(3, 1, activation_threshold=0.99, habituation_threshold=1.0, seed=0)
    _walk(mem, rng, 3 * MIN_SPLIT, 0.5)
    counts = mem.cells.count[: mem.cells.n_cells]
    limit = max(MIN_SPLIT, math.isqrt(len(mem)) // 2)  # the split rule
    assert mem.cells.n_cells > 1 and counts.sum() == len(mem) and counts.max() <= limit
    mem.save(tmp_path / "m.npz")
    back = GWRReplay.load(tmp_path / "m.npz")
    assert back.cells.n_cells == mem.cells.n_cells and back.nbytes == mem.nbytes
    for a, b in zip(back.cells.state(len(back)).values(), mem.cells.state(len(mem)).values()):
        np.testing.assert_array_equal(a, b)


def test_a_file_with_broken_cells_is_refused(tmp_path):
    from mapreplay.memory.base import MemoryFileError

    mem = GWRReplay(3, 1, seed=0)
    _walk(mem, np.random.default_rng(5), 200, 0.5)
    mem.save(tmp_path / "m.npz")
    with np.load(tmp_path / "m.npz") as f:
        arrays = {k: f[k] for k in f.files}
    arrays["cell_next"] = arrays["cell_next"].copy()
    arrays["cell_next"][arrays["cell_head"][0]] = arrays["cell_head"][0]  # a list that loops
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(MemoryFileError, match="search cell"):
        GWRReplay.load(tmp_path / "bad.npz")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    a_t=st.floats(0.5, 0.99),
    eps_b=st.floats(0.0, 1.0),
    remove=st.booleans(),
    scale=st.sampled_from([0.01, 0.2, 2.0]),
)
def test_invariants_every_node_in_one_cell_and_radii_bound_it(seed, a_t, eps_b, remove, scale):
    rng = np.random.default_rng(seed)
    mem = GWRReplay(3, 1, activation_threshold=a_t, habituation_threshold=1.0, eps_b=eps_b,
                    remove_isolated_nodes=remove, max_edge_age=3, seed=seed)  # fmt: skip
    _walk(mem, rng, 300, scale)
    n = len(mem)
    mem.cells.check(n)  # every node listed once, in the cell it names; counts match
    assert mem.cells.covers(mem._nodes(), n)  # every block of every node within its cell's radius
    for target in _queries(mem, rng, 5, scale):
        assert mem._bmus(target) == top2(mem._dist(target, slice(0, n)), None)
