"""A pickled map (how SB3 saves its replay buffer) comes back whole and goes on exactly as the
original: the compiled input's entry point and the tables' views are rebuilt, not pickled."""

import pickle

import numpy as np

from mapreplay import CoverageReplay, GWRReplay


def feed(mem, steps, seed):
    rng = np.random.default_rng(seed)
    s = np.zeros(mem.state_dim, np.float32)
    for t in range(steps):
        s2 = (s + rng.normal(scale=0.3, size=mem.state_dim)).astype(np.float32)
        mem.add(s, rng.uniform(-1, 1, mem.action_dim), s2, float(t % 7), t % 50 == 49)
        s = s2


def test_a_pickled_map_goes_on_exactly_as_the_original():
    a = GWRReplay(3, 2, seed=4, activation_threshold=0.6)
    feed(a, 300, seed=0)
    b = pickle.loads(pickle.dumps(a))
    assert (len(b), b.num_edges) == (len(a), a.num_edges)
    feed(a, 200, seed=1)
    feed(b, 200, seed=1)
    assert len(b) == len(a) and len(a) > 2
    np.testing.assert_array_equal(b.positions, a.positions)  # b's own tables moved: not stale copies
    for x, y in zip(a.sample(32), b.sample(32), strict=True):
        np.testing.assert_array_equal(x, y)


def test_a_pickled_coverage_memory_goes_on_exactly_as_the_original():
    a = CoverageReplay(3, 2, capacity=120, seed=2)
    feed(a, 200, seed=0)
    b = pickle.loads(pickle.dumps(a))
    feed(a, 150, seed=1)
    feed(b, 150, seed=1)
    assert len(a) == len(b) == 120
    np.testing.assert_array_equal(b.node_of_rows(), a.node_of_rows())
    for x, y in zip(a.sample(32), b.sample(32), strict=True):
        np.testing.assert_array_equal(x, y)
