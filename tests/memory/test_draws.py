"""Compiled draws (memory/draws.py) give numpy's integers and leave the generator as numpy does;
the map's samplers draw through them the batches numpy's calls would."""

from __future__ import annotations

import pickle

import numba
import numpy as np
import pytest

from mapreplay.memory.draws import LIMIT, below, generator_pointers
from mapreplay.memory.map.edges import SlabGraph
from mapreplay.memory.map.samplers import EdgeCount, UniformNode


@numba.njit(cache=True)
def _below_each(fn, state, bounds):
    out = np.empty(len(bounds), np.int64)
    for i in range(len(bounds)):
        out[i] = below(fn, state, bounds[i])
    return out


def draws(rng: np.random.Generator, bounds: list[int]) -> list[int]:
    return _below_each(*generator_pointers(rng), np.array(bounds, np.int64)).tolist()


def test_lemire_by_hand():
    # PCG64's next_uint32 gives a 64-bit word's low half, then its high half
    words = np.random.default_rng(7).bit_generator.random_raw(2)
    lo, hi = int(words[0]) & 0xFFFFFFFF, int(words[0]) >> 32
    rng = np.random.default_rng(7)
    # n = 10: the value is the top word of w * 10; the low word falls below 2^32 mod 10 = 6 with
    # chance 6 / 2^32, so these two words are taken as they are (asserted)
    assert (lo * 10) & 0xFFFFFFFF >= 6 and (hi * 10) & 0xFFFFFFFF >= 6
    assert draws(rng, [10, 1, 10]) == [(lo * 10) >> 32, 0, (hi * 10) >> 32]  # n = 1 takes no draw
    assert rng.bit_generator.random_raw() == words[1]  # two 32-bit draws: one 64-bit word used


@pytest.mark.parametrize("seed", [0, 1, 2, 12345])
def test_the_values_and_the_state_are_numpys(seed):
    bounds = [1, 2, 3, 7, 10, 1000, 2**31 - 1, 2**31, 2**31 + 1, 3_000_000_000, LIMIT - 1, LIMIT]
    ours, theirs = np.random.default_rng(seed), np.random.default_rng(seed)
    for n in bounds:  # a scalar bound with size=, as a sampler draws its sources
        assert draws(ours, [n] * 9) == theirs.integers(0, n, size=9).tolist()
    mixed = np.random.default_rng(seed + 100).integers(1, LIMIT + 1, size=50)
    mixed[::7] = 1  # bounds of one value take no draw, in an array of bounds too
    assert draws(ours, mixed.tolist()) == theirs.integers(0, mixed).tolist()
    assert ours.bit_generator.state == theirs.bit_generator.state  # the half-used word included
    assert ours.integers(0, 10**12, size=5).tolist() == theirs.integers(0, 10**12, size=5).tolist()


def test_a_pickled_generator_has_its_own_pointers():
    rng = np.random.default_rng(3)
    copy = pickle.loads(pickle.dumps(rng))
    assert generator_pointers(rng)[1] != generator_pointers(copy)[1]
    assert draws(copy, [100] * 4) == np.random.default_rng(3).integers(0, 100, size=4).tolist()


def graph(counts: dict[int, list[int]]) -> SlabGraph:
    """Temporal edges with the given counts: node i's edges to i + 1, i + 2, ... (by hand)."""
    g = SlabGraph({"count": (np.int64, ())}, node_capacity=8, arena_capacity=16)
    for i, cs in counts.items():
        for k, c in enumerate(cs):
            g.append(i, i + 1 + k, count=c)
    return g


def sampler(cls: type, counts: dict[int, list[int]]) -> UniformNode | EdgeCount:
    s = cls(8)
    for i, cs in counts.items():
        for k, c in enumerate(cs):
            for r in range(c if cls is EdgeCount else 1):
                s.linked(i, k == 0 and r == 0)
    return s


@pytest.mark.parametrize("cls", [UniformNode, EdgeCount])
@pytest.mark.parametrize("counts", [{0: [1], 3: [2], 5: [1]}, {0: [1, 3], 2: [2], 4: [1, 1, 5]}])
def test_draw_edges_equals_numpys_draws(cls, counts):
    T, s = graph(counts), sampler(cls, counts)
    ours, theirs = np.random.default_rng(11), np.random.default_rng(11)
    for size in (1, 5, 64):
        src, slots = s.draw_edges(ours, T, size)
        src_np, slots_np = s._draw_edges_numpy(theirs, T, size)
        assert src.tolist() == src_np.tolist() and slots.tolist() == slots_np.tolist()
    assert ours.bit_generator.state == theirs.bit_generator.state
    # each slot is an edge of its source
    assert all(T.start[i] <= k < T.start[i] + T.deg[i] for i, k in zip(src, slots, strict=True))


def test_draw_edges_past_the_limit_leaves_the_rest_to_numpy():
    counts = {0: [2**31, 2**31], 2: [1, 4]}  # node 0's total, 2^32, is past LIMIT
    T, s = graph(counts), UniformNode(8)
    s.linked(0, True)
    s.linked(2, True)
    ours, theirs = np.random.default_rng(5), np.random.default_rng(5)
    src, slots = s.draw_edges(ours, T, 40)
    src_np, slots_np = s._draw_edges_numpy(theirs, T, 40)
    assert 0 in src.tolist() and src.tolist() == src_np.tolist() and slots.tolist() == slots_np.tolist()
    assert ours.bit_generator.state == theirs.bit_generator.state


def test_a_new_generator_is_noticed_and_a_pickled_sampler_forgets_the_old_one():
    counts = {0: [1, 3], 2: [2]}
    T, s = graph(counts), sampler(UniformNode, counts)
    first = np.random.default_rng(1)
    s.draw_edges(first, T, 4)
    again = np.random.default_rng(1)  # a new generator: its own state, not the first one's
    expected = s._draw_edges_numpy(np.random.default_rng(1), T, 4)[0]
    assert s.draw_edges(again, T, 4)[0].tolist() == expected.tolist()
    assert pickle.loads(pickle.dumps(s))._pointers is None
