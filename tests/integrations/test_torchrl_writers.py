"""The row memories' choice as TorchRL Writers: ReservoirWriter and CoverageWriter keep exactly the
rows ReservoirReplay and CoverageReplay keep on the same streams, in LazyTensorStorage,
LazyMemmapStorage and ListStorage, with TorchRL's samplers (PrioritizedSampler included); their
state round-trips (state_dict, dumps / loads); bad batches are refused with one line."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torchrl")

import torch  # noqa: E402
import torchrl.data.replay_buffers.samplers.prioritized as prioritized  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.data import (  # noqa: E402
    LazyMemmapStorage,
    LazyTensorStorage,
    ListStorage,
    PrioritizedSampler,
    ReplayBuffer,
    TensorDictReplayBuffer,
)

from mapreplay import CoverageReplay, ReservoirReplay  # noqa: E402
from mapreplay.integrations.torchrl import CoverageWriter, ReservoirWriter  # noqa: E402


def stream(ts) -> TensorDict:
    """Transitions ts: transition t is observation [t, -t], reward t."""
    t = torch.as_tensor(list(ts), dtype=torch.float32)
    return TensorDict(
        {"observation": torch.stack([t, -t], -1), ("next", "reward"): t[:, None]}, batch_size=[len(t)]
    )


def rewards(rb) -> list[int]:
    return rb.storage[: len(rb)]["next", "reward"][:, 0].int().tolist()


def two_clusters() -> np.ndarray:
    """30 states near 0, then 10 near 50 (far apart: the map gives them nodes of their own)."""
    rng = np.random.default_rng(0)
    return np.concatenate([rng.normal(0, 0.1, (30, 2)), rng.normal(50, 0.1, (10, 2))]).astype(np.float32)


STORAGES = {
    "LazyTensorStorage": lambda n, tmp: LazyTensorStorage(n),
    "LazyMemmapStorage": lambda n, tmp: LazyMemmapStorage(n, scratch_dir=tmp),
}


# ---------------------------------------------------------------------------------------------
# the rows kept


@pytest.mark.parametrize("storage", STORAGES)
def test_reservoir_writer_keeps_algorithm_rs_rows_by_hand(storage, tmp_path):
    # seed 1, 3 slots: tests/memory/test_reservoir.py's stream (draws for t = 3..7: 1, 2, 4, 6, 0)
    rb = TensorDictReplayBuffer(storage=STORAGES[storage](3, tmp_path), writer=ReservoirWriter(seed=1))
    index = rb.extend(stream(range(5)))
    # 0, 1, 2 fill the slots; 3 and 4 replace 1 and 2 within the batch, which so are not stored
    assert index.tolist() == [0, -1, -1, 1, 2] and rewards(rb) == [0, 3, 4]
    assert rb.extend(stream(range(5, 8))).tolist() == [-1, -1, 0]  # 5, 6 dropped; 7 replaces slot 0
    assert rewards(rb) == [7, 3, 4] and (len(rb), rb.write_count, rb.writer.seen) == (3, 6, 8)
    assert index.device == rb.storage.device == torch.device("cpu")  # indices on the storage's device


@pytest.mark.parametrize("storage", STORAGES)
def test_reservoir_writer_keeps_reservoir_replays_rows(storage, tmp_path):
    mem = ReservoirReplay(2, 1, capacity=16, seed=5)
    rb = TensorDictReplayBuffer(storage=STORAGES[storage](16, tmp_path), writer=ReservoirWriter(seed=5))
    t = 0
    for size in [1, 7, 16, 3, 40, 1, 1, 90]:  # batches of any size, add() for the ones of 1
        for i in range(t, t + size):
            mem.add([i, -i], [0.0], [i, -i], float(i), 0.0)
        if size == 1:
            rb.add(stream([t])[0])
        else:
            rb.extend(stream(range(t, t + size)))
        t += size
        assert rewards(rb) == mem.rows.rewards[: len(mem), 0].astype(int).tolist(), t


@pytest.mark.parametrize("storage", STORAGES)
def test_coverage_writer_keeps_coverage_replays_rows(storage, tmp_path):
    states = two_clusters()
    mem = CoverageReplay(2, 1, capacity=8, seed=3, max_nodes=4)
    for t, s in enumerate(states):
        mem.add(s, [0.5], s, float(t), 0.0)
    kept = [39, 30, 33, 37, 25, 35, 36, 14]  # 6 rows of the 10 far states, 2 of the 30 near ones
    assert mem.rows.rewards[:8, 0].astype(int).tolist() == kept
    rb = TensorDictReplayBuffer(
        storage=STORAGES[storage](8, tmp_path), writer=CoverageWriter(seed=3, max_nodes=4)
    )
    data = TensorDict(
        {"observation": torch.from_numpy(states), ("next", "reward"): torch.arange(40.0)[:, None]},
        batch_size=[40],
    )
    rb.extend(data[:5])
    rb.add(data[5])
    rb.extend(data[6:31])
    rb.extend(data[31:])
    assert rewards(rb) == kept
    assert np.array_equal(rb.writer.choice.node_counts, mem.node_counts)
    assert rb.writer.choice.merges == mem.merges and rb.writer.choice.seen == 40


def test_coverage_writers_keywords_reach_the_choice():
    states = two_clusters()
    kw = dict(max_nodes=3, activation_threshold=0.5, habituation_threshold=0.6)
    mem = CoverageReplay(2, 1, capacity=10, seed=7, **kw)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10), writer=CoverageWriter(seed=7, **kw))
    for t, s in enumerate(states):
        mem.add(s, [0.0], s, float(t), 0.0)
    rb.extend(
        TensorDict(
            {"observation": torch.from_numpy(states), ("next", "reward"): torch.arange(40.0)[:, None]},
            batch_size=[40],
        )
    )
    assert rewards(rb) == mem.rows.rewards[:10, 0].astype(int).tolist()
    assert (
        rb.writer.choice.max_nodes == 3 and rb.writer.choice.activation_threshold == mem.activation_threshold
    )


def test_reservoir_writer_over_a_list_storage():
    rb = ReplayBuffer(storage=ListStorage(3), writer=ReservoirWriter(seed=1))
    assert rb.extend(list(range(5))).tolist() == [0, -1, -1, 1, 2]
    rb.extend(list(range(5, 8)))
    assert rb.storage[:] == [7, 3, 4]


# ---------------------------------------------------------------------------------------------
# with TorchRL's samplers


class _Tree:
    """A segment tree with the interface PrioritizedSampler uses, on a numpy array: TorchRL's own
    are C++ (``torchrl._torchrl``), whose wheels do not load against torch 2.13.0."""

    def __init__(self, size: int, op: str):
        self.values = np.full(size, 0.0 if op == "sum" else np.inf)
        self.op = op

    def __getitem__(self, i):
        return self.values[np.asarray(i)]

    def __setitem__(self, i, value):
        self.values[np.asarray(i)] = np.asarray(value, np.float64)

    def query(self, lo: int, hi: int) -> float:
        part = self.values[lo:hi]
        return float(part.sum() if self.op == "sum" else part.min())

    def scan_lower_bound(self, mass):
        return np.searchsorted(np.cumsum(self.values), np.asarray(mass), side="right")


@pytest.fixture
def segment_trees(monkeypatch):
    """PrioritizedSampler's trees: TorchRL's when its extension loads, else :class:`_Tree`."""
    if prioritized.SumSegmentTreeFp32 is None:
        for name, op in [
            ("SumSegmentTreeFp32", "sum"),
            ("SumSegmentTreeFp64", "sum"),
            ("MinSegmentTreeFp32", "min"),
            ("MinSegmentTreeFp64", "min"),
        ]:
            monkeypatch.setattr(prioritized, name, lambda size, op=op: _Tree(size, op))


def priorities(rb) -> list[float]:
    tree = rb.sampler._sum_tree
    return [float(tree[i]) for i in range(3)]


@pytest.mark.parametrize("storage", STORAGES)
def test_prioritized_sampler_gets_the_written_slots(storage, tmp_path, segment_trees):
    sampler = PrioritizedSampler(3, alpha=1.0, beta=1.0, eps=0.0)
    rb = TensorDictReplayBuffer(
        storage=STORAGES[storage](3, tmp_path),
        sampler=sampler,
        writer=ReservoirWriter(seed=1),
        priority_key="td_error",
        batch_size=4,
    )
    rb.extend(stream(range(5)))
    assert priorities(rb) == [1.0, 1.0, 1.0]  # written slots get the default priority
    batch = rb.sample()
    assert set(batch["index"].tolist()) <= {0, 1, 2} and "priority_weight" in batch.keys()
    rb.update_priority(torch.tensor([0, 1, 2]), torch.tensor([2.0, 5.0, 3.0]))
    assert priorities(rb) == [2.0, 5.0, 3.0]
    assert rb.extend(stream(range(5, 8))).tolist() == [-1, -1, 0]
    assert priorities(rb) == [5.0, 5.0, 3.0]  # slot 0 rewritten: the highest priority; -1s skipped
    data = stream([8, 9])
    data["td_error"] = torch.tensor([7.0, 1.0])
    assert rb.extend(data).tolist() == [1, -1]  # 8 replaces slot 1, 9 is dropped: its priority too
    assert priorities(rb) == [5.0, 7.0, 3.0] and rewards(rb) == [7, 8, 4]


# ---------------------------------------------------------------------------------------------
# state


@pytest.mark.parametrize(
    "make", [lambda: ReservoirWriter(seed=2), lambda: CoverageWriter(seed=2, max_nodes=2)]
)
def test_state_dict_round_trips_exactly(make, tmp_path):
    data = TensorDict(
        {"observation": torch.from_numpy(two_clusters()), ("next", "reward"): torch.arange(40.0)[:, None]},
        batch_size=[40],
    )
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(6), writer=make())
    rb.extend(data[:20])
    torch.save(rb.state_dict(), tmp_path / "rb.pt")
    other = TensorDictReplayBuffer(storage=LazyTensorStorage(6), writer=make())
    other.load_state_dict(torch.load(tmp_path / "rb.pt", weights_only=True))
    assert rewards(other) == rewards(rb) and other.write_count == rb.write_count
    assert rb.extend(data[20:]).tolist() == other.extend(data[20:]).tolist()
    assert rewards(other) == rewards(rb)


@pytest.mark.parametrize(
    "make", [lambda: ReservoirWriter(seed=2), lambda: CoverageWriter(seed=2, max_nodes=2)]
)
def test_dumps_and_loads_continue_exactly(make, tmp_path):
    data = TensorDict(
        {"observation": torch.from_numpy(two_clusters()), ("next", "reward"): torch.arange(40.0)[:, None]},
        batch_size=[40],
    )
    rb = TensorDictReplayBuffer(storage=LazyMemmapStorage(6, scratch_dir=tmp_path / "a"), writer=make())
    rb.extend(data[:20])
    rb.dumps(tmp_path / "dump")
    other = TensorDictReplayBuffer(storage=LazyMemmapStorage(6, scratch_dir=tmp_path / "b"), writer=make())
    other.loads(tmp_path / "dump")
    assert rb.extend(data[20:]).tolist() == other.extend(data[20:]).tolist()
    assert rewards(other) == rewards(rb)


def test_empty_starts_again_as_constructed():
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(3), writer=ReservoirWriter(seed=1))
    rb.extend(stream(range(8)))
    rb.empty()
    assert (len(rb), rb.write_count, rb.writer.seen) == (0, 0, 0)
    rb.extend(stream(range(8)))
    assert rewards(rb) == [7, 3, 4]


# ---------------------------------------------------------------------------------------------
# refused, with one line, nothing changed


def test_batches_of_trajectories_and_multi_dimensional_storages_are_refused():
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10), writer=ReservoirWriter())
    rb.extend(stream(range(2)))
    two_d = stream(range(6)).reshape(2, 3)  # (n_envs, time)
    with pytest.raises(
        ValueError,
        match=r"^ReservoirWriter writes one transition per entry: extend it with a "
        r"\(batch,\)-shaped TensorDict, e.g. data.reshape\(-1\); got batch size "
        r"\(2, 3\)$",
    ):
        rb.extend(two_d)
    assert (len(rb), rb.writer.seen) == (2, 2)
    with pytest.raises(
        ValueError,
        match=r"^CoverageWriter writes one transition per slot of a 1-d storage; got a "
        r"storage of ndim=2",
    ):
        TensorDictReplayBuffer(storage=LazyTensorStorage(10, ndim=2), writer=CoverageWriter())


def test_coverage_writer_refuses_what_it_cannot_read():
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10), writer=CoverageWriter())
    rb.extend(stream(range(3)))
    bad = stream(range(3, 6))
    bad["observation"][1, 0] = float("nan")
    with pytest.raises(ValueError, match="observation must be finite"):
        rb.extend(bad)
    with pytest.raises(KeyError, match="the data has no 'pixels' entry"):
        TensorDictReplayBuffer(
            storage=LazyTensorStorage(10), writer=CoverageWriter(observation_key="pixels")
        ).extend(stream(range(3)))
    with pytest.raises(
        ValueError, match="CoverageWriter reads the states from a TensorDict's 'observation' entry"
    ):
        ReplayBuffer(storage=ListStorage(10), writer=CoverageWriter()).extend([1, 2])
    assert (len(rb), rb.writer.choice.seen) == (3, 3)  # the NaN batch changed nothing


def test_unknown_keywords_and_bad_values():
    with pytest.raises(
        TypeError, match=r"^ReservoirWriter.__init__\(\) got an unexpected keyword argument 'capacity'"
    ):
        ReservoirWriter(capacity=10)
    with pytest.raises(
        TypeError, match=r"^CoverageWriter.__init__\(\) got an unexpected keyword argument 'sampling'"
    ):
        CoverageWriter(sampling="node")
    with pytest.raises(ValueError, match="max_nodes must be an integer from 2"):
        CoverageWriter(max_nodes=1)
    with pytest.raises(ValueError, match=r"activation_threshold must be in \(0, 1\]"):
        CoverageWriter(activation_threshold=2.0)
