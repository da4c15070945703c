"""Reservoir replay (Algorithm R): which rows are kept, inclusion probabilities, bad input,
the byte report and persistence."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mapreplay import MemoryFileError, ReservoirReplay


def feed(mem, n, t0=0):
    """Transitions t0 .. t0 + n - 1; transition t is ([t], [t], [t + 1], t, 0)."""
    for t in range(t0, t0 + n):
        mem.add([t], [t], [t + 1], float(t), False)


def kept(mem):
    """The transition in each row in use, in row order."""
    return mem.rows.rewards[: len(mem), 0].astype(int).tolist()


def test_rows_kept_by_hand():
    # seed 1: the draws for t = 3..7 are integers(0, t + 1) = 1, 2, 4, 6, 0
    draws = np.random.default_rng(1)
    assert [int(draws.integers(0, t + 1)) for t in range(3, 8)] == [1, 2, 4, 6, 0]
    mem = ReservoirReplay(1, 1, capacity=3, seed=1)
    feed(mem, 3)
    assert kept(mem) == [0, 1, 2]  # the first `capacity` transitions fill the rows
    expected = {
        3: [0, 3, 2],  # j = 1 < 3: row 1 replaced
        4: [0, 3, 4],  # j = 2: row 2
        5: [0, 3, 4],  # j = 4 >= 3: dropped
        6: [0, 3, 4],  # j = 6: dropped
        7: [7, 3, 4],  # j = 0: row 0
    }
    for t, rows in expected.items():
        feed(mem, 1, t)
        assert kept(mem) == rows, t
    assert (len(mem), mem.seen) == (3, 8)
    b = mem.sample(200)  # each row's fields belong together
    np.testing.assert_array_equal(b.states[:, 0], b.rewards[:, 0])
    np.testing.assert_array_equal(b.next_states[:, 0], b.rewards[:, 0] + 1)
    assert set(b.rewards[:, 0].tolist()) == {7.0, 3.0, 4.0}


def test_sampling_draws_from_the_memorys_own_generator():
    mem = ReservoirReplay(1, 1, capacity=3, seed=1)
    feed(mem, 8)
    draws = np.random.default_rng(1)
    for t in range(3, 8):  # the replacement draws came first
        draws.integers(0, t + 1)
    idx = draws.integers(0, 3, size=5)
    assert mem.sample(5).rewards[:, 0].tolist() == [float([7, 3, 4][i]) for i in idx]


def test_inclusion_probability_is_capacity_over_seen():
    """Capacity 5, 20 transitions, 4000 memories (seeds 0..3999): transition t is kept
    Binomial(4000, 5/20) times, mean 1000, sd sqrt(4000 * 0.25 * 0.75) = 27.4. Bound: every count
    within 4.5 sd (a false alarm ~7e-6 per count). And all 20 together: the indicators of one
    memory have variance p(1-p) and covariance -p(1-p)/19 (5 of 20 kept without replacement),
    so sum((count - 1000)^2) / (4000 p (1-p)) is (20/19) chi^2 with 19 degrees of freedom;
    bound: its 99.9 % quantile, 43.82 * 20/19."""
    capacity, total, reps = 5, 20, 4000
    counts = np.zeros(total, int)
    for seed in range(reps):
        mem = ReservoirReplay(1, 1, capacity, seed=seed)
        feed(mem, total)
        counts[kept(mem)] += 1
    p = capacity / total
    mean, var = reps * p, reps * p * (1 - p)
    assert counts.sum() == capacity * reps
    assert np.abs(counts - mean).max() <= 4.5 * math.sqrt(var), counts.tolist()
    assert ((counts - mean) ** 2).sum() / var <= 43.82 * 20 / 19, counts.tolist()


def test_capacity_is_required():
    with pytest.raises(ValueError, match=r"give capacity \(rows\) or capacity_bytes"):
        ReservoirReplay(3, 2)
    with pytest.raises(ValueError, match="capacity must be a positive integer; got 0"):
        ReservoirReplay(3, 2, 0)


def test_sample_empty_and_bad_batch_size():
    mem = ReservoirReplay(3, 2, 10)
    with pytest.raises(ValueError, match="empty ReservoirReplay"):
        mem.sample(4)
    mem.add(np.zeros(3), np.zeros(2), np.zeros(3), 0.0, True)
    with pytest.raises(ValueError, match="batch_size must be a positive integer; got 0"):
        mem.sample(0)


def snapshot(mem, path):
    mem.save(path)
    with np.load(path) as f:
        return {k: f[k].copy() for k in f.files}  # "meta" holds seen and the generator state


GOOD = dict(state=[0.0], action=[0.0], next_state=[1.0], reward=0.0, done=False)


@pytest.mark.parametrize("seen", [2, 9])  # filling, and full (where an add draws a row)
@pytest.mark.parametrize(
    "field, value, message",
    [
        ("state", [np.nan], "finite"),
        ("next_state", [0, 0], r"shape \(1,\)"),
        ("action", "x", "numeric"),
        ("reward", float("inf"), "finite"),
        ("done", 2, "0/1"),
    ],
)
def test_bad_add_is_rejected_and_changes_nothing(seen, field, value, message, tmp_path):
    mem = ReservoirReplay(1, 1, capacity=4, seed=0)
    feed(mem, seen)
    before = snapshot(mem, tmp_path / "a.npz")
    with pytest.raises(ValueError, match=message):
        mem.add(**{**GOOD, field: value})
    after = snapshot(mem, tmp_path / "b.npz")
    assert before.keys() == after.keys()
    for k in before:
        np.testing.assert_array_equal(before[k], after[k], err_msg=k)


def test_memory_report_by_hand():
    mem = ReservoirReplay(2, 1, capacity=3)  # 3 rows allocated (capacity < 1024)
    mem.add([0, 0], [0], [1, 1], 0.0, False)
    mem.add([1, 1], [1], [2, 2], 1.0, True)
    # a row is state 2*4 + action 1*4 + next state 2*4 + reward 4 + done 4 = 28 bytes
    assert mem.memory_report() == {
        "states": 2 * 2 * 4,
        "actions": 2 * 1 * 4,
        "next states": 2 * 2 * 4,
        "rewards": 2 * 4,
        "dones": 2 * 4,
        "unused capacity": 1 * 28,
    }
    assert mem.nbytes == 3 * 28 == sum(mem.memory_report().values())


def test_storage_grows_by_a_quarter_up_to_capacity():
    mem = ReservoirReplay(1, 1, capacity=1300)
    row = (1 + 1 + 1 + 1 + 1) * 4
    sizes = []
    for t in range(2000):
        feed(mem, 1, t)
        sizes.append(mem.nbytes // row)
    assert sizes[1023:1025] == [1024, 1280] and sizes[1280] == 1300 and sizes[-1] == 1300
    assert sum(mem.memory_report().values()) == mem.nbytes and mem.memory_report()["unused capacity"] == 0


def test_save_load_continues_identically(tmp_path):
    mem = ReservoirReplay(1, 1, capacity=4, seed=7)
    feed(mem, 11)
    mem.save(tmp_path / "r.npz")
    back = ReservoirReplay.load(tmp_path / "r.npz")
    assert (back.seen, len(back), back.capacity, back.nbytes) == (11, 4, 4, mem.nbytes)
    assert kept(back) == kept(mem)
    for x, y in zip(mem.sample(16), back.sample(16)):
        assert x.tobytes() == y.tobytes()
    feed(mem, 30, 11)
    feed(back, 30, 11)
    assert kept(back) == kept(mem) and back.seen == mem.seen == 41
    for x, y in zip(mem.sample(16), back.sample(16)):
        assert x.tobytes() == y.tobytes()
    with np.load(tmp_path / "r.npz") as f:
        meta = json.loads(str(f["meta"]))
        assert (meta["kind"], meta["version"], meta["seen"], meta["size"]) == (
            "mapreplay.ReservoirReplay",
            3,
            11,
            4,
        )


def test_save_load_while_filling(tmp_path):
    mem = ReservoirReplay(2, 1, capacity=3000, seed=0)
    feed_2d = [(np.full(2, t), [t], np.full(2, t + 1), float(t), t % 5 == 4) for t in range(1500)]
    for step in feed_2d:
        mem.add(*step)
    mem.save(tmp_path / "r.npz")
    back = ReservoirReplay.load(tmp_path / "r.npz")
    assert (len(back), back.nbytes) == (1500, mem.nbytes)
    for x, y in zip(mem.sample(64), back.sample(64)):
        assert x.tobytes() == y.tobytes()


def rewrite_meta(path, **change):
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    meta = json.loads(str(arrays.pop("meta")))
    meta.update(change)
    np.savez(path, meta=np.array(json.dumps(meta)), **arrays)


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(version=99), "format version 99.*versions 1 to 3"),
        (dict(version=1), "format version 1; only versions 2 and 3 exist"),
        (dict(seen=3), "size 4 does not fit 3 transitions seen and capacity 4"),
        (dict(seen=2.5), "must be integers"),
        (dict(kind="mapreplay.FIFOReplay"), "expected a 'mapreplay.ReservoirReplay'"),
    ],
)
def test_bad_header_is_refused(tmp_path, change, message):
    p = tmp_path / "r.npz"
    mem = ReservoirReplay(1, 1, capacity=4)
    feed(mem, 6)
    mem.save(p)
    rewrite_meta(p, **change)
    with pytest.raises(MemoryFileError, match=message):
        ReservoirReplay.load(p)


def test_load_checks_shapes_and_dtypes(tmp_path):
    p = tmp_path / "r.npz"
    mem = ReservoirReplay(1, 1, capacity=4)
    feed(mem, 6)
    mem.save(p)
    with np.load(p) as f:
        arrays = {k: f[k] for k in f.files}
    np.savez(p, **{**arrays, "states": arrays["states"].astype(np.float64)})
    with pytest.raises(MemoryFileError, match="'states' has dtype float64, expected float32"):
        ReservoirReplay.load(p)
    np.savez(p, **{**arrays, "dones": arrays["dones"][:3]})
    with pytest.raises(MemoryFileError, match=r"'dones' has shape \(3, 1\), expected \(4, 1\)"):
        ReservoirReplay.load(p)
