"""The FIFO baseline: exact rows, overwrite order, growth, the compact layout, the byte report,
persistence and the format-1 migration."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from mapreplay import FIFOReplay, MemoryFileError

DATA = Path(__file__).parent / "data"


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


@pytest.mark.parametrize("compact", [False, True])
def test_storage_grows_by_a_quarter_up_to_capacity(compact):
    mem = FIFOReplay(17, 6, capacity=3000, compact=compact)
    per_row = (17 + 6 + 1 + (0 if compact else 17 + 1)) * 4  # compact: state, action, reward
    side = 16 * (17 * 4 + 4 + 1) if compact else 0  # 16 side entries: next state, row number, done
    assert mem.nbytes == 0  # an empty buffer allocates nothing (issue 25); its first add 1024 rows
    allocated = []
    for _ in range(3100):
        mem.add(np.zeros(17), np.zeros(6), np.zeros(17), 0.0, False)  # one chain: side stays at 16
        allocated.append((mem.nbytes - side) // per_row)
    assert allocated[1023:1025] == [1024, 1280]  # 1024 * 1.25
    assert sorted(set(allocated)) == [1024, 1280, 1600, 2000, 2500, 3000]  # 2500 * 1.25 capped
    assert len(mem) == 3000


def test_save_load_same_next_batch(tmp_path):
    mem = FIFOReplay(2, 1, capacity=5, seed=3)
    for i in range(8):
        mem.add([i, 0], [i], [i, 1], float(i), False)
    mem.save(tmp_path / "f.npz")
    back = FIFOReplay.load(tmp_path / "f.npz")
    assert (back.ptr, back.size, back.capacity, back.nbytes) == (mem.ptr, mem.size, mem.capacity, mem.nbytes)
    for x, y in zip(mem.sample(16), back.sample(16)):
        np.testing.assert_array_equal(x, y)
    mem.add([9, 0], [9], [9, 1], 9.0, False)
    back.add([9, 0], [9], [9, 1], 9.0, False)
    np.testing.assert_array_equal(mem.rewards[:5], back.rewards[:5])


# ---------------------------------------------------------------------------------------------
# compact=True: each state stored once, the same batches bit for bit

# (state, next_state, done) of a 1-d walk: an episode ended by done, a new one started without
# done (a truncation), a reset whose state equals the last next state after a done, and -0.0
# next to 0.0 (equal as numbers, not as bits)
WALK = [
    (0, 1, 0), (1, 2, 0), (2, 3, 1),  # terminates
    (3, 4, 0), (4, 5, 0),  # starts from the last next state, but after done: a new chain
    (10, 11, 0), (11, 12, 0),  # truncated: a new episode without done
    (12, -0.0, 0), (0.0, 7, 0),  # -0.0 then 0.0: not the same bits, so not chained
    (7, 8, 0), (8, 9, 1),
]  # fmt: skip


def feed(mems, steps, t0=0):
    """Add ``steps``; step t's action and reward are t (from ``t0``)."""
    for t, (s, s2, d) in enumerate(steps, start=t0):
        for m in mems:
            m.add([s], [t], [s2], float(t), d)


def same_batches(a, b, n=64):
    for x, y in zip(a.sample(n), b.sample(n)):
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()


def all_rows(mem):
    """Every row in use, in ring order, as (state, action, next state, reward, done) lists."""
    b = mem.rows.gather(np.arange(len(mem)))
    return [
        [a[i].tolist() for a in (b.states[:, 0], b.actions[:, 0], b.next_states[:, 0], b.rewards[:, 0])]
        + [b.dones[i, 0].item()]
        for i in range(len(mem))
    ]


@pytest.mark.parametrize("capacity", [1, 3, 4, 11, 100])
def test_compact_gives_the_same_batches_at_every_step(capacity):
    plain = FIFOReplay(1, 1, capacity, seed=5)
    compact = FIFOReplay(1, 1, capacity, seed=5, compact=True)
    for t in range(len(WALK)):
        feed([plain, compact], WALK[t : t + 1], t)
        assert all_rows(compact) == all_rows(plain)
        assert (
            np.signbit(compact.rows.gather(np.arange(len(compact))).next_states).tolist()
            == np.signbit(plain.next_states[: len(plain)]).tolist()
        )
        same_batches(plain, compact)


def test_compact_rows_by_hand_past_capacity():
    mem = FIFOReplay(1, 1, capacity=4, seed=0, compact=True)
    feed([mem], WALK[:7])  # rows 0..3 then 4, 5, 6 overwrite rows 0, 1, 2
    assert (mem.ptr, len(mem)) == (3, 4)
    # ring order: row 0 = step 4, row 1 = step 5, row 2 = step 6 (the newest), row 3 = step 3
    assert all_rows(mem) == [
        [4.0, 4.0, 5.0, 4.0, 0.0],  # ends a chain (step 5 starts at 10): next state in the side table
        [10.0, 5.0, 11.0, 5.0, 0.0],  # chained: next state is row 2's state
        [11.0, 6.0, 12.0, 6.0, 0.0],  # the newest: its successor slot, row 3, is the oldest row
        [3.0, 3.0, 4.0, 3.0, 0.0],  # chained across the wrap: next state is row 0's state
    ]
    assert mem.rows.side_rows[: mem.rows.nf].tolist() == [0, 2]  # the chain ends
    assert mem.rows.nb == 0
    feed([mem], WALK[7:8], 7)  # overwrites row 3, the oldest; row 2 now chains into it
    assert all_rows(mem)[2:] == [[11.0, 6.0, 12.0, 6.0, 0.0], [12.0, 7.0, -0.0, 7.0, 0.0]]
    assert mem.rows.side_rows[: mem.rows.nf].tolist() == [0, 3]


def test_compact_same_batches_on_a_long_random_stream():
    """Episodes of random length ending in done or a truncation, past capacity many times."""
    rng = np.random.default_rng(0)
    plain = FIFOReplay(3, 2, capacity=50, seed=1)
    compact = FIFOReplay(3, 2, capacity=50, seed=1, compact=True)
    s = rng.normal(size=3).astype(np.float32)
    for t in range(2000):
        s2 = (s + rng.normal(size=3)).astype(np.float32)
        done, truncated = rng.random() < 0.03, rng.random() < 0.03
        step = (s, rng.uniform(-1, 1, 2), s2, float(rng.normal()), done)
        plain.add(*step)
        compact.add(*step)
        s = rng.normal(size=3).astype(np.float32) if done or truncated else s2
        if t % 7 == 0:
            same_batches(plain, compact, 32)
    assert compact.nbytes < plain.nbytes


def test_compact_must_be_a_bool():
    with pytest.raises(ValueError, match="compact must be True or False; got 1"):
        FIFOReplay(3, 2, compact=1)  # type: ignore[arg-type]


def test_compact_has_no_next_states_array():
    with pytest.raises(AttributeError, match="no next_states array"):
        FIFOReplay(3, 2, compact=True).next_states  # noqa: B018


@pytest.mark.parametrize(
    "field, value, message",
    [("state", [np.nan], "finite"), ("next_state", [0, 0], r"shape \(1,\)"), ("done", 0.5, "0/1")],
)
def test_compact_bad_add_changes_nothing(field, value, message, tmp_path):
    mem = FIFOReplay(1, 1, capacity=4, compact=True)
    feed([mem], WALK[:6])
    mem.save(tmp_path / "before.npz")
    with pytest.raises(ValueError, match=message):
        mem.add(**{"state": [5], "action": [0], "next_state": [6], "reward": 0.0, "done": 0, field: value})
    mem.save(tmp_path / "after.npz")
    with np.load(tmp_path / "before.npz") as a, np.load(tmp_path / "after.npz") as b:
        assert a.files == b.files and all(np.array_equal(a[k], b[k]) for k in a.files)


# ---------------------------------------------------------------------------------------------
# memory_report


def test_memory_report_by_hand():
    plain = FIFOReplay(2, 1, capacity=3)  # 3 rows allocated (capacity < 1024)
    compact = FIFOReplay(2, 1, capacity=3, compact=True)  # 3 rows and 3 side entries
    for m in (plain, compact):
        m.add([0, 0], [0], [1, 1], 0.0, False)
        m.add([1, 1], [1], [2, 2], 1.0, False)  # chained to the first
    # plain: a row is state 2*4 + action 1*4 + next state 2*4 + reward 4 + done 4 = 28 bytes
    assert plain.memory_report() == {
        "states": 2 * 2 * 4, "actions": 2 * 1 * 4, "next states": 2 * 2 * 4, "rewards": 2 * 4,
        "dones": 2 * 4, "unused capacity": 1 * 28,
    }  # fmt: skip
    assert plain.nbytes == 3 * 28 == sum(plain.memory_report().values())
    # compact: a row is state 8 + action 4 + reward 4 = 16 bytes; a side entry is next state 8 +
    # row number (int32) 4 + done (uint8) 1 = 13 bytes, and one is in use (the newest row's)
    assert compact.memory_report() == {
        "states": 2 * 2 * 4, "actions": 2 * 1 * 4, "next states": 1 * 2 * 4, "rewards": 2 * 4,
        "dones": 1 * 1, "next-state index": 1 * 4, "unused capacity": 1 * 16 + 2 * 13,
    }  # fmt: skip
    assert compact.nbytes == 3 * 16 + 3 * 13 == sum(compact.memory_report().values())


@pytest.mark.parametrize("compact", [False, True])
def test_memory_report_sums_to_nbytes(compact):
    mem = FIFOReplay(3, 2, capacity=1500, compact=compact)
    rng = np.random.default_rng(0)
    assert sum(mem.memory_report().values()) == mem.nbytes
    for t in range(2000):  # past capacity; an episode end every 13 steps: the side table grows
        mem.add(rng.normal(size=3), rng.normal(size=2), rng.normal(size=3), 0.0, t % 13 == 0)
        if t % 250 == 0:
            assert sum(mem.memory_report().values()) == mem.nbytes
    report = mem.memory_report()
    assert sum(report.values()) == mem.nbytes
    assert list(report)[-1] == "unused capacity" and ("next-state index" in report) == compact


# ---------------------------------------------------------------------------------------------
# files: format 2 and the format-1 migration


def make_v1_module():
    spec = importlib.util.spec_from_file_location("make_v1_fixtures", DATA / "make_v1_fixtures.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_format_1_file_loads_and_continues_as_the_old_code_did(tmp_path):
    stream = make_v1_module().stream(0)
    with np.load(DATA / "fifo_v1_after.npz") as f:
        after = {k: f[k] for k in f.files}
    mem = FIFOReplay.load(DATA / "fifo_v1.npz")
    assert (mem.capacity, len(mem), mem.ptr, mem.compact) == (250, 250, 50, False)
    mem.save(tmp_path / "v2.npz")  # and the same once more through a format-2 file
    again = FIFOReplay.load(tmp_path / "v2.npz")
    for m in (mem, again):
        for step in stream[300:400]:
            m.add(*step)
        b = m.sample(32)
        assert len(m) == after["n"] == 250
        for name in ("states", "actions", "next_states", "rewards", "dones"):
            assert getattr(b, name).tobytes() == after[name].tobytes(), name


def rewrite(path, change_meta=None, change_arrays=None):
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    meta = json.loads(str(arrays.pop("meta")))
    if change_meta:
        change_meta(meta)
    if change_arrays:
        change_arrays(arrays)
    np.savez(path, meta=np.array(json.dumps(meta)), **arrays)


def test_unknown_format_version_is_refused(tmp_path):
    p = tmp_path / "f.npz"
    FIFOReplay(2, 1).save(p)
    with np.load(p) as f:
        assert json.loads(str(f["meta"]))["version"] == 3
    rewrite(p, lambda m: m.update(version=99))
    with pytest.raises(MemoryFileError, match="format version 99.*versions 1 to 3"):
        FIFOReplay.load(p)


def compact_filled():
    """9 steps of WALK in 6 rows: steps 6, 7, 8 in rows 0, 1, 2 (ptr 3), steps 3, 4, 5 still in
    rows 3, 4, 5. Chain ends: row 1 (-0.0, then 0.0), row 2 (the newest) and row 4 (step 5
    starts at 10); row 5 chains across the wrap into row 0."""
    mem = FIFOReplay(1, 1, 6, seed=2, compact=True)
    feed([mem], WALK[:9])
    return mem


def test_compact_round_trip(tmp_path):
    mem = compact_filled()  # wrapped, with chain ends on both sides of the write position
    assert (mem.rows.nf, mem.rows.nb) == (2, 1)
    mem.save(tmp_path / "c.npz")
    back = FIFOReplay.load(tmp_path / "c.npz")
    assert back.compact and (back.ptr, len(back), back.nbytes) == (mem.ptr, len(mem), mem.nbytes)
    assert back.memory_report() == mem.memory_report()
    same_batches(mem, back)
    more = [(9, 1, 0), (1, 2, 0), (5, 6, 0), (6, 7, 1), (7, 8, 0), (8, 9, 0), (9, 0, 0)]
    for t in range(len(more)):
        feed([mem, back], more[t : t + 1], t)
        same_batches(mem, back)
    with np.load(tmp_path / "c.npz") as f:  # only the rows and side entries in use
        assert f["states"].shape == (6, 1) and f["side_rows"].tolist() == [1, 2, 4]
        assert "next_states" not in f.files and "dones" not in f.files


SIDE = ("side_rows", "side_next_states", "side_dones")


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda a: a.update(side_rows=a["side_rows"][::-1].copy()), "increasing order"),
        (lambda a: a.update(side_rows=a["side_rows"] + 6), r"rows in \[0, 6\)"),
        (lambda a: a.update({k: np.delete(a[k], 1, axis=0) for k in SIDE}), "newest row 2"),
        (lambda a: a.update(side_dones=a["side_dones"] + 2), "0 or 1"),
    ],
)
def test_compact_file_with_inconsistent_index_arrays(tmp_path, change, message):
    p = tmp_path / "c.npz"
    compact_filled().save(p)
    rewrite(p, change_arrays=change)
    with pytest.raises(MemoryFileError, match=f"inconsistent index arrays.*{message}"):
        FIFOReplay.load(p)


def test_compact_file_with_too_few_side_slots(tmp_path):
    p = tmp_path / "c.npz"
    compact_filled().save(p)
    rewrite(p, lambda m: m.update(side_slots=2))
    with pytest.raises(MemoryFileError, match="side_slots 2 is not between 3"):
        FIFOReplay.load(p)


@pytest.mark.parametrize(
    "compact, name, shape_or_dtype",
    [
        (False, "next_states", np.float64),
        (True, "side_rows", np.int32),
        (True, "side_next_states", (2, 1)),
        (False, "rewards", (3,)),
    ],
)
def test_load_checks_shapes_and_dtypes(tmp_path, compact, name, shape_or_dtype):
    p = tmp_path / "f.npz"
    mem = FIFOReplay(1, 1, capacity=6, compact=compact)
    feed([mem], WALK[:3])
    mem.save(p)

    def change(a):
        a[name] = (
            a[name].astype(shape_or_dtype)
            if isinstance(shape_or_dtype, type)
            else np.zeros(shape_or_dtype, a[name].dtype)
        )

    rewrite(p, change_arrays=change)
    with pytest.raises(MemoryFileError, match=f"{name}.*(dtype|shape)"):
        FIFOReplay.load(p)


@pytest.mark.parametrize(
    "meta, message",
    [
        (dict(ptr=2, size=5), "ptr 2 / size 5 do not fit capacity 6"),  # not full: ptr is size
        (dict(size=7), "ptr 3 / size 7 do not fit capacity 6"),
        (dict(compact="yes"), "compact must be true or false"),
        (dict(ptr=True), "must be integers"),
    ],
)
def test_bad_header_is_refused(tmp_path, meta, message):
    p = tmp_path / "f.npz"
    mem = FIFOReplay(1, 1, capacity=6)
    feed([mem], WALK[:3])
    mem.save(p)
    rewrite(p, lambda m: m.update(meta))
    with pytest.raises(MemoryFileError, match=message):
        FIFOReplay.load(p)
