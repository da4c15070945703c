"""The map as a TorchRL replay buffer: GWRReplayBuffer takes collector batches ((batch,), (batch,
time), (n_envs, time); trajectories as separate chains), gives TorchRL's keys, shapes and dtypes
(which TD3Loss and SACLoss read), and its state, files and map continue exactly.

Exact values come from an "exact" map (a_T = h_T = 1, K = 0, eps_n = 0: every distinct state is a
node at exactly that state, nothing moves), as in tests/integrations/test_sb3.py."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torchrl")

import torch  # noqa: E402
from tensordict import TensorDict  # noqa: E402
from torchrl.data import ReplayBuffer  # noqa: E402

from mapreplay import GWRReplay  # noqa: E402
from mapreplay.integrations.torchrl import GWRReplayBuffer  # noqa: E402
from torchrl_batches import batch  # noqa: E402

EXACT = dict(activation_threshold=1.0, habituation_threshold=1.0, context_depth=0, eps_n=0.0)


def edges(rb: GWRReplayBuffer) -> dict[tuple[tuple[float, ...], tuple[float, ...]], bool]:
    """The map's transitions (state, next state) -> done, from a batch large enough to draw all."""
    b = rb.sample(4_000)
    return {
        (tuple(s), tuple(t)): bool(d)
        for s, t, d in zip(
            b["observation"].tolist(), b["next", "observation"].tolist(), b["next", "done"][:, 0]
        )
    }


def test_a_transition_comes_back_with_torchrls_keys_shapes_and_dtypes():
    rb = GWRReplayBuffer(batch_size=3, **EXACT)
    assert isinstance(rb, ReplayBuffer) and (len(rb), rb.nbytes, rb.memory) == (0, 0, None)
    assert rb.extend(batch([[10, 20]], [[11, 21]], [0.25], [2.5], [True])).tolist() == [-1]  # no row indices
    assert (len(rb), rb.write_count, len(rb.memory)) == (1, 1, 4)  # 2 start nodes + s + s'
    td = rb.sample()
    assert td.batch_size == torch.Size([3]) and td.device == torch.device("cpu")
    want = {
        "observation": ([[10.0, 20.0]] * 3, torch.float32),
        "action": ([[0.25]] * 3, torch.float32),
        ("next", "observation"): ([[11.0, 21.0]] * 3, torch.float32),
        ("next", "reward"): ([[2.5]] * 3, torch.float32),
        ("next", "done"): ([[True]] * 3, torch.bool),
        ("next", "terminated"): ([[True]] * 3, torch.bool),
    }
    assert set(td.keys(include_nested=True, leaves_only=True)) == set(want)
    for key, (value, dtype) in want.items():
        assert td[key].dtype == dtype and td[key].tolist() == value, key
    assert rb.nbytes == rb.memory.nbytes == sum(rb.memory_report().values())


def test_td3_and_sac_losses_read_its_batches():
    from tensordict.nn import NormalParamExtractor, TensorDictModule
    from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
    from torchrl.modules.tensordict_module import SafeModule
    from torchrl.objectives import SACLoss, TD3Loss

    rb = GWRReplayBuffer(batch_size=16, seed=1)
    rng = np.random.default_rng(0)
    s = rng.normal(size=(40, 2))
    rb.extend(batch(s[:-1], s[1:], rng.uniform(-1, 1, 39), rng.normal(size=39), [False] * 38 + [True]))
    td = rb.sample()
    qvalue = ValueOperator(
        MLP(in_features=3, out_features=1, num_cells=[8]), in_keys=["observation", "action"]
    )
    actor = SafeModule(
        MLP(in_features=2, out_features=1, num_cells=[8]), in_keys=["observation"], out_keys=["action"]
    )
    td3 = TD3Loss(actor, qvalue, action_spec=None, bounds=(-1.0, 1.0))
    assert torch.isfinite(td3(td.clone())["loss_qvalue"])
    net = TensorDictModule(
        torch.nn.Sequential(MLP(in_features=2, out_features=2, num_cells=[8]), NormalParamExtractor()),
        in_keys=["observation"],
        out_keys=["loc", "scale"],
    )
    policy = ProbabilisticActor(net, in_keys=["loc", "scale"], distribution_class=TanhNormal)
    sac = SACLoss(policy, qvalue, target_entropy=-1.0)
    assert torch.isfinite(sac(td.clone())["loss_qvalue"])


def test_trajectories_in_one_batch_are_separate_chains():
    """Two trajectories interleaved in one (batch,) batch, as a collector of two environments
    gives them after reshape(-1): traj 0 is 10 -> 11 -> 12 (truncated), traj 2 is 30 -> 31; traj 1
    is 20 -> 21 -> 22 -> 23, the last terminated. No edge joins two trajectories."""
    rb = GWRReplayBuffer(**EXACT)
    obs = [[10, 0], [20, 0], [11, 0], [21, 0], [30, 0], [22, 0]]
    nxt = [[11, 0], [21, 0], [12, 0], [22, 0], [31, 0], [23, 0]]
    rb.extend(
        batch(
            obs,
            nxt,
            [0.1] * 6,
            [1] * 6,
            [False, False, False, False, False, True],
            truncated=[False, False, True, False, False, False],
            traj=[0, 1, 0, 1, 2, 1],
        )
    )
    assert (rb.memory.num_edges, len(rb)) == (6, 6)
    assert edges(rb) == {
        ((10, 0), (11, 0)): False,
        ((11, 0), (12, 0)): False,
        ((30, 0), (31, 0)): False,
        ((20, 0), (21, 0)): False,
        ((21, 0), (22, 0)): False,
        ((22, 0), (23, 0)): True,
    }


def test_each_trajectory_is_a_chain_of_the_map():
    """With the paper's settings (contexts K = 4) the buffer's map is, to the bit, a GWRReplay fed
    trajectory i as chain i; fed as one chain, another map. Without traj ids, an (n_envs, time)
    batch's rows are the chains, taken step by step."""
    rng = np.random.default_rng(3)
    walks = np.cumsum(rng.normal(0, 0.3, (2, 30, 2)), axis=1).astype(np.float32)  # (n_envs, time)
    acts = rng.uniform(-1, 1, (2, 29, 1)).astype(np.float32)
    flat = batch(
        walks[:, :-1], walks[:, 1:], acts, np.ones((2, 29)), np.zeros((2, 29)), traj=[[0] * 29, [1] * 29]
    )
    by_traj, by_row = GWRReplayBuffer(seed=5), GWRReplayBuffer(seed=5)
    by_traj.extend(flat.reshape(-1))  # env-major, as TorchRL's sota scripts extend
    by_row.extend(flat.exclude(("collector", "traj_ids")))  # (n_envs, time)
    per_env, env_major, one_chain = GWRReplay(2, 1, seed=5), GWRReplay(2, 1, seed=5), GWRReplay(2, 1, seed=5)
    for t in range(29):
        for i in range(2):
            per_env.add(walks[i, t], acts[i, t], walks[i, t + 1], 1.0, 0.0, chain=i)
    for i in range(2):
        for t in range(29):
            env_major.add(walks[i, t], acts[i, t], walks[i, t + 1], 1.0, 0.0, chain=i)
            one_chain.add(walks[i, t], acts[i, t], walks[i, t + 1], 1.0, 0.0)
    assert np.array_equal(by_row.memory.positions, per_env.positions)
    assert np.array_equal(by_traj.memory.positions, env_major.positions)
    assert by_traj.memory.num_edges == env_major.num_edges and len(by_traj) == env_major.num_transitions == 58
    assert one_chain.positions.shape != env_major.positions.shape or not np.array_equal(
        one_chain.positions, env_major.positions
    )


def test_a_trajectory_continues_across_batches_and_its_chain_is_freed_at_its_end():
    rb = GWRReplayBuffer(**EXACT)
    rb.extend(batch([[0, 0], [5, 0]], [[1, 0], [6, 0]], [0, 0], [0, 0], [False, False], traj=[7, 8]))
    assert rb.state_dict()["chains"] == {7: 0, 8: 1}
    rb.extend(batch([[1, 0], [6, 0]], [[2, 0], [7, 0]], [0, 0], [0, 0], [False, True], traj=[7, 8]))
    assert rb.state_dict()["chains"] == {7: 0}  # 8 ended: its chain is free for the next trajectory
    rb.extend(batch([[9, 0]], [[9, 1]], [0], [0], [False], traj=[9]))
    assert rb.state_dict()["chains"] == {7: 0, 9: 1}
    assert set(edges(rb)) == {
        ((0, 0), (1, 0)),
        ((1, 0), (2, 0)),
        ((5, 0), (6, 0)),
        ((6, 0), (7, 0)),
        ((9, 0), (9, 1)),
    }


def test_the_gwr_keywords_reach_the_map():
    rb = GWRReplayBuffer(activation_threshold=0.9, context_depth=2, seed=4, sampling="edge-count")
    rb.extend(batch([[0, 0]], [[1, 0]], [0], [0], [False]))
    want = GWRReplay(2, 1, activation_threshold=0.9, context_depth=2, seed=4, sampling="edge-count")
    want.add([0, 0], [0], [1, 0], 0.0, 0.0)
    assert rb.memory.params == want.params and np.array_equal(rb.memory.positions, want.positions)


# ---------------------------------------------------------------------------------------------
# state and files


def stream(rng, n):
    s = rng.normal(size=(n + 1, 2))
    return batch(
        s[:-1],
        s[1:],
        rng.uniform(-1, 1, n),
        rng.normal(size=n),
        rng.random(n) < 0.05,
        traj=np.repeat(np.arange(n // 10), 10),
    )


def test_dumps_and_loads_continue_exactly(tmp_path):
    rng = np.random.default_rng(1)
    first, second = stream(rng, 60), stream(rng, 40)
    second["collector", "traj_ids"] += 5  # trajectory 5 continues across the two batches
    rb = GWRReplayBuffer(batch_size=8, seed=2)
    rb.extend(first)
    rb.dumps(tmp_path / "rb")
    assert sorted(p.name for p in (tmp_path / "rb").iterdir()) == ["buffer.json", "memory.npz"]
    back = GWRReplayBuffer(seed=9)  # its own keywords give way to the file's
    back.loads(tmp_path / "rb")
    assert (len(back), back.write_count, back._batch_size) == (len(rb), 60, 8)
    assert all(
        torch.equal(x, y) for x, y in zip(rb.sample().values(True, True), back.sample().values(True, True))
    )
    rb.extend(second)
    back.extend(second)
    assert np.array_equal(rb.memory.positions, back.memory.positions)
    assert torch.equal(rb.sample(64)["observation"], back.sample(64)["observation"])


def test_state_dict_round_trips_through_torch_save(tmp_path):
    rng = np.random.default_rng(2)
    rb = GWRReplayBuffer(seed=3)
    rb.extend(stream(rng, 30))
    torch.save(rb.state_dict(), tmp_path / "rb.pt")
    back = GWRReplayBuffer()
    back.load_state_dict(torch.load(tmp_path / "rb.pt", weights_only=True))
    more = stream(rng, 20)
    rb.extend(more)
    back.extend(more)
    assert torch.equal(rb.sample(32)["next", "observation"], back.sample(32)["next", "observation"])


def test_the_map_alone_saves_to_the_projects_npz(tmp_path):
    rb = GWRReplayBuffer(seed=3)
    rb.extend(stream(np.random.default_rng(4), 30))
    rb.memory.save(tmp_path / "map.npz")
    other = GWRReplayBuffer()
    other.load_memory(tmp_path / "map.npz")
    assert isinstance(other.memory, GWRReplay) and len(other) == len(rb) == 30
    assert torch.equal(rb.sample(16)["action"], other.sample(16)["action"])


def test_empty_forgets_the_map():
    rb = GWRReplayBuffer(seed=3, **EXACT)
    rb.extend(batch([[0, 0]], [[1, 0]], [0], [0], [False], traj=[0]))
    rb.empty()
    assert (len(rb), rb.memory, rb.write_count, rb.state_dict()["chains"]) == (0, None, 0, {})


# ---------------------------------------------------------------------------------------------
# refused, with one line


def test_shapes_accepted_and_refused():
    rb = GWRReplayBuffer(**EXACT)
    three_d = batch(
        np.zeros((2, 2, 2, 2)), np.ones((2, 2, 2, 2)), np.zeros(8), np.zeros(8), np.zeros((2, 2, 2))
    )
    with pytest.raises(
        ValueError,
        match=r"^GWRReplayBuffer.extend takes a batch of shape \(batch,\), \(batch, "
        r"time\) or \(n_envs, time\); got \(2, 2, 2\): reshape it to \(-1, time\)$",
    ):
        rb.extend(three_d)
    one = batch([[0, 0]], [[1, 0]], [0], [0], [False])
    with pytest.raises(ValueError, match=r"got \(\): use add\(\) for one transition"):
        rb.extend(one[0])
    assert rb.add(one[0]) == -1 and len(rb) == 1
    with pytest.raises(
        ValueError, match="this map holds 2-d observations and 1-d actions; the batch has 3-d"
    ):
        rb.extend(
            TensorDict(
                {
                    "observation": torch.zeros(1, 3),
                    "action": torch.zeros(1, 1),
                    "next": {
                        "observation": torch.zeros(1, 3),
                        "reward": torch.zeros(1, 1),
                        "done": torch.zeros(1, 1, dtype=torch.bool),
                    },
                },
                batch_size=[1],
            )
        )


def test_bad_batches_change_nothing():
    rb = GWRReplayBuffer(**EXACT)
    rb.extend(batch([[0, 0]], [[1, 0]], [0], [0], [False]))
    bad = batch([[5, 0], [6, 0]], [[6, 0], [np.nan, 0]], [0, 0], [0, 0], [False, False])
    with pytest.raises(ValueError, match=r"needs finite 1-d \('next', 'observation'\) entries"):
        rb.extend(bad)
    with pytest.raises(KeyError, match=r"needs the entry \('next', 'reward'\)"):
        rb.extend(bad.exclude(("next", "reward")))
    assert (len(rb), rb.write_count, len(rb.memory)) == (1, 1, 4)


def test_unknown_keywords_and_what_the_map_cannot_do():
    with pytest.raises(TypeError) as err:
        GWRReplayBuffer(storage=None, activation_treshold=0.5)
    assert str(err.value).startswith(
        "GWRReplayBuffer.__init__() got an unexpected keyword argument "
        "'activation_treshold' (and 'storage'); the keywords it takes are batch_size, device, "
        "activation_threshold, "
    )
    with pytest.raises(ValueError, match=r"activation_threshold must be in \(0, 1\]"):
        GWRReplayBuffer(activation_threshold=2.0)
    rb = GWRReplayBuffer(**EXACT)
    rb.extend(batch([[0, 0]], [[1, 0]], [0], [0], [False]))
    for call in (
        lambda: rb[0],
        lambda: rb.update_priority(torch.tensor([0]), torch.tensor([1.0])),
        lambda: rb.extend(batch([[1, 0]], [[2, 0]], [0], [0], [False]), update_priority=True),
    ):
        with pytest.raises(
            TypeError, match="GWRReplayBuffer has no row indices: the map makes its transitions"
        ):
            call()
    with pytest.raises(RuntimeError, match="batch_size not specified"):
        rb.sample()
    with pytest.raises(ValueError, match="cannot sample from an empty GWRReplayBuffer"):
        GWRReplayBuffer().sample(4)
