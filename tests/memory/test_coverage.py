"""CoverageReplay: which rows it keeps (class-balanced reservoir over the map's nodes), the map's
node limit, the index's invariants, determinism, files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mapreplay import CoverageReplay, MemoryFileError
from mapreplay.memory.coverage.sizes import BRUTE_NODES


def test_two_far_clusters_keep_the_exact_rows_by_hand():
    # d = 1; every input is habituated enough to insert (h_T = 1); a_T starts at 1, so any state
    # not exactly on a node gets one. Each transition's reward is its step, to tell the rows apart.
    seed = 4
    mem = CoverageReplay(1, 1, capacity=5, max_nodes=2, habituation_threshold=1.0, seed=seed)
    add = lambda t, x: mem.add([x], [0.0], [x], float(t), False)  # noqa: E731
    # t0: 0.0 gets a node; the map (2 random first nodes + it) is over its limit of 2: the
    #     highest empty node (1) goes, and the new node takes its index: cluster A is node 1
    # t1, t2: 0.0 again: on node 1 exactly (activation 1, no insertion)
    for t in range(3):
        add(t, 0.0)
    assert mem.num_nodes == 2 and mem.node_counts.tolist() == [0, 3]
    # t3: 100.0 gets a node; the random node 0, empty, goes: cluster B is node 0. t4: on it
    add(3, 100.0)
    add(4, 100.0)
    assert mem.node_counts.tolist() == [2, 3] and len(mem) == 5 and mem.merges == 0
    # t5: full. B's transition replaces a random row of the fullest node, A's (node 1). Node 1's
    # rows lie in the index as [2, 0, 1] (each row appended to node 0 before them moved node 1's
    # first row to its end), and the draw is the memory's first: place 2 of 3, row 1
    assert np.random.default_rng(seed).integers(0, 3) == 2
    add(5, 100.0)
    assert mem.node_counts.tolist() == [3, 2]
    assert sorted(mem.rows.rewards[:5, 0].tolist()) == [0.0, 2.0, 3.0, 4.0, 5.0]
    assert mem.rows.rewards[1, 0] == 5.0 and mem.rows.states[1, 0] == 100.0  # row 1 holds t5 now
    # t6, t7: B's node is now the fullest, so B's new rows replace B's old ones: A keeps rows 0, 2
    add(6, 100.0)
    add(7, 100.0)
    assert mem.node_counts.tolist() == [3, 2]
    kept = dict(zip(mem.rows.rewards[:5, 0].tolist(), mem.node_of_rows().tolist()))
    assert {t for t, node in kept.items() if node == 1} == {0.0, 2.0}
    assert sorted(t for t, node in kept.items() if node == 0) == [3.0, 4.0, 7.0]


def test_the_node_limit_holds_and_each_new_region_gets_a_node():
    mem = CoverageReplay(2, 1, capacity=60, max_nodes=4, seed=1)
    rng = np.random.default_rng(0)
    # a stream that keeps moving on: 12 regions, each farther from the last than any two before it
    # (a region gets a node when it lies farther from the map than the map's closest two nodes,
    # which merging makes its resolution; regions equally spaced would merge into one another)
    for region in range(12):
        centre = np.array([10.0 * region**2, 0.0])
        for _ in range(20):
            s = centre + rng.normal(size=2) * 0.5
            mem.add(s, [0.0], s, 0.0, False)
            assert mem.num_nodes <= 4
        pos = mem.map.positions
        near = np.flatnonzero(np.linalg.norm(pos - centre, axis=1) < 5.0)
        assert len(near) >= 1, region  # the region just entered has a node of its own
        assert mem.node_counts[near].sum() >= 1
    assert mem.merges > 0 and mem.activation_threshold < 1.0
    assert mem.nbytes <= mem.full_nbytes_now()


def test_sampling_by_node_gives_each_node_with_rows_an_equal_share():
    mem = CoverageReplay(1, 1, capacity=40, max_nodes=2, habituation_threshold=1.0, seed=0, sampling="node")
    for _ in range(30):
        mem.add([0.0], [0.0], [0.0], 0.0, False)  # node A: 30 rows
    for _ in range(3):
        mem.add([100.0], [0.0], [100.0], 1.0, False)  # node B: 3 rows
    b = mem.sample(20_000)
    share_b = float((b.rewards == 1.0).mean())
    assert abs(share_b - 0.5) < 0.02  # by row it would be 3/33
    row = CoverageReplay(1, 1, capacity=40, max_nodes=2, habituation_threshold=1.0, seed=0)
    for _ in range(30):
        row.add([0.0], [0.0], [0.0], 0.0, False)
    for _ in range(3):
        row.add([100.0], [0.0], [100.0], 1.0, False)
    assert abs(float((row.sample(20_000).rewards == 1.0).mean()) - 3 / 33) < 0.01


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 6), st.floats(-1, 1)), min_size=1, max_size=120),
       st.integers(4, 30), st.integers(2, 5))  # fmt: skip
def test_every_row_is_in_exactly_one_node_and_the_counts_add_up(steps, capacity, max_nodes):
    mem = CoverageReplay(2, 1, capacity=capacity, max_nodes=min(max_nodes, capacity), seed=0)
    for region, jitter in steps:
        s = np.array([10.0 * region + jitter, jitter])
        mem.add(s, [jitter], s, jitter, False)
        mem.index.check()  # each row in use once, groups end to end in node order
        counts = mem.node_counts
        assert len(counts) == mem.num_nodes <= mem.max_nodes
        assert int(counts.sum()) == len(mem) == min(mem.seen, capacity)
        nodes = mem.node_of_rows()
        assert np.array_equal(np.bincount(nodes, minlength=mem.num_nodes), counts)


def _stream(n, seed=0):
    rng = np.random.default_rng(seed)
    s = np.zeros(3)
    for t in range(n):
        s2 = s + rng.normal(size=3) * (3.0 if t % 40 == 0 else 0.3)
        yield s, rng.normal(size=2), s2, float(rng.normal()), t % 25 == 24
        s = s2


def test_the_same_seed_and_inputs_give_the_same_memory_and_batches():
    a, b = (CoverageReplay(3, 2, capacity=200, seed=9, storage_dtype="float16") for _ in range(2))
    c = CoverageReplay(3, 2, capacity=200, seed=10, storage_dtype="float16")
    for tr in _stream(1500):
        for m in (a, b, c):
            m.add(*tr)
    assert a.merges > 0
    assert all(np.array_equal(x, y) for x, y in zip(a.sample(64), b.sample(64)))
    assert np.array_equal(a.node_of_rows(), b.node_of_rows())
    assert not all(np.array_equal(x, y) for x, y in zip(a.sample(64), c.sample(64)))


def test_the_map_is_searched_by_brute_force_and_keeps_what_its_cells_would(tmp_path):
    # brute force below BRUTE_NODES nodes (the cells prune little on a small reserved map): the
    # same exact search, so the same rows, nodes and file as a map searched through its cells
    fast, cells = (CoverageReplay(3, 2, capacity=160, seed=4) for _ in range(2))
    cells.map._brute_below = 0
    assert fast.map._brute_below == BRUTE_NODES
    for tr in _stream(1500, 3):
        fast.add(*tr)
        cells.add(*tr)
    assert fast.merges > 0 and fast.merges == cells.merges
    assert np.array_equal(fast.node_of_rows(), cells.node_of_rows())
    assert np.array_equal(fast.map.positions, cells.map.positions)
    fast.save(tmp_path / "f.npz")
    cells.save(tmp_path / "c.npz")
    with np.load(tmp_path / "f.npz") as f, np.load(tmp_path / "c.npz") as c:
        assert f.files == c.files and all(np.array_equal(f[k], c[k]) for k in f.files)
    assert CoverageReplay.load(tmp_path / "c.npz").map._brute_below == BRUTE_NODES


@pytest.mark.parametrize("sampling", ["row", "node"])
def test_save_load_and_continue_exactly(tmp_path, sampling):
    mem = CoverageReplay(3, 2, capacity=150, seed=2, sampling=sampling)
    stream = list(_stream(1200, 1))
    for tr in stream[:600]:
        mem.add(*tr)
    mem.save(tmp_path / "c.npz")
    back = CoverageReplay.load(tmp_path / "c.npz")
    assert (back.nbytes, back.merges, back.activation_threshold, len(back)) == (
        mem.nbytes, mem.merges, mem.activation_threshold, len(mem))  # fmt: skip
    for tr in stream[600:]:
        mem.add(*tr)
        back.add(*tr)
    assert all(np.array_equal(x, y) for x, y in zip(mem.sample(64), back.sample(64)))
    assert np.array_equal(mem.node_of_rows(), back.node_of_rows())
    assert np.array_equal(mem.map.positions, back.map.positions)


def test_memory_report_sums_to_nbytes():
    mem = CoverageReplay(3, 2, capacity=100)
    for tr in _stream(70):
        mem.add(*tr)
    report = mem.memory_report()
    assert list(report) == ["states", "actions", "next states", "rewards", "dones", "map", "index",
                            "unused capacity"]  # fmt: skip
    assert sum(report.values()) == mem.nbytes
    assert report["states"] == 70 * 3 * 4 and report["map"] == mem.map.nbytes


def _rewrite(path, out, meta_change=None, arrays_change=None):
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    meta = json.loads(str(arrays.pop("meta")))
    if meta_change:
        meta_change(meta)
    if arrays_change:
        arrays_change(arrays)
    np.savez(out, meta=np.array(json.dumps(meta)), **arrays)


@pytest.mark.parametrize(("meta_change", "arrays_change", "message"), [
    (lambda m: m.update(size=7), None, "size 7 does not fit"),
    (lambda m: m.update(a_T=2.0), None, r"a_T must be a number in \[0, activation_threshold\]"),
    (lambda m: m.update(sampling="edge"), None, "sampling must be one of row, node"),
    (lambda m: m["map"].update(reserved=[5, 16, 4]), None, "reserved sizes"),
    (None, lambda a: a.update(cov_count=a["cov_count"] + 1), "'cov_count' must hold each node's rows"),
    (None, lambda a: a.update(cov_order=np.zeros_like(a["cov_order"])), "the row index does not hold each"),
    (None, lambda a: a.update(cov_nearest=np.arange(len(a["cov_nearest"]))), "'cov_nearest'"),
])  # fmt: skip
def test_a_damaged_file_is_refused_naming_what(tmp_path, meta_change, arrays_change, message):
    mem = CoverageReplay(3, 2, capacity=30)
    for tr in _stream(50):
        mem.add(*tr)
    mem.save(tmp_path / "c.npz")
    _rewrite(tmp_path / "c.npz", tmp_path / "bad.npz", meta_change, arrays_change)
    with pytest.raises(MemoryFileError, match=message) as err:
        CoverageReplay.load(tmp_path / "bad.npz")
    assert "\n" not in str(err.value)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="sampling must be one of row, node; got 'uniform'"):
        CoverageReplay(3, 2, capacity=10, sampling="uniform")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="max_nodes must be an integer from 2"):
        CoverageReplay(3, 2, capacity=10, max_nodes=1)
    with pytest.raises(ValueError, match=r"max_nodes \(11\) must not exceed the capacity \(10 rows\)"):
        CoverageReplay(3, 2, capacity=10, max_nodes=11)
    with pytest.raises(ValueError, match="activation_threshold"):
        CoverageReplay(3, 2, capacity=10, activation_threshold=1.5)
