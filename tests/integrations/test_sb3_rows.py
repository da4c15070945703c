"""The row memories in Stable-Baselines3: ReservoirReplayBuffer and CoverageReplayBuffer, on the
adaptor base they share with GWRReplayBuffer; the call CleanRL makes (a gymnasium vector env's
``infos`` dict); make_sb3_model and sb3_memory for every memory; TD3 with each buffer."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import torch  # noqa: E402
from gymnasium import spaces  # noqa: E402
from stable_baselines3 import TD3  # noqa: E402
from stable_baselines3.common.buffers import ReplayBuffer  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402

from mapreplay import CoverageReplay, ReservoirReplay  # noqa: E402
from mapreplay.integrations.sb3 import (  # noqa: E402
    CoverageReplayBuffer,
    GWRReplayBuffer,
    MemoryReplayBuffer,
    ReservoirReplayBuffer,
    load_replay_buffer,
    make_sb3_model,
    memory_stats,
    sb3_memory,
)
from mapreplay.training.config import TrainConfig  # noqa: E402

ENV = "InvertedPendulum-v5"
OBS1 = spaces.Box(-100.0, 100.0, (1,), np.float32)
OBS2 = spaces.Box(-100.0, 100.0, (2,), np.float32)
ACT1 = spaces.Box(-1.0, 1.0, (1,), np.float32)
EXACT = dict(activation_threshold=1.0, habituation_threshold=1.0, context_depth=0, eps_n=0.0)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def feed(buf: MemoryReplayBuffer, n: int, t0: int = 0, infos: Any = None) -> None:
    """Transitions t0 .. t0 + n - 1 of one environment: ([t], [t], [t + 1], t, not done)."""
    for t in range(t0, t0 + n):
        buf.add(
            np.float32([[t]]),
            np.float32([[t + 1]]),
            np.float32([[t / 100]]),
            np.float32([t]),
            np.array([False]),
            [{}] if infos is None else infos,
        )


def kept(buf: MemoryReplayBuffer) -> list[int]:
    """The transition in each row in use, in row order."""
    return buf.memory.rows.rewards[: len(buf.memory), 0].astype(int).tolist()


def test_the_three_buffers_share_one_base():
    for cls in (GWRReplayBuffer, ReservoirReplayBuffer, CoverageReplayBuffer):
        assert issubclass(cls, MemoryReplayBuffer) and issubclass(cls, ReplayBuffer)
        assert cls.sample is MemoryReplayBuffer.sample and cls.load_memory is MemoryReplayBuffer.load_memory
    assert GWRReplayBuffer.add is MemoryReplayBuffer.add  # the map says only how a transition goes in


def test_reservoir_keeps_the_rows_of_algorithm_r():
    # seed 1, capacity 3: the rows of tests/memory/test_reservoir.py's hand-made stream
    buf = ReservoirReplayBuffer(3, OBS1, ACT1, device="cpu", seed=1)
    assert isinstance(buf.memory, ReservoirReplay) and buf.memory.capacity == 3
    feed(buf, 3)
    assert kept(buf) == [0, 1, 2] and buf.full
    feed(buf, 5, 3)
    assert kept(buf) == [7, 3, 4]
    assert (buf.size(), buf.pos, buf.memory.seen) == (3, 8, 8)
    b = buf.sample(64)
    assert [tuple(t.shape) for t in b[:5]] == [(64, 1), (64, 1), (64, 1), (64, 1), (64, 1)]
    assert all(t.dtype == torch.float32 for t in b[:5])
    assert set(b.rewards[:, 0].tolist()) == {7.0, 3.0, 4.0}
    assert torch.equal(b.next_observations, b.observations + 1)
    assert torch.equal(b.actions, (b.rewards / 100).float())
    assert set(b.dones[:, 0].tolist()) == {0.0}


def test_coverage_keeps_the_rows_of_coverage_replay():
    rng = np.random.default_rng(0)
    states = np.concatenate([rng.normal(0, 0.1, (30, 2)), rng.normal(50, 0.1, (10, 2))]).astype(np.float32)
    buf = CoverageReplayBuffer(8, OBS2, ACT1, device="cpu", seed=3, max_nodes=4)
    mem = CoverageReplay(2, 1, capacity=8, seed=3, max_nodes=4)
    for t, s in enumerate(states):
        buf.add(s[None], s[None] + 1, np.float32([[0.5]]), np.float32([t]), np.array([False]), [{}])
        mem.add(s, [0.5], s + 1, float(t), 0.0)
    assert kept(buf) == mem.rows.rewards[:8, 0].astype(int).tolist() == [39, 30, 33, 37, 25, 35, 36, 14]
    assert np.array_equal(buf.memory.node_counts, mem.node_counts)


def test_buffer_size_is_the_capacity_unless_capacity_bytes_is_given():
    assert ReservoirReplayBuffer(500, OBS2, ACT1).memory.capacity == 500
    buf = ReservoirReplayBuffer(500, OBS2, ACT1, capacity_bytes="1kB", storage_dtype="float16")
    # a float16 row of 2-d states and 1-d actions: (2 + 1 + 2) * 2 + 4 + 4 = 18 bytes; 1000 // 18 = 55
    assert (buf.memory.capacity, buf.memory.capacity_bytes, buf.memory.storage_dtype) == (55, 1000, "float16")
    cov = CoverageReplayBuffer(
        500,
        OBS2,
        ACT1,
        capacity_bytes=100_000,
        sampling="node",
        max_nodes=20,
        activation_threshold=0.5,
        habituation_threshold=0.7,
    )
    want = CoverageReplay(
        2,
        1,
        capacity_bytes=100_000,
        sampling="node",
        max_nodes=20,
        activation_threshold=0.5,
        habituation_threshold=0.7,
    )
    assert (cov.memory.capacity, cov.memory.sampling, cov.memory.max_nodes) == (want.capacity, "node", 20)
    assert cov.memory.nbytes <= 100_000 and cov.nbytes == cov.memory.nbytes


@pytest.mark.parametrize(
    "cls, takes",
    [
        (ReservoirReplayBuffer, "capacity_bytes, storage_dtype, seed"),
        (
            CoverageReplayBuffer,
            "capacity_bytes, storage_dtype, seed, sampling, max_nodes, activation_threshold, "
            "habituation_threshold",
        ),
    ],
)
def test_an_unknown_keyword_is_a_type_error_in_pythons_wording(cls, takes):
    with pytest.raises(TypeError) as err:
        cls(100, OBS2, ACT1, capacity=10)
    assert str(err.value) == (
        f"{cls.__name__}.__init__() got an unexpected keyword argument 'capacity'; "
        f"the keywords it takes besides SB3's are {takes}"
    )
    with pytest.raises(
        TypeError, match=rf"^{cls.__name__}.__init__\(\) got an unexpected keyword argument 'zeta'"
    ):
        TD3("MlpPolicy", ENV, replay_buffer_class=cls, replay_buffer_kwargs=dict(zeta=1), device="cpu")


@pytest.mark.parametrize("cls", [ReservoirReplayBuffer, CoverageReplayBuffer])
def test_no_row_arrays_and_no_optimize_memory_usage(cls):
    buf = cls(10**12, OBS2, ACT1, capacity_bytes="1MB")  # SB3's arrays at this size would fit nowhere
    with pytest.raises(
        AttributeError, match=rf"{cls.__name__} has no \.observations: its rows are in \.memory"
    ):
        buf.observations  # noqa: B018
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        cls(100, OBS2, ACT1, optimize_memory_usage=True)
    with pytest.raises(ValueError, match="image observations"):
        cls(100, spaces.Box(0, 255, (32, 32, 3), np.uint8), ACT1)


@pytest.mark.parametrize("handle_timeout, stored", [(True, 0.0), (False, 1.0)])
def test_a_truncation_is_stored_with_done_0_as_sb3_stores_it(handle_timeout, stored):
    buf = ReservoirReplayBuffer(10, OBS1, ACT1, handle_timeout_termination=handle_timeout)
    buf.add(
        np.float32([[1]]),
        np.float32([[2]]),
        np.float32([[0]]),
        np.float32([0]),
        np.array([True]),
        [{"TimeLimit.truncated": True}],
    )
    buf.add(np.float32([[5]]), np.float32([[6]]), np.float32([[0]]), np.float32([0]), np.array([True]), [{}])
    assert buf.memory.rows.dones[:2, 0].tolist() == [stored, 1.0]


# ---------------------------------------------------------------------------------------------
# CleanRL's call: rb.add(obs, real_next_obs, actions, rewards, terminations, infos), infos a dict


def cleanrl_add(buf, obs, next_obs, terminations, infos):
    n = len(obs)
    buf.add(
        np.float32(obs).reshape(n, -1),
        np.float32(next_obs).reshape(n, -1),
        np.zeros((n, 1), np.float32),
        np.ones(n),
        np.array(terminations),
        infos,
    )


def test_cleanrls_infos_dict_ends_a_truncated_chain_with_done_0():
    """Two environments, gymnasium's same-step autoreset: env 0 is truncated at its second step
    (CleanRL passes terminations as done, and real_next_obs holds the final observation); its
    reset state starts a new chain, never an edge from the final one."""
    buf = GWRReplayBuffer(
        1_000, OBS2, ACT1, device="cpu", n_envs=2, handle_timeout_termination=False, **EXACT
    )
    cleanrl_add(buf, [[10, 0], [20, 0]], [[11, 0], [21, 0]], [False, False], {})
    final = {
        "final_obs": np.array([np.float32([12, 0]), None], object),
        "_final_obs": np.array([True, False]),
    }
    cleanrl_add(buf, [[11, 0], [21, 0]], [[12, 0], [22, 0]], [False, False], final)
    cleanrl_add(
        buf, [[30, 0], [22, 0]], [[31, 0], [23, 0]], [False, True], {"_final_obs": np.array([False, True])}
    )
    mem = buf.memory
    assert (mem.num_edges, mem.num_transitions, buf.pos) == (6, 6, 3)
    b = mem.sample(4_000)
    pairs = {
        (tuple(s), tuple(t)): float(d)
        for s, t, d in zip(b.states.tolist(), b.next_states.tolist(), b.dones[:, 0])
    }
    assert pairs == {
        ((10, 0), (11, 0)): 0.0,
        ((11, 0), (12, 0)): 0.0,
        ((30, 0), (31, 0)): 0.0,
        ((20, 0), (21, 0)): 0.0,
        ((21, 0), (22, 0)): 0.0,
        ((22, 0), (23, 0)): 1.0,
    }


def test_an_infos_dict_with_sb3s_timeout_flag_and_bad_infos():
    buf = ReservoirReplayBuffer(10, OBS1, ACT1, n_envs=2)
    infos = {"TimeLimit.truncated": np.array([True, True]), "_TimeLimit.truncated": np.array([True, False])}
    cleanrl_add(buf, [[1], [2]], [[2], [3]], [True, True], infos)
    assert buf.memory.rows.dones[:2, 0].tolist() == [0.0, 1.0]
    with pytest.raises(ValueError, match=r"infos\['_final_obs'\] must have shape \(2,\)"):
        cleanrl_add(buf, [[1], [2]], [[2], [3]], [False, False], {"_final_obs": np.array([True])})
    with pytest.raises(
        ValueError, match="infos must be SB3's list of one dict per environment, or a gymnasium"
    ):
        cleanrl_add(buf, [[1], [2]], [[2], [3]], [False, False], None)
    assert len(buf.memory) == 2  # nothing was added by the refused calls


# ---------------------------------------------------------------------------------------------
# inside SB3, and from the project's settings


@pytest.mark.parametrize(
    "cls, kwargs",
    [
        (GWRReplayBuffer, {}),
        (ReservoirReplayBuffer, {}),
        (CoverageReplayBuffer, dict(max_nodes=16, storage_dtype="float16")),
    ],
)
def test_td3_learns_with_each_buffer(cls, kwargs):
    env = make_vec_env(ENV, n_envs=2, seed=0)
    model = TD3(
        "MlpPolicy",
        env,
        replay_buffer_class=cls,
        replay_buffer_kwargs=kwargs,
        buffer_size=256,
        learning_starts=100,
        batch_size=32,
        seed=0,
        device="cpu",
        policy_kwargs=dict(net_arch=[32, 32]),
    )
    model.learn(300)
    buf = model.replay_buffer
    assert isinstance(buf, cls) and model.num_timesteps == 300
    assert buf.size() == (300 if cls is GWRReplayBuffer else 256)
    assert model._n_updates >= (300 - 100) // 2 - 1
    b = buf.sample(16)
    assert [tuple(t.shape) for t in b[:5]] == [(16, 4), (16, 1), (16, 4), (16, 1), (16, 1)]
    env.close()


@pytest.mark.parametrize("cls", [ReservoirReplayBuffer, CoverageReplayBuffer])
def test_pickled_and_npz_buffers_give_the_same_next_batch(cls, tmp_path):
    model = TD3(
        "MlpPolicy",
        ENV,
        replay_buffer_class=cls,
        buffer_size=64,
        learning_starts=50,
        batch_size=16,
        seed=0,
        device="cpu",
        policy_kwargs=dict(net_arch=[16]),
    )
    model.learn(120)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    model.replay_buffer.memory.save(tmp_path / "memory.npz")
    want = model.replay_buffer.sample(32)
    for how in ("pickle", "npz"):
        other = TD3("MlpPolicy", ENV, replay_buffer_class=cls, buffer_size=64, seed=1, device="cpu")
        if how == "pickle":
            load_replay_buffer(other, tmp_path / "buffer.pkl")
        else:
            other.replay_buffer.load_memory(tmp_path / "memory.npz")
        got = other.replay_buffer.sample(32)
        assert all(torch.equal(w, g) for w, g in zip(want[:5], got[:5])), how
    gwr = TD3("MlpPolicy", ENV, replay_buffer_class=GWRReplayBuffer, device="cpu")
    with pytest.raises(
        ValueError, match=rf"holds a {cls.__name__}, but this model's buffer is a GWRReplayBuffer"
    ):
        load_replay_buffer(gwr, tmp_path / "buffer.pkl")


@pytest.mark.parametrize(
    "memory, cls",
    [
        ("reservoir", ReservoirReplayBuffer),
        ("coverage", CoverageReplayBuffer),
        ("fifo", ReplayBuffer),
        ("gwr", GWRReplayBuffer),
    ],
)
def test_make_sb3_model_builds_each_memorys_buffer(memory, cls):
    cfg = TrainConfig(env=ENV, memory=memory, capacity=300, seed=2, coverage_max_nodes=8)
    model = make_sb3_model("sb3-td3", ENV, seed=cfg.seed, learning_starts=1_000, **sb3_memory(cfg))
    buf = model.replay_buffer
    assert type(buf) is cls
    if memory in ("reservoir", "coverage"):
        assert buf.memory.capacity == 300 and buf.memory.storage_dtype == "float32"
        assert np.array_equal(
            buf.memory.rng.integers(0, 10**9, 3), np.random.default_rng(2).integers(0, 10**9, 3)
        )
    if memory == "coverage":
        assert buf.memory.max_nodes == 8
    if memory == "fifo":
        assert buf.buffer_size == 300
    model.learn(20)
    size, nbytes = memory_stats(model)
    assert size == (len(buf.memory) if memory == "gwr" else 20) and nbytes > 0


def test_sb3_memory_passes_the_byte_budget_and_refuses_it_for_sb3s_fifo():
    cfg = TrainConfig(env=ENV, memory="reservoir", capacity_bytes="20kB", storage_dtype="float16")
    assert sb3_memory(cfg) == {
        "memory": "reservoir",
        "buffer_size": 1_000_000,
        "memory_kwargs": {"storage_dtype": "float16", "capacity_bytes": "20kB"},
    }
    model = make_sb3_model("td3", ENV, **sb3_memory(cfg))
    assert model.replay_buffer.memory.capacity_bytes == 20_000
    with pytest.raises(
        ValueError, match="memory 'fifo' is SB3's own ReplayBuffer: it takes no capacity_bytes"
    ):
        sb3_memory(TrainConfig(env=ENV, memory="fifo", storage_dtype="float16"))
    with pytest.raises(ValueError, match="memory must be one of gwr, fifo, reservoir, coverage; got 'lifo'"):
        make_sb3_model("td3", ENV, None, memory="lifo")
    with pytest.raises(ValueError, match="takes no memory keywords; got seed"):
        make_sb3_model("td3", ENV, {"seed": 1}, memory="fifo")
