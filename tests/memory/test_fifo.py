"""The FIFO baseline: exact rows, overwrite order, growth, persistence."""

from __future__ import annotations

import numpy as np

from mapreplay import FIFOReplay


def test_rows_come_back_exactly():
    mem = FIFOReplay(2, 1, seed=0)
    for i in range(10):
        mem.add([i, i], [i], [i + 1, i + 1], float(i), i == 9)
    b = mem.sample(500)
    assert len(mem) == 10 and set(b.rewards.ravel().tolist()) == set(map(float, range(10)))
    np.testing.assert_array_equal(b.states[:, 0], b.rewards[:, 0])
    np.testing.assert_array_equal(b.next_states[:, 0], b.rewards[:, 0] + 1)
    np.testing.assert_array_equal(b.dones[:, 0], (b.rewards[:, 0] == 9).astype(np.float32))


def test_oldest_rows_overwritten_past_capacity():
    mem = FIFOReplay(1, 1, capacity=4, seed=0)
    for i in range(7):
        mem.add([i], [i], [i], float(i), False)
    assert len(mem) == 4
    assert sorted(mem.rewards[:, 0].tolist()) == [3.0, 4.0, 5.0, 6.0]
    assert set(mem.sample(200).rewards.ravel().tolist()) == {3.0, 4.0, 5.0, 6.0}


def test_storage_grows_by_doubling_up_to_capacity():
    mem = FIFOReplay(17, 6, capacity=3000)
    row = (17 + 6 + 17 + 1 + 1) * 4
    assert mem.nbytes == 1024 * row
    for _ in range(1025):
        mem.add(np.zeros(17), np.zeros(6), np.zeros(17), 0.0, False)
    assert mem.nbytes == 2048 * row
    for _ in range(2000):
        mem.add(np.zeros(17), np.zeros(6), np.zeros(17), 0.0, False)
    assert mem.nbytes == 3000 * row and len(mem) == 3000


def test_save_load_same_next_batch(tmp_path):
    mem = FIFOReplay(2, 1, capacity=5, seed=3)
    for i in range(8):
        mem.add([i, 0], [i], [i, 1], float(i), False)
    mem.save(tmp_path / "f.npz")
    back = FIFOReplay.load(tmp_path / "f.npz")
    assert (back.ptr, back.size, back.capacity) == (mem.ptr, mem.size, mem.capacity)
    for x, y in zip(mem.sample(16), back.sample(16)):
        np.testing.assert_array_equal(x, y)
    mem.add([9, 0], [9], [9, 1], 9.0, False)
    back.add([9, 0], [9], [9, 1], 9.0, False)
    np.testing.assert_array_equal(mem.rewards[:5], back.rewards[:5])
