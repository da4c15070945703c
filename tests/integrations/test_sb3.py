"""The Stable-Baselines3 plug-in: GWRReplayBuffer inside SB3's DDPG, TD3 and SAC.

Exact values come from an "exact" map: activation_threshold = habituation_threshold = 1 and
context_depth = 0 make every distinct state its own node at exactly that position, so every
transition added comes back unchanged and a large batch lists the map's edges.
"""

from __future__ import annotations

import importlib
import subprocess
import sys
from typing import Any

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import gymnasium as gym  # noqa: E402
import torch  # noqa: E402
from gymnasium import spaces  # noqa: E402
from stable_baselines3 import SAC, TD3  # noqa: E402
from stable_baselines3.common.buffers import ReplayBuffer  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402
from stable_baselines3.common.noise import NormalActionNoise  # noqa: E402
from stable_baselines3.common.type_aliases import ReplayBufferSamples  # noqa: E402
from stable_baselines3.common.vec_env import VecNormalize  # noqa: E402

from mapreplay import Batch, GWRReplay, MemoryFileError  # noqa: E402
from mapreplay.integrations.sb3 import (  # noqa: E402
    GWRReplayBuffer,
    SB3Agent,
    StepCallback,
    load_replay_buffer,
    load_sb3,
    make_sb3_model,
    memory_stats,
    save_sb3,
)

ENV = "InvertedPendulum-v5"
EXACT = dict(activation_threshold=1.0, habituation_threshold=1.0, context_depth=0)
OBS2 = spaces.Box(-100.0, 100.0, (2,), np.float32)
ACT1 = spaces.Box(-1.0, 1.0, (1,), np.float32)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """SB3 on a shared CPU is many times slower with torch's default thread count."""
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def exact_buffer(n_envs: int = 1, **kw: Any) -> GWRReplayBuffer:
    return GWRReplayBuffer(1_000, OBS2, ACT1, device="cpu", n_envs=n_envs, **{**EXACT, **kw})


def step(
    buf: GWRReplayBuffer, obs, next_obs, action, reward, done, infos: list[dict[str, Any]] | None = None
) -> None:
    """One vectorised ``add`` as SB3's ``_store_transition`` makes it (rows = environments)."""
    n = buf.n_envs
    buf.add(
        np.array(obs, np.float32).reshape(n, -1),
        np.array(next_obs, np.float32).reshape(n, -1),
        np.array(action, np.float32).reshape(n, -1),
        np.array(reward, np.float32).reshape(n),
        np.array(done, bool).reshape(n),
        infos if infos is not None else [{} for _ in range(n)],
    )


def edge_set(mem: GWRReplay) -> set[tuple[tuple[float, ...], tuple[float, ...]]]:
    """The map's temporal edges as (state, next_state) pairs, from a batch large enough to
    draw every edge of these tiny maps (seeded, so deterministic)."""
    b = mem.sample(4_000)
    return {(tuple(s.tolist()), tuple(t.tolist())) for s, t in zip(b.states, b.next_states)}


# ---------------------------------------------------------------------------------------------
# the optional extra


def test_import_mapreplay_does_not_import_sb3():
    code = "import sys, mapreplay, mapreplay.integrations; print('stable_baselines3' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_missing_sb3_says_how_to_install(monkeypatch):
    for name in [m for m in sys.modules if m.startswith("stable_baselines3.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # its import now fails
    monkeypatch.delitem(sys.modules, "mapreplay.integrations.sb3")
    with pytest.raises(ImportError, match=r"pip install mapreplay\[sb3\]"):
        importlib.import_module("mapreplay.integrations.sb3")


# ---------------------------------------------------------------------------------------------
# the buffer by hand


def test_is_a_replay_buffer_without_its_arrays():
    buf = GWRReplayBuffer(10**12, OBS2, ACT1)  # SB3's arrays at this size would not fit anywhere
    assert isinstance(buf, ReplayBuffer)
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        assert not hasattr(buf, name)
    assert isinstance(buf.memory, GWRReplay)
    assert (buf.memory.state_dim, buf.memory.action_dim) == (2, 1)
    assert (buf.size(), buf.pos, buf.full, buf.n_envs) == (0, 0, False, 1)
    assert buf.handle_timeout_termination and not buf.optimize_memory_usage
    assert buf.memory.params["activation_threshold"] == 0.95  # GWRReplay's defaults


def test_a_transition_comes_back_exactly_with_sb3_shapes_and_dtypes():
    buf = exact_buffer()
    step(buf, [10, 20], [11, 21], [0.25], 2.5, False)
    assert (buf.size(), buf.pos, len(buf.memory)) == (1, 1, 4)  # 2 start nodes + s + s'
    batch = buf.sample(3)
    assert isinstance(batch, ReplayBufferSamples)
    expect = {
        "observations": [[10, 20]] * 3,
        "actions": [[0.25]] * 3,
        "next_observations": [[11, 21]] * 3,
        "dones": [[0.0]] * 3,
        "rewards": [[2.5]] * 3,
    }
    for name, value in expect.items():
        t = getattr(batch, name)
        assert t.dtype == torch.float32 and t.device == torch.device("cpu")
        assert torch.equal(t, torch.tensor(value, dtype=torch.float32)), name
    assert batch.discounts is None


@pytest.mark.parametrize(
    "device",
    [
        "cpu",
        pytest.param(
            "cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
        ),
    ],
)
def test_batches_land_on_the_buffer_device(device):
    buf = GWRReplayBuffer(1_000, OBS2, ACT1, device=device, **EXACT)
    step(buf, [10, 20], [11, 21], [0.25], 2.5, False)
    b = buf.sample(2)
    assert {t.device.type for t in b[:5]} == {device}
    assert b.observations.cpu().tolist() == [[10.0, 20.0]] * 2


def test_terminal_state_is_done():
    buf = exact_buffer()
    step(buf, [10, 0], [11, 0], [0.5], 1.0, True, [{"terminal_observation": np.array([11, 0])}])
    b = buf.sample(2)
    assert b.dones.tolist() == [[1.0], [1.0]]
    assert b.next_observations.tolist() == [[11.0, 0.0]] * 2


@pytest.mark.parametrize("handle_timeout", [True, False])
def test_a_timeout_never_creates_an_edge(handle_timeout):
    buf = exact_buffer(handle_timeout_termination=handle_timeout)
    step(buf, [10, 0], [11, 0], [0.1], 1.0, False)
    # a time-limit truncation; SB3 has already put the true final observation in next_obs
    step(
        buf,
        [11, 0],
        [12, 0],
        [0.2],
        1.0,
        True,
        [{"TimeLimit.truncated": True, "terminal_observation": np.array([12.0, 0.0])}],
    )
    step(buf, [50, 0], [51, 0], [0.3], 1.0, False)  # the reset state starts the next episode
    mem = buf.memory
    assert (mem.num_edges, mem.num_transitions, len(mem), buf.size()) == (3, 3, 2 + 5, 3)
    assert edge_set(mem) == {((10, 0), (11, 0)), ((11, 0), (12, 0)), ((50, 0), (51, 0))}
    b = mem.sample(4_000)
    final = (b.next_states == [12, 0]).all(axis=1)
    # truncation is not termination (SB3 issue #284); without the option SB3 treats it as one
    assert set(b.dones[final, 0].tolist()) == {0.0 if handle_timeout else 1.0}
    assert set(b.dones[~final, 0].tolist()) == {0.0}


def test_every_episode_end_ends_its_own_chain(monkeypatch):
    buf = exact_buffer(n_envs=3)
    ended: list[int] = []
    monkeypatch.setattr(buf.memory, "end_chain", ended.append)
    step(
        buf,
        [[0, 0], [1, 0], [2, 0]],
        [[0, 1], [1, 1], [2, 1]],
        [[0], [0], [0]],
        [0, 0, 0],
        [False, True, True],
        [{}, {"TimeLimit.truncated": True}, {}],
    )
    assert ended == [1, 2]


def test_two_envs_keep_two_chains_in_one_map():
    buf = exact_buffer(n_envs=2)
    # env 0: 10 -> 11 -> 12 (timeout), reset 30 -> 31;   env 1: 20 -> 21 -> 22 -> 23
    step(buf, [[10, 0], [20, 0]], [[11, 0], [21, 0]], [[0.1], [0.5]], [1, 2], [False, False])
    step(
        buf,
        [[11, 0], [21, 0]],
        [[12, 0], [22, 0]],
        [[0.1], [0.5]],
        [1, 2],
        [True, False],
        [{"TimeLimit.truncated": True}, {}],
    )
    step(buf, [[30, 0], [22, 0]], [[31, 0], [23, 0]], [[0.1], [0.5]], [1, 2], [False, False])
    mem = buf.memory
    assert (mem.num_edges, mem.num_transitions, len(mem), buf.pos) == (6, 6, 2 + 9, 3)
    assert edge_set(mem) == {
        ((10, 0), (11, 0)),
        ((11, 0), (12, 0)),
        ((30, 0), (31, 0)),
        ((20, 0), (21, 0)),
        ((21, 0), (22, 0)),
        ((22, 0), (23, 0)),
    }
    b = mem.sample(4_000)
    from_env1 = b.states[:, 0] >= 20
    from_env1 &= b.states[:, 0] < 30
    assert set(b.actions[from_env1, 0].tolist()) == {0.5}
    assert set(b.rewards[from_env1, 0].tolist()) == {2.0}


def test_env_i_is_chain_i_of_the_memory():
    """With the paper's settings (context K = 4) the buffer's map is, to the bit, a GWRReplay fed
    env i as chain i; feeding both envs as one chain gives another map."""
    rng = np.random.default_rng(3)
    walks = np.cumsum(rng.normal(0, 0.3, (40, 2, 2)), axis=0).astype(np.float32)
    acts = rng.uniform(-1, 1, (40, 2, 1)).astype(np.float32)
    buf = GWRReplayBuffer(1_000, OBS2, ACT1, n_envs=2, seed=5)
    per_env, one_chain = GWRReplay(2, 1, seed=5), GWRReplay(2, 1, seed=5)
    for t in range(39):
        step(buf, walks[t], walks[t + 1], acts[t], [1.0, -1.0], [False, False])
        for i in range(2):
            per_env.add(walks[t, i], acts[t, i], walks[t + 1, i], [1.0, -1.0][i], 0.0, chain=i)
            one_chain.add(walks[t, i], acts[t, i], walks[t + 1, i], [1.0, -1.0][i], 0.0)
    assert np.array_equal(buf.memory.positions, per_env.positions)
    assert buf.memory.num_edges == per_env.num_edges
    got, want = buf.memory.sample(64), per_env.sample(64)
    assert all(np.array_equal(x, y) for x, y in zip(got, want))
    assert one_chain.positions.shape != per_env.positions.shape or not np.array_equal(
        one_chain.positions, per_env.positions
    )


def test_vec_normalize_env_normalises_the_batch():
    buf = exact_buffer()
    step(buf, [10, 20], [11, 21], [0.25], 2.5, False)
    venv = VecNormalize(make_vec_env(ENV, n_envs=1), norm_obs=True, norm_reward=True)
    # statistics for the buffer's 2-d observations (the env's own are never used here)
    venv.obs_rms.mean, venv.obs_rms.var = np.array([1.0, 2.0]), np.array([4.0, 9.0])
    venv.ret_rms.var = np.array(16.0)
    b = buf.sample(1, env=venv)
    want = np.clip((np.array([10, 20]) - [1, 2]) / np.sqrt(np.array([4, 9]) + venv.epsilon), -10, 10)
    assert np.allclose(b.observations.numpy(), want[None], rtol=1e-6)
    assert b.observations.dtype == torch.float32 and b.rewards.dtype == torch.float32
    assert np.allclose(b.rewards.numpy(), 2.5 / np.sqrt(16 + venv.epsilon), rtol=1e-6)
    venv.close()


def test_reset_forgets_everything():
    buf = exact_buffer(seed=7)
    step(buf, [10, 20], [11, 21], [0.25], 2.5, False)
    buf.reset()
    assert (buf.size(), buf.pos, len(buf.memory), buf.memory.num_edges) == (0, 0, 2, 0)
    assert np.array_equal(buf.memory.positions, GWRReplay(2, 1, seed=7, **EXACT).positions)
    with pytest.raises(ValueError, match="no transition yet"):
        buf.sample(4)


# ---------------------------------------------------------------------------------------------
# bad configurations


@pytest.mark.parametrize(
    ("obs_space", "act_space", "match"),
    [
        (spaces.Dict({"a": OBS2}), ACT1, "Dict observations"),
        (spaces.Box(0, 255, (32, 32, 3), np.uint8), ACT1, "image observations"),
        (spaces.Box(0, 1, (3, 8, 8), np.float32), ACT1, "image observations"),
        (spaces.Box(0, 1, (3, 4), np.float32), ACT1, "1-d observations"),
        (spaces.Discrete(5), ACT1, "Box observation space"),
        (OBS2, spaces.Discrete(3), "Box action space"),
    ],
)
def test_spaces_the_map_cannot_hold(obs_space, act_space, match):
    with pytest.raises(ValueError, match=match):
        GWRReplayBuffer(100, obs_space, act_space)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(optimize_memory_usage=True), "optimize_memory_usage"),
        (dict(n_envs=0), "n_envs"),
        (
            dict(activation_treshold=0.5),
            "unexpected keyword argument 'activation_treshold'.*activation_threshold",
        ),
        (dict(activation_threshold=2.0), r"activation_threshold must be in \(0, 1\]"),
        (dict(sampling="fifo"), "sampling must be one of"),
    ],
)
def test_bad_keywords(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GWRReplayBuffer(100, OBS2, ACT1, **kwargs)


def test_context_dtype_reaches_the_map():
    buf = GWRReplayBuffer(100, OBS2, ACT1, context_dtype="float16")
    assert buf.memory.params["context_dtype"] == "float16"
    assert GWRReplayBuffer(100, OBS2, ACT1).memory.params["context_dtype"] == "float32"


def test_variant_reaches_the_map():
    from mapreplay.integrations.sb3 import GWR_KEYWORDS

    assert "variant" in GWR_KEYWORDS  # every keyword-only argument of GWRReplay
    p = GWRReplayBuffer(100, OBS2, ACT1, variant="authors-code").memory.params
    assert (p["variant"], p["sampling"]) == ("authors-code", "edge-count")
    p = GWRReplayBuffer(100, OBS2, ACT1).memory.params
    assert (p["variant"], p["sampling"]) == ("paper", "uniform-node")
    with pytest.raises(ValueError, match="contradicts variant='authors-code'"):
        GWRReplayBuffer(100, OBS2, ACT1, variant="authors-code", sampling="uniform-node")


def test_authors_code_links_a_timeouts_reset_state_with_action_0():
    buf = exact_buffer(variant="authors-code")
    step(buf, [10, 0], [11, 0], [0.1], 1.0, False)
    step(
        buf,
        [11, 0],
        [12, 0],
        [0.2],
        1.0,
        True,
        [{"TimeLimit.truncated": True, "terminal_observation": np.array([12.0, 0.0])}],
    )
    step(buf, [50, 0], [51, 0], [0.3], 1.0, False)
    mem = buf.memory
    assert (mem.num_edges, mem.num_transitions, len(mem)) == (4, 4, 2 + 5)
    assert edge_set(mem) == {((10, 0), (11, 0)), ((11, 0), (12, 0)), ((12, 0), (50, 0)), ((50, 0), (51, 0))}
    b = mem.sample(4_000)
    reset = (b.states == [12, 0]).all(axis=1)
    assert set(b.actions[reset, 0].tolist()) == {0.0} and set(b.rewards[reset, 0].tolist()) == {0.0}


def test_bad_rows():
    buf = exact_buffer(n_envs=2)
    with pytest.raises(ValueError, match=r"obs must have shape \(2, 2\)"):
        buf.add(np.zeros((1, 2)), np.zeros((2, 2)), np.zeros((2, 1)), np.zeros(2), np.zeros(2), [{}, {}])
    with pytest.raises(ValueError, match="one dict per environment"):
        buf.add(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros((2, 1)), np.zeros(2), np.zeros(2), [{}])
    with pytest.raises(ValueError, match="finite"):
        step(buf, [[0, np.nan], [0, 0]], [[1, 1], [1, 1]], [[0], [0]], [0, 0], [False, False])


def test_sb3_passes_optimize_memory_usage_and_gets_the_error():
    with pytest.raises(ValueError, match="optimize_memory_usage"):
        TD3(
            "MlpPolicy",
            ENV,
            replay_buffer_class=GWRReplayBuffer,
            optimize_memory_usage=True,
            replay_buffer_kwargs=dict(handle_timeout_termination=False),
        )


# ---------------------------------------------------------------------------------------------
# inside SB3


@pytest.mark.parametrize("n_envs", [1, 2])
@pytest.mark.parametrize("algo", [TD3, SAC])
def test_sb3_learns_with_the_buffer(algo, n_envs):
    env = make_vec_env(ENV, n_envs=n_envs, seed=0)
    model = algo(
        "MlpPolicy",
        env,
        replay_buffer_class=GWRReplayBuffer,
        learning_starts=100,
        batch_size=32,
        seed=0,
        device="cpu",
        replay_buffer_kwargs=dict(activation_threshold=0.95),
        policy_kwargs=dict(net_arch=[32, 32]),
    )
    model.learn(300)
    buf = model.replay_buffer
    assert isinstance(buf, GWRReplayBuffer) and buf.n_envs == n_envs
    assert buf.size() == model.num_timesteps == 300  # every env step linked into the map
    assert buf.pos == 300 // n_envs
    assert 2 < len(buf.memory) <= 2 + 300 + 300
    assert model._n_updates >= (300 - 100) // n_envs - 1  # one gradient step per vector step
    b = buf.sample(16)
    assert [tuple(t.shape) for t in b[:5]] == [(16, 4), (16, 1), (16, 4), (16, 1), (16, 1)]
    assert all(t.dtype == torch.float32 for t in b[:5])
    env.close()


@pytest.mark.parametrize("n_envs", [1, 2])
def test_the_true_final_observation_is_stored(n_envs):
    """Through SB3's own loop: episodes end by termination (the pole falls under random
    actions) and by a 10-step time limit; the stored final states are the
    ``terminal_observation``s, terminated ones done 1 and truncated ones done 0, and the
    reset observations start unlinked chains (one edge per transition, none more)."""
    env = make_vec_env(ENV, n_envs=n_envs, seed=1, env_kwargs=dict(max_episode_steps=10))
    finals: dict[tuple[float, ...], float] = {}

    def record(local: dict[str, Any], _: Any) -> bool:
        for i, done in enumerate(local["dones"]):
            if done:
                info = local["infos"][i]
                obs = tuple(np.float32(info["terminal_observation"]).tolist())
                finals[obs] = 0.0 if info["TimeLimit.truncated"] else 1.0
        return True

    model = TD3(
        "MlpPolicy",
        env,
        replay_buffer_class=GWRReplayBuffer,
        learning_starts=10_000,
        replay_buffer_kwargs=EXACT,
        seed=0,
        device="cpu",
    )
    model.learn(120, callback=record)
    mem = model.replay_buffer.memory
    assert 0.0 in finals.values() and 1.0 in finals.values()
    positions = {tuple(p.tolist()) for p in mem.positions}
    assert set(finals) <= positions
    b = mem.sample(20_000)
    seen = {tuple(s.tolist()): float(d) for s, d in zip(b.next_states, b.dones[:, 0])}
    assert {s: seen[s] for s in finals} == finals
    assert mem.num_edges == mem.num_transitions == 120  # distinct states: one edge each
    env.close()


def test_save_and_load_replay_buffer_give_the_same_next_batch(tmp_path):
    model = TD3(
        "MlpPolicy",
        ENV,
        replay_buffer_class=GWRReplayBuffer,
        learning_starts=50,
        batch_size=16,
        seed=0,
        device="cpu",
        policy_kwargs=dict(net_arch=[16]),
    )
    model.learn(120)
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    want = model.replay_buffer.sample(32)
    other = TD3("MlpPolicy", ENV, replay_buffer_class=GWRReplayBuffer, seed=1, device="cpu")
    other.load_replay_buffer(tmp_path / "buffer.pkl")
    loaded = other.replay_buffer
    assert isinstance(loaded, GWRReplayBuffer) and loaded.size() == 120
    got = loaded.sample(32)
    for name, w, g in zip(ReplayBufferSamples._fields, want, got):
        assert (w is None and g is None) or torch.equal(w, g), name
    other.learn(20, reset_num_timesteps=False)  # and SB3 trains on with it
    assert loaded.size() == 140


# ---------------------------------------------------------------------------------------------
# what the training loop calls


@pytest.mark.parametrize("algo", ["sb3-ddpg", "sb3-td3", "sb3-sac", "TD3"])
def test_make_sb3_model(algo):
    gwr = dict(activation_threshold=0.9, context_depth=2)
    model = make_sb3_model(
        algo, ENV, gwr, seed=4, batch_size=64, discount=0.98, tau=0.01, learning_starts=7, expl_noise=0.2
    )
    assert type(model).__name__ == algo.removeprefix("sb3-").upper()
    buf = model.replay_buffer
    assert isinstance(buf, GWRReplayBuffer)
    assert buf.memory.params["activation_threshold"] == 0.9 and buf.memory.K == 2
    assert np.array_equal(buf.memory.positions, GWRReplay(4, 1, seed=4, **gwr).positions)
    assert (model.batch_size, model.gamma, model.tau, model.learning_starts) == (64, 0.98, 0.01, 7)
    if algo == "sb3-sac":
        assert model.action_noise is None
    else:
        assert isinstance(model.action_noise, NormalActionNoise)
        assert np.array_equal(model.action_noise._sigma, [0.2])
    size, nbytes = memory_stats(model)
    assert (size, nbytes) == (2, buf.memory.nbytes)


def test_make_sb3_model_fifo_and_errors():
    model = make_sb3_model("sb3-td3", ENV, None, buffer_size=500, learning_starts=1_000)
    assert type(model.replay_buffer) is ReplayBuffer and model.replay_buffer.buffer_size == 500
    model.learn(30)
    size, nbytes = memory_stats(model)
    assert size == 30 and nbytes == sum(
        getattr(model.replay_buffer, k).nbytes
        for k in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
    )
    with pytest.raises(ValueError, match="algo must be one of"):
        make_sb3_model("sb3-ppo", ENV, {})
    with pytest.raises(ValueError, match="expl_noise"):
        make_sb3_model("td3", ENV, {}, expl_noise=-1)
    with pytest.raises(ValueError, match="unexpected keyword argument 'capacity'"):
        make_sb3_model("td3", ENV, {"capacity": 10})


def test_step_callback_calls_at_multiples():
    calls: list[int] = []
    model = make_sb3_model("td3", make_vec_env(ENV, n_envs=2, seed=0), {}, learning_starts=1_000)
    model.learn(100, callback=StepCallback(25, calls.append))
    assert calls == [26, 50, 76, 100]  # 2 steps at a time: each multiple once, at most 1 late
    stop = StepCallback(20, lambda t: t < 40)
    model.learn(100, callback=stop)
    assert model.num_timesteps == 40
    with pytest.raises(ValueError, match="every"):
        StepCallback(0, print)


def test_save_sb3_and_load_sb3_resume_the_run(tmp_path):
    env = make_vec_env(ENV, n_envs=2, seed=0)
    model = make_sb3_model(
        "sb3-td3", env, {}, seed=0, learning_starts=40, batch_size=16, policy_kwargs=dict(net_arch=[16])
    )
    model.learn(80)
    save_sb3(model, tmp_path / "ckpt")
    want = model.replay_buffer.sample(8)
    actor = {k: v.clone() for k, v in model.actor.state_dict().items()}
    back = load_sb3("sb3-td3", tmp_path / "ckpt", make_vec_env(ENV, n_envs=2, seed=1))
    assert back.num_timesteps == 80 and isinstance(back.replay_buffer, GWRReplayBuffer)
    assert all(torch.equal(actor[k], v) for k, v in back.actor.state_dict().items())
    got = back.replay_buffer.sample(8)
    assert all(torch.equal(w, g) for w, g in zip(want[:5], got[:5]))
    edges = back.replay_buffer.memory.num_edges
    back.learn(20, reset_num_timesteps=False)
    assert back.num_timesteps == 100 and back.replay_buffer.size() == 100
    assert back.replay_buffer.memory.num_edges <= edges + 20
    with pytest.raises(ValueError, match="algo must be one of"):
        load_sb3("ppo", tmp_path / "ckpt", env)


def test_timings_add_up():
    buf = exact_buffer()
    assert buf.timings == {"mem_add_s": 0.0, "mem_sample_s": 0.0}
    step(buf, [10, 20], [11, 21], [0.25], 2.5, False)
    buf.sample(4)
    assert buf.timings["mem_add_s"] > 0 and buf.timings["mem_sample_s"] > 0
    buf.reset()
    assert buf.timings == {"mem_add_s": 0.0, "mem_sample_s": 0.0}


def test_gym_env_instance_is_accepted():
    env = gym.make(ENV)
    model = make_sb3_model("sac", env, EXACT, learning_starts=1_000)
    model.learn(10)
    assert model.replay_buffer.size() == 10


# ---------------------------------------------------------------------------------------------
# an SB3 learner inside the project's own loop


@pytest.mark.parametrize("algo", ["sb3-ddpg", "sb3-td3", "sb3-sac"])
def test_sb3_agent_learns_from_a_project_memory(algo, tmp_path):
    env = gym.make(ENV)
    low, high = env.action_space.low, env.action_space.high  # [-3, 3]
    agent = SB3Agent(
        algo, 4, 1, low, high, seed=0, discount=0.98, tau=0.01, policy_kwargs=dict(net_arch=[16])
    )
    assert (agent.model.gamma, agent.model.tau) == (0.98, 0.01)
    memory = GWRReplay(4, 1, seed=0)
    state, _ = env.reset(seed=0)
    losses: dict[str, float] = {}
    for t in range(150):  # Algorithm 1 in miniature: random start steps, then the policy
        action = env.action_space.sample() if t < 50 else agent.select_action(state)
        assert action.shape == (1,) and low[0] <= action[0] <= high[0]
        next_state, reward, terminated, truncated, _ = env.step(action)
        memory.add(state, action, next_state, float(reward), float(terminated))
        if t >= 50:
            losses = agent.update(memory.sample(16))
        state = next_state
        if terminated or truncated:
            memory.end_chain()
            state, _ = env.reset()
    assert agent.model._n_updates == 100 and "critic_loss" in losses
    torch.save(agent.state_dict(), tmp_path / "agent.pt")
    other = SB3Agent(
        algo, 4, 1, low, high, seed=9, discount=0.98, tau=0.01, policy_kwargs=dict(net_arch=[16])
    )
    other.load_state_dict(torch.load(tmp_path / "agent.pt", weights_only=True))
    probe = np.linspace(-0.1, 0.1, 4, dtype=np.float32)
    assert np.array_equal(other.select_action(probe), agent.select_action(probe))
    assert other.model._n_updates == 100
    batch = memory.sample(16)
    torch.manual_seed(1)
    want = agent.update(batch)
    torch.manual_seed(1)
    assert other.update(batch) == want  # optimisers, targets (and SAC's alpha) restored too
    env.close()


def test_sb3_agent_rescales_actions_to_sb3_units(monkeypatch):
    agent = SB3Agent("td3", 2, 2, [-3.0, 0.0], [3.0, 10.0], policy_kwargs=dict(net_arch=[8]))
    seen = []
    monkeypatch.setattr(
        agent.model, "train", lambda gradient_steps, batch_size: seen.append(agent._feed.sample(batch_size))
    )
    one = np.ones((1, 1), np.float32)
    agent.update(
        Batch(
            np.zeros((1, 2), np.float32),
            np.array([[3.0, 2.5]], np.float32),
            np.ones((1, 2), np.float32),
            2 * one,
            one,
        )
    )
    b = seen[0]
    assert b.actions.tolist() == [[1.0, -0.5]]
    assert (b.rewards.item(), b.dones.item(), b.next_observations.tolist()) == (2.0, 1.0, [[1, 1]])
    with pytest.raises(ValueError, match="finite action bounds"):
        SB3Agent("td3", 2, 1, -np.inf, 1.0)
    with pytest.raises(RuntimeError, match="project's memory"):
        agent.model.replay_buffer.add()


# ---------------------------------------------------------------------------------------------
# loading a buffer: checked before it replaces anything (item 11)


def _gwr_model(env=ENV, **kw):
    return TD3(
        "MlpPolicy",
        env,
        replay_buffer_class=GWRReplayBuffer,
        learning_starts=50,
        batch_size=16,
        seed=0,
        device="cpu",
        policy_kwargs=dict(net_arch=[16]),
        **kw,
    )


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A trained model's buffer as SB3 saves it (pickle) and its map as mapreplay saves it (npz),
    beside the buffer of a plain SB3 model and of a model on a task of other shapes."""
    from stable_baselines3.common.save_util import save_to_pkl

    from mapreplay import FIFOReplay

    tmp = tmp_path_factory.mktemp("buffers")
    model = _gwr_model()
    model.learn(120)
    model.save_replay_buffer(tmp / "gwr.pkl")
    model.replay_buffer.memory.save(tmp / "map.npz")
    plain = TD3(
        "MlpPolicy",
        ENV,
        buffer_size=200,
        learning_starts=1_000,
        seed=0,
        device="cpu",
        policy_kwargs=dict(net_arch=[16]),
    )
    plain.learn(30)
    plain.save_replay_buffer(tmp / "plain.pkl")
    save_to_pkl(
        tmp / "pendulum.pkl", GWRReplayBuffer(10, spaces.Box(-8.0, 8.0, (3,), np.float32), ACT1, device="cpu")
    )
    save_to_pkl(
        tmp / "two_envs.pkl",
        GWRReplayBuffer(10, model.observation_space, model.action_space, device="cpu", n_envs=2),
    )
    save_to_pkl(tmp / "not_a_buffer.pkl", {"observations": np.zeros(3)})
    GWRReplay(3, 1, seed=0).save(tmp / "map3.npz")
    FIFOReplay(4, 1).save(tmp / "fifo.npz")
    return tmp, model.replay_buffer.sample(32)


def test_load_replay_buffer_loads_a_buffer_of_the_model(saved):
    tmp, want = saved
    other = _gwr_model()
    load_replay_buffer(other, tmp / "gwr.pkl")
    assert isinstance(other.replay_buffer, GWRReplayBuffer) and other.replay_buffer.size() == 120
    got = other.replay_buffer.sample(32)
    assert all((w is None and g is None) or torch.equal(w, g) for w, g in zip(want, got))


@pytest.mark.parametrize(
    "name, message",
    [
        (
            "plain.pkl",
            "'{f}' holds a ReplayBuffer, but this model's buffer is a GWRReplayBuffer: loading it "
            "would replace the one with the other (nothing was loaded)",
        ),
        (
            "pendulum.pkl",
            "'{f}' holds a buffer of observations (3,), actions (1,) and 1 environment(s); "
            "this model has observations (4,), actions (1,) and 1 (nothing was loaded)",
        ),
        (
            "two_envs.pkl",
            "'{f}' holds a buffer of observations (4,), actions (1,) and 2 environment(s); "
            "this model has observations (4,), actions (1,) and 1 (nothing was loaded)",
        ),
        ("not_a_buffer.pkl", "'{f}' holds a dict, not an SB3 replay buffer (nothing was loaded)"),
        (
            "map.npz",
            "'{f}' is not an SB3 replay-buffer pickle (UnpicklingError: A load persistent id "
            "instruction was encountered, but no persistent_load function was specified.); a "
            "GWRReplay .npz (memory.save) loads with model.replay_buffer.load_memory(path)",
        ),
    ],
)
def test_load_replay_buffer_refuses_another_buffer_and_changes_nothing(saved, name, message):
    """A plain SB3 buffer silently replaced the map; one of other shapes failed at the next
    learn; an .npz was a bare UnpicklingError."""
    tmp, _ = saved
    model = _gwr_model()
    before = model.replay_buffer
    with pytest.raises(ValueError) as exc:
        load_replay_buffer(model, tmp / name)
    assert str(exc.value) == message.format(f=tmp / name)
    assert model.replay_buffer is before and before.size() == 0


def test_a_plain_model_refuses_a_map(saved):
    tmp, _ = saved
    plain = TD3("MlpPolicy", ENV, buffer_size=200, seed=0, device="cpu", policy_kwargs=dict(net_arch=[16]))
    before = plain.replay_buffer
    with pytest.raises(
        ValueError,
        match=r"holds a GWRReplayBuffer, but this model's buffer is a "
        r"ReplayBuffer",
    ):
        load_replay_buffer(plain, tmp / "gwr.pkl")
    assert plain.replay_buffer is before
    load_replay_buffer(plain, tmp / "plain.pkl")
    assert type(plain.replay_buffer) is ReplayBuffer and plain.replay_buffer.size() == 30


def test_load_memory_reads_a_saved_map_without_pickle(saved):
    tmp, want = saved
    model = _gwr_model()
    model.replay_buffer.load_memory(tmp / "map.npz")
    buf = model.replay_buffer
    assert buf.size() == 120
    got = buf.sample(32)  # the map and its random state: the same next batch as the saved model's
    assert all(torch.equal(w, g) for w, g in zip(want[:5], got[:5]))
    model.learn(20, reset_num_timesteps=False)  # and SB3 trains on with it
    assert buf.size() == 140


@pytest.mark.parametrize(
    "name, error, message",
    [
        (
            "map3.npz",
            ValueError,
            "'{f}' holds a map of 3-d states and 1-d actions; this buffer's are 2-d "
            "and 1-d (nothing was loaded)",
        ),
        ("fifo.npz", MemoryFileError, None),  # the memory's own messages (memory/base.py) name the file
        ("gwr.pkl", MemoryFileError, None),  # a pickle: np.load(allow_pickle=False) refuses it
    ],
)
def test_load_memory_refuses_another_map_and_changes_nothing(saved, name, error, message):
    tmp, _ = saved
    buf = exact_buffer()
    step(buf, [10, 20], [11, 21], [0.25], 2.5, False)
    before = buf.memory
    with pytest.raises(error) as exc:
        buf.load_memory(tmp / name)
    if message is not None:
        assert str(exc.value) == message.format(f=tmp / name)
    else:
        assert str(exc.value).startswith(f"'{tmp / name}' ")
    assert buf.memory is before and buf.size() == 1
