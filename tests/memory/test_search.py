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
from mapreplay.memory.map.search.cells import nearest_cell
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


def _map_of(points: np.ndarray) -> GWRReplay:
    n, d = points.shape
    mem = GWRReplay(d, 1, context_depth=0)
    mem._w[:2] = points[:2]
    for x in points[2:]:
        mem._new_node(x, np.zeros((0, d), F32), 0.0)
    return mem


def test_the_float32_filter_keeps_nodes_within_float32s_rounding_of_the_second_best():
    # 18-d nodes at (1 + k 2^-23, 1, ..., 1) from an input at 0, in a shuffled order: their sums
    # of squares, 18 + k 2^-22 and up, are one float32 value to within its rounding (its step at
    # 18 is 2^-19), and distinct in float64; the filter must skip neither of the two best
    order = [7, 2, 11, 0, 9, 5, 3, 10, 1, 6, 4, 8]
    points = np.ones((12, 18), F32)
    points[:, 0] = [F32(1.0 + k * 2.0**-23) for k in order]
    mem = _map_of(points)
    x = np.zeros((1, 18), F32)
    assert _brute(mem, x) == (3, 8, math.sqrt(18.0))  # k = 0 (index 3), then k = 1 (index 8)
    points[10, 0] = F32(1.0)  # k = 0 twice (indices 3 and 10): the tie goes to the lower index
    mem = _map_of(points)
    assert _brute(mem, x) == (3, 10, math.sqrt(18.0))
    T = x.astype(np.float64)
    assert _brute(mem, x) == top2(distances(T, *mem._nodes(), mem.alpha, np.arange(12)), None)


def test_the_float32_filter_keeps_a_best_node_whose_estimate_rounds_up():
    # from 0, node 2 at x = 1 + 2049 2^-23 has the sum x^2 = 1 + 4098.5005 2^-23, which float32
    # rounds up to 1 + 4099 2^-23; nodes 0 and 1 (x, +-2^-13) come first at 1 + 4098.6255 2^-23,
    # below that estimate: a bound at the second best's sum itself would skip the best node
    x = F32(1.0 + 2049 * 2.0**-23)
    mem = _map_of(np.array([[x, 2.0**-13], [x, -(2.0**-13)], [x, 0.0]], F32))
    assert _brute(mem, np.zeros((1, 2), F32)) == (2, 0, float(x))
    # the same below float32's normal range: x^2 = 0.6 2^-149 rounds up to 2^-149, nodes 0 and 1
    # at 0.72 2^-149 round to it too; only the filter's allowance for underflow keeps node 2
    best, worse = F32(1.0954 * 2.0**-75), F32(1.2 * 2.0**-75)
    mem = _map_of(np.array([[worse], [-worse], [best]], F32))
    assert _brute(mem, np.zeros((1, 1), F32)) == (2, 0, float(best))


def test_the_float32_filter_never_skips_an_estimate_that_overflowed():
    # differences past float32's range: the float32 sums are inf, the float64 ones are not
    big = F32(3e38)
    mem = _map_of(np.array([[-big, 0.0], [0.0, 0.0], [big, big], [-big, -big]], F32))
    b = float(big)
    # at (big, 0): nodes 1 and 2 at big (a tie: 1 first), node 0 at 2 big (inf in float32)
    assert _brute(mem, np.array([[big, 0.0]], F32)) == (1, 2, b)
    assert _brute(mem, np.array([[-big, -big]], F32)) == (3, 0, 0.0)  # then node 0 at big
    # at (big, -big): node 1 at sqrt(2) big, nodes 2 and 3 at 2 big, node 0 at sqrt(5) big
    assert _brute(mem, np.array([[big, -big]], F32)) == (1, 2, math.sqrt(b * b + b * b))


def test_the_float32_filter_is_not_used_for_an_input_float32_cannot_hold():
    # t = 1 + 0.5000001 u (u = 2^-23) rounds to 1 + u in float32, which is nearer node 3 (1 + u)
    # than node 2 (1); nodes 0 and 1 (1 + u, +-d) come first, a little farther than node 2.
    # Measured from the rounded input, node 2 would look four times farther than it is and be
    # skipped; the filter is only used where the input is float32 values
    u = 2.0**-23
    t = np.array([[1.0 + 0.5000001 * u, 0.0]])
    dy = F32(math.sqrt(3e-7) * u)  # node 0's sum, 0.4999999^2 u^2 + dy^2, exceeds node 2's
    mem = _map_of(np.array([[1 + u, dy], [1 + u, -dy], [1.0, 0.0], [1 + u, 0.0]], F32))
    assert brute_force(t, *mem._nodes(), mem.alpha, 4) == (3, 2, float(1 + u) - t[0, 0])


@pytest.mark.parametrize("scale", [1e-42, 1e-20, 1.0])
def test_the_float32_filter_is_exact_for_tiny_values_and_inputs_outside_float32(scale):
    # subnormal squares (1e-42: float32's estimates are 0 or rounded to its least step), and an
    # input with more bits than float32 holds (the filter is then not used): always the general pass
    rng = np.random.default_rng(0)
    points = (rng.integers(-3, 4, size=(40, 5)) * scale).astype(F32)
    mem = _map_of(points)
    for q in range(40):
        x = points[q] + (rng.integers(-1, 2, size=5) * scale).astype(F32) if q % 2 else points[q]
        for T in (x[None].astype(np.float64), x[None].astype(np.float64) * (1 + 2.0**-40)):
            want = top2(distances(T, *mem._nodes(), mem.alpha, np.arange(40)), None)
            assert brute_force(T, *mem._nodes(), mem.alpha, 40) == want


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


def _nearest_by_one_cell_at_a_time(T: np.ndarray, centres: np.ndarray, n_cells: int) -> int:
    """Every cell's root of its squares summed in coordinate order; the lowest index of the least."""
    roots = []
    for c in range(n_cells):
        s = 0.0
        for i in range(T.shape[1]):
            s += (T[0, i] - centres[0, c, i]) ** 2
        roots.append(math.sqrt(s))
    return min(range(n_cells), key=lambda c: (roots[c], c))


@pytest.mark.parametrize("first", [0, 1, 3, 4, 5, 8])
def test_the_nearest_cell_is_the_lowest_of_equals_in_a_group_of_four_or_after(first):
    """Cells ``first`` and ``first + 3`` tie at root 5 (3-4-0 and 0-0-5 away), the others are
    farther: the lower wins, in one group of four, across two, or in the cells after the groups."""
    T = np.zeros((1, 3))
    centres = np.full((1, 12, 3), 9.0)
    centres[0, first] = (3.0, 4.0, 0.0)
    centres[0, first + 3] = (0.0, 0.0, 5.0)
    assert nearest_cell(T, centres, 12) == first
    centres[0, first, 0] = 3.0 + 1e-9  # now the other alone
    assert nearest_cell(T, centres, 12) == first + 3


def test_the_nearest_cell_of_equal_roots_from_unequal_squares_is_the_lower():
    """5² + (6e-8)² is the float after 25, and its root is 5.0, as 25's is: cells 0 and 1 tie by
    their roots whichever holds the larger square, and cell 0 wins."""
    after = np.nextafter(25.0, 26.0)
    assert 5.0**2 + 6e-8**2 == after and math.sqrt(after) == 5.0
    T = np.zeros((1, 2))
    for near, far in (((5.0, 6e-8), (5.0, 0.0)), ((5.0, 0.0), (5.0, 6e-8))):
        centres = np.zeros((1, 5, 2))
        centres[0, :] = 7.0
        centres[0, 0], centres[0, 1] = near, far
        assert nearest_cell(T, centres, 5) == 0
        centres[0, 4], centres[0, 1] = far, (7.0, 0.0)  # the same in the cell after the group
        centres[0, 0] = (7.0, 0.0)
        centres[0, 3] = near
        assert nearest_cell(T, centres, 5) == 3


def test_the_nearest_cell_of_an_input_whose_squares_overflow_is_cell_0():
    """Every root inf (or nan): a strict ``<`` takes none, and cell 0 is kept, as before."""
    centres = np.zeros((1, 6, 2))
    assert nearest_cell(np.full((1, 2), 1e200), centres, 6) == 0
    assert nearest_cell(np.full((1, 2), np.nan), centres, 6) == 0
    centres[0, 5] = 1e200
    assert nearest_cell(np.full((1, 2), 1e200), centres, 6) == 5


@pytest.mark.parametrize("d", [1, 4, 5, 17])
def test_the_nearest_cell_is_one_cell_at_a_times_on_random_cells(d):
    rng = np.random.default_rng(d)
    for trial in range(300):
        n_cells = int(rng.integers(1, 40))
        centres = np.round(rng.normal(size=(2, n_cells + 3, d)), int(rng.integers(0, 3)))
        T = np.round(rng.normal(size=(2, d)), 1)
        assert nearest_cell(T, centres, n_cells) == _nearest_by_one_cell_at_a_time(T, centres, n_cells), trial
