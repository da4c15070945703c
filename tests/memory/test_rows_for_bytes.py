"""``rows_for_bytes``: the capacity of a FIFO or reservoir that fits a byte budget (what
``capacity = "match-bytes:<setting>"`` in a sweep resolves to), checked against real buffers."""

import numpy as np
import pytest

from mapreplay.memory import FIFOReplay, ReservoirReplay
from mapreplay.memory.rows import Rows


def filled(cls, d, a, capacity, rows):
    mem = cls(d, a, capacity=capacity, seed=0)
    z = np.zeros(d, np.float32)
    for _ in range(rows):
        mem.add(z, np.zeros(a), z, 0.0, 0.0)
    return mem


@pytest.mark.parametrize(
    "d, a, nbytes, rows",
    [
        (4, 1, 44 * 1000, 1000),  # InvertedPendulum: (4 + 1 + 4 + 1 + 1) float32 = 44 B a row
        (4, 1, 44 * 1000 + 43, 1000),
        (4, 1, 44 * 1000 - 1, 999),
        (4, 1, 44, 1),
        (10, 2, 96 * 159_748 + 32, 159_748),  # Reacher: 96 B a row
        (18, 6, 3_520_000, 20_000),  # HalfCheetah with a task flag: 176 B a row, 20k rows
    ],
)
def test_rows_for_bytes_by_hand(d, a, nbytes, rows):
    assert FIFOReplay.rows_for_bytes(d, a, nbytes) == rows
    assert ReservoirReplay.rows_for_bytes(d, a, nbytes) == rows


@pytest.mark.parametrize("cls", [FIFOReplay, ReservoirReplay])
def test_the_capacity_found_fits_and_one_more_row_does_not(cls):
    budget = 44 * 1500 + 20
    cap = cls.rows_for_bytes(4, 1, budget)
    assert cap == 1500
    full = filled(cls, 4, 1, cap, cap)
    assert full.nbytes == 44 * 1500 <= budget
    assert filled(cls, 4, 1, cap + 1, cap + 1).nbytes == 44 * 1501 > budget


def test_nbytes_at_follows_the_growth_of_a_real_buffer():
    # capacity 5000 filled to 1500 rows: 1024 rows grown by 1.25 to 1280, then 1600
    assert Rows.nbytes_at(4, 1, 5000, 1500) == 1600 * 44 == filled(FIFOReplay, 4, 1, 5000, 1500).nbytes
    # an empty store allocates no row (issue 25); its first add allocates 1024
    assert Rows.nbytes_at(4, 1, 5000, 0) == 0 == FIFOReplay(4, 1, capacity=5000).nbytes
    assert Rows.nbytes_at(4, 1, 5000, 1) == 1024 * 44 == filled(FIFOReplay, 4, 1, 5000, 1).nbytes
    assert Rows.nbytes_at(4, 1, 300, 300) == 300 * 44 == filled(ReservoirReplay, 4, 1, 300, 500).nbytes


@pytest.mark.parametrize(
    "nbytes, message",
    [(43, "43 bytes hold no row: a row of state_dim 4, action_dim 1 takes 44 bytes"),
     (-1, "nbytes must be a non-negative integer; got -1"),
     (4.4e4, "nbytes must be a non-negative integer; got 44000.0"),
     (True, "nbytes must be a non-negative integer; got True")],
)  # fmt: skip
def test_bad_budgets_are_refused(nbytes, message):
    with pytest.raises(ValueError, match=f"^{message}$"):
        FIFOReplay.rows_for_bytes(4, 1, nbytes)


def test_bad_dims_are_refused():
    with pytest.raises(ValueError, match="state_dim must be a positive integer; got 0"):
        ReservoirReplay.rows_for_bytes(0, 1, 1000)
