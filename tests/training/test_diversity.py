"""batch_diversity: exact distances on hand-made states, 16 batches averaged, the memory's
generator left as it was."""

import math

import numpy as np
import pytest

from mapreplay.memory import Batch, FIFOReplay, GWRReplay, ReservoirReplay
from mapreplay.training.diversity import batch_diversity, mean_pairwise_distance


def test_mean_pairwise_distance_by_hand():
    # pairs: (0, 1) 5, (0, 2) 0, (1, 2) 5
    assert mean_pairwise_distance(np.array([[0, 0], [3, 4], [0, 0]], np.float32)) == 10 / 3
    assert mean_pairwise_distance(np.array([[1.0, 1.0]] * 4)) == 0.0
    assert math.isnan(mean_pairwise_distance(np.zeros((1, 3))))


class Stub:
    """A memory whose batches alternate between two known ones."""

    def __init__(self):
        self.rng = np.random.default_rng(0)
        self.calls = 0

    def __len__(self):
        return 2

    def sample(self, batch_size):
        self.calls += 1
        self.rng.random()  # draws, as a real memory does
        s = np.array([[0, 0], [3, 4]] if self.calls % 2 else [[0, 0], [6, 8]], np.float32)
        z = np.zeros((2, 1), np.float32)
        return Batch(s, z, s, z, z)


def test_sixteen_batches_are_averaged_and_the_generator_restored():
    mem = Stub()
    before = mem.rng.bit_generator.state
    assert batch_diversity(mem, 2) == (5 + 10) / 2  # 8 batches at distance 5, 8 at 10
    assert mem.calls == 16 and mem.rng.bit_generator.state == before
    assert batch_diversity(mem, 2, batches=3) == (5 + 10 + 5) / 3


@pytest.mark.parametrize("make", [
    lambda: FIFOReplay(3, 1, capacity=50, seed=1),
    lambda: ReservoirReplay(3, 1, capacity=20, seed=1),
    lambda: GWRReplay(3, 1, activation_threshold=0.9, seed=1),
])  # fmt: skip
def test_measuring_changes_no_later_batch(make):
    mem, twin = make(), make()
    rng = np.random.default_rng(0)
    assert math.isnan(batch_diversity(mem, 8))  # nothing to sample yet
    s = rng.random(3)
    for _ in range(60):
        a, s2 = rng.random(1), rng.random(3)
        for m in (mem, twin):
            m.add(s, a, s2, float(a[0]), 0.0)
        s = s2
    value = batch_diversity(mem, 8)
    assert value > 0 and value == batch_diversity(mem, 8)  # the same batches each time
    for x, y in zip(mem.sample(32), twin.sample(32), strict=True):
        np.testing.assert_array_equal(x, y)


def test_a_single_row_has_no_spread():
    mem = FIFOReplay(2, 1, capacity=10)
    mem.add([1, 2], [0], [1, 2], 0.0, 0.0)
    assert batch_diversity(mem, 64) == 0.0
