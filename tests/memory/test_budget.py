"""capacity_bytes=: the capacity each memory takes from a byte budget (by hand), the budget holding
after every add, the units and the refusals."""

from __future__ import annotations

import numpy as np
import pytest

from mapreplay import CoverageReplay, FIFOReplay, ReservoirReplay
from mapreplay.memory.budget import parse_bytes

# d = 3, A = 2. A plain row: states, next states (3 each) and actions (2) in the storage dtype,
# reward and done float32: 8 * 4 + 8 = 40 bytes in float32, 8 * 2 + 8 = 24 in float16.
# A compact row: state and action (5) in the dtype, reward float32 (4), and, counted at its
# largest (every row a chain end), a side-table entry: next state (3) in the dtype, an int32 row
# number and a uint8 done: 5 * 4 + 4 + 12 + 4 + 1 = 41 bytes in float32, 5 * 2 + 4 + 6 + 4 + 1 = 25.
BY_HAND = [
    (FIFOReplay, {}, "float32", 1000, 25),  # 25 * 40 = 1000
    (FIFOReplay, {}, "float32", 999, 24),
    (FIFOReplay, {}, "float16", 1000, 41),  # 41 * 24 = 984; 42 * 24 = 1008
    (FIFOReplay, {"compact": True}, "float32", 1000, 24),  # 24 * 41 = 984; 25 * 41 = 1025
    (FIFOReplay, {"compact": True}, "float16", 1000, 40),  # 40 * 25 = 1000
    (ReservoirReplay, {}, "float32", 1000, 25),
    (ReservoirReplay, {}, "float16", 1007, 41),
    (FIFOReplay, {}, "float32", 200_000, 5000),  # past the first 1,024 rows: a full store is still C rows
]


@pytest.mark.parametrize(("cls", "layout", "dtype", "budget", "rows"), BY_HAND)
def test_the_capacity_a_budget_gives_by_hand(cls, layout, dtype, budget, rows):
    mem = cls(3, 2, capacity_bytes=budget, storage_dtype=dtype, **layout)
    assert mem.capacity == rows and mem.capacity_bytes == budget
    assert mem.full_nbytes_now() <= budget < cls(3, 2, capacity=rows + 1, storage_dtype=dtype,
                                                 **layout).full_nbytes_now()  # fmt: skip


def test_the_coverage_capacity_by_hand():
    # 326 rows of 40 bytes; the row index: 4 bytes a row and 8 a node slot; each node's nearest
    # node and its distance: 12 a node slot. The map (max_nodes = 326 // 16 = 20, reserved for 21
    # nodes, in at least 64 node slots): 48 bytes a node slot (position 12, habituation and done 8,
    # search links 8, temporal-edge heads 12, neighbour-list head 4, sampler 4), 2 edge records a
    # node (42, 20 bytes each), one search cell per 8 nodes (at least 4, 44 bytes each: centre 24,
    # radius 8, list head, count and moves 12), and 256 bytes of empty temporal arena.
    rows, slots = 326, 64
    total = rows * 40 + (4 * rows + 8 * slots) + 12 * slots + (256 + 48 * slots + 20 * 42 + 44 * 4)
    assert total == 19_968
    mem = CoverageReplay(3, 2, capacity_bytes=20_000)
    assert (mem.capacity, mem.max_nodes, mem.full_nbytes_now()) == (326, 20, 19_968)
    assert mem.nbytes <= 20_000  # (the map and its index are allocated from the start)
    assert CoverageReplay(3, 2, capacity=327).full_nbytes_now() == 20_012


@pytest.mark.parametrize("make", [
    lambda: FIFOReplay(3, 2, capacity_bytes=3000),
    lambda: FIFOReplay(3, 2, capacity_bytes=3000, compact=True),
    lambda: FIFOReplay(3, 2, capacity_bytes="3kB", storage_dtype="float16", compact=True),
    lambda: ReservoirReplay(3, 2, capacity_bytes=3000, storage_dtype="float16"),
    lambda: CoverageReplay(3, 2, capacity_bytes=30_000, storage_dtype="float16"),
])  # fmt: skip
def test_the_budget_holds_after_every_add_through_filling_and_wrapping(make):
    mem = make()
    rng = np.random.default_rng(0)
    s = np.zeros(3, np.float32)
    for t in range(3 * mem.capacity + 50):  # fills, grows, wraps; short episodes: many chain ends
        s2 = (s + rng.normal(size=3)).astype(np.float32)
        mem.add(s, rng.normal(size=2), s2, 1.0, t % 3 == 2)
        assert mem.nbytes <= mem.capacity_bytes, t
        s = np.zeros(3, np.float32) if t % 3 == 2 else s2
    assert len(mem) == mem.capacity


@pytest.mark.parametrize(("text", "value"), [
    ("3.5MB", 3_500_000), ("3520000", 3_520_000), ("3_520_000", None), ("1 kB", 1000), ("2KiB", 2048),
    ("1.5MiB", 1_572_864), ("1GB", 10**9), ("1GiB", 2**30), ("12B", 12), (" 7 MB ", 7_000_000),
    (3_520_000, 3_520_000), (np.int64(5), 5),
])  # fmt: skip
def test_units(text, value):
    if value is None:
        with pytest.raises(ValueError, match="must be a number of bytes with an optional unit"):
            parse_bytes(text)
    else:
        assert parse_bytes(text) == value


@pytest.mark.parametrize(("text", "message"), [
    ("3.5QB", r"unknown unit 'QB' in '3.5QB'; the units are B, kB, MB, GB, KiB, MiB, GiB"),
    ("3.5KB", r"unknown unit 'KB'"),  # SI's k is lower case; KiB is 1024
    ("1.5B", r"must be a whole number of bytes; '1.5B' is 1.5 bytes"),
    ("0", r"must be from 1 byte to below 2\*\*62 bytes; got '0'"),
    (-5, r"must be from 1 byte"),
    (2.5, r"must be an integer number of bytes or a string such as '3.5MB'; got 2.5"),
    (True, r"must be an integer number of bytes"),
    ("MB", r"must be a number of bytes with an optional unit"),
])  # fmt: skip
def test_bad_budgets_are_refused_in_one_line(text, message):
    with pytest.raises(ValueError, match=message) as err:
        FIFOReplay(3, 2, capacity_bytes=text)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("cls", [FIFOReplay, ReservoirReplay, CoverageReplay])
def test_a_budget_too_small_for_one_row_and_both_sizes_are_refused(cls):
    message = (
        r"capacity_bytes 39 holds no row: a \w+ \(state_dim 3, action_dim 2, float32\) of one row takes "
    )
    with pytest.raises(ValueError, match=message + r"[\d,]+ bytes"):
        cls(3, 2, capacity_bytes=39)
    with pytest.raises(ValueError, match="give capacity or capacity_bytes, not both; got capacity=10 and "
                                         "capacity_bytes='1MB'"):  # fmt: skip
        cls(3, 2, capacity=10, capacity_bytes="1MB")


def test_a_budget_survives_save_and_load(tmp_path):
    for mem in (FIFOReplay(3, 2, capacity_bytes="2kB", storage_dtype="float16"), ReservoirReplay(3, 2,
                capacity_bytes=2000), CoverageReplay(3, 2, capacity_bytes="30kB")):  # fmt: skip
        mem.add(np.ones(3), np.ones(2), np.ones(3), 1.0, False)
        mem.save(tmp_path / "m.npz")
        back = type(mem).load(tmp_path / "m.npz")
        assert (back.capacity, back.capacity_bytes, back.storage_dtype, back.nbytes) == (
            mem.capacity, mem.capacity_bytes, mem.storage_dtype, mem.nbytes)  # fmt: skip
