"""Every memory is a ``ReplayMemory``, ``end_chain`` included: the training loop calls it at
every episode's end whichever memory it trains from."""

from __future__ import annotations

import numpy as np
import pytest

from mapreplay import FIFOReplay, ReplayMemory, ReservoirReplay


class _NoEndChain:
    state_dim = action_dim = 1

    def add(self, state, action, next_state, reward, done): ...
    def sample(self, batch_size): ...
    def __len__(self):
        return 0

    nbytes = 0

    def save(self, path): ...


def test_a_memory_without_end_chain_is_not_a_replay_memory():
    assert not isinstance(_NoEndChain(), ReplayMemory)


@pytest.mark.parametrize("cls", [FIFOReplay, ReservoirReplay])
def test_end_chain_of_the_row_memories_changes_nothing_and_checks_its_chain(cls):
    a, b = cls(2, 1, capacity=8, seed=3), cls(2, 1, capacity=8, seed=3)
    for t in range(5):
        for mem in (a, b):
            mem.add([t, 0.5], [0.25], [t + 1, 0.5], 1.0, False)
        a.end_chain()
        a.end_chain(7)
    assert len(a) == len(b) == 5
    assert all(np.array_equal(x, y) for x, y in zip(a.sample(16), b.sample(16)))
    for bad in (-1, 1.5, "0", True):
        with pytest.raises(ValueError, match="chain must be an integer from 0 to 2\\*\\*63 - 1"):
            a.end_chain(bad)
