"""TrainConfig: the paper's defaults, one-place validation, make_memory."""

import dataclasses

import numpy as np
import pytest

from mapreplay.cli import main as cli_main
from mapreplay.memory import FIFOReplay, GWRParams, GWRReplay, ReservoirReplay
from mapreplay.training.config import GWR_KEYS, TrainConfig, env_spaces, make_memory


def test_defaults_are_the_papers():
    c = TrainConfig()
    # Algorithm 1 / Section 5.1
    assert (c.env, c.memory, c.seed) == ("InvertedPendulum-v5", "gwr", 0)
    assert (c.max_timesteps, c.start_timesteps, c.eval_freq, c.eval_episodes) == (100_000, 15_000, 2_500, 6)
    # Table 1, DDPG
    assert (c.batch_size, c.discount, c.tau, c.actor_lr, c.critic_lr) == (64, 0.99, 0.005, 4e-4, 1e-3)
    assert (c.critic_weight_decay, c.expl_noise, c.capacity) == (1e-2, 0.1, 1_000_000)
    assert c.flush_denormals is True  # rounding below 1.2e-38 only; run_config: False for old runs
    # Table 1, GWR-R
    assert c.gwr_kwargs() == {
        "activation_threshold": 0.95,
        "habituation_threshold": 0.8,
        "tau_b": 0.3,
        "tau_n": 0.1,
        "kappa": 1.05,
        "phi": 0.7,
        "context_depth": 4,
        "beta": 0.7,
        "max_edge_age": 10,
        "eps_b": 0.1,
        "eps_n": 0.001,
        "remove_isolated_nodes": False,
        "sampling": "uniform-node",
        "strict_habituation": False,
        "context_dtype": "float32",
        "variant": "paper",
    }
    assert (c.agent, c.runs_dir, c.run_name, c.checkpoint_every, c.torch_threads, c.progress) == (
        "ddpg",
        "runs",
        None,
        0,
        1,
        True,
    )


def test_gwr_keys_match_the_memorys_keywords():
    import inspect

    params = inspect.signature(GWRReplay.__init__).parameters
    assert set(GWR_KEYS) == {k for k in params if k not in ("self", "state_dim", "action_dim", "seed")}
    fields = {f.name: f.default for f in dataclasses.fields(GWRParams)}  # TrainConfig.gwr's
    for k in GWR_KEYS:  # same defaults as the memory's own (sampling: None, the variant's)
        assert fields[k] == params[k].default
    # and the same values once resolved: a default config builds the default map
    assert TrainConfig().gwr_kwargs() == GWRReplay(1, 1).params


def test_every_field_has_a_docstring_for_the_help():
    import inspect

    lines = [x.strip() for x in inspect.getsource(TrainConfig).splitlines()]
    for f in dataclasses.fields(TrainConfig):  # tyro shows the line under each field as its help
        i = next(i for i, x in enumerate(lines) if x.startswith(f"{f.name}:"))
        assert lines[i + 1].startswith('"""') and lines[i + 1].endswith('"""'), f.name


@pytest.mark.parametrize(
    "change, message",
    [
        ({"max_timesteps": 0}, "max_timesteps must be a positive integer; got 0"),
        ({"start_timesteps": -1}, "start_timesteps must be a non-negative integer; got -1"),
        ({"eval_freq": 0}, "eval_freq must be a positive integer; got 0"),
        ({"batch_size": 0}, "batch_size must be a positive integer; got 0"),
        ({"seed": -3}, "seed must be a non-negative integer; got -3"),
        ({"memory": "lru"}, "memory must be one of gwr, fifo, reservoir, coverage; got 'lru'"),
        ({"agent": "sac"}, "agent must be one of ddpg, sb3-ddpg, sb3-td3, sb3-sac; got 'sac'"),
        ({"discount": 1.5}, "discount must be in [0, 1]; got 1.5"),
        ({"tau": 0.0}, "tau must be in (0, 1]; got 0.0"),
        ({"actor_lr": -1.0}, "actor_lr must be in (0, inf); got -1.0"),
        ({"expl_noise": float("nan")}, "expl_noise must be in [0, inf); got nan"),
        ({"activation_threshold": 1.5}, "activation_threshold must be in (0, 1]; got 1.5"),
        ({"habituation_threshold": 0.0}, "habituation_threshold must be in (0, 1]; got 0.0"),
        ({"max_edge_age": 0}, "max_edge_age must be an integer >= 1; got 0"),
        ({"sampling": "random"}, "sampling must be one of"),
        ({"variant": "authors"}, "variant must be one of ('paper', 'authors-code'); got 'authors'"),
        ({"variant": "authors-code"}, "sampling='uniform-node' contradicts variant='authors-code'"),
        ({"run_name": "a/b"}, "run_name must be a plain folder name; got 'a/b'"),
        ({"torch_threads": 0}, "torch_threads must be a positive integer; got 0"),
    ],
)
def test_validate_says_what_is_wrong_in_one_line(change, message):
    cfg = dataclasses.replace(TrainConfig(), **change)
    with pytest.raises(ValueError) as exc:
        cfg.validate(check_env=False)
    assert str(exc.value).startswith(message)
    assert "\n" not in str(exc.value)


def test_the_variant_sets_the_sampling_unless_it_is_given():
    assert (TrainConfig().variant, TrainConfig().sampling) == ("paper", "uniform-node")
    cfg = TrainConfig(variant="authors-code").validate(check_env=False)
    assert cfg.sampling == "edge-count"  # recorded as what the run uses
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    mem = make_memory(cfg, 4, 1)
    assert (mem.params["variant"], mem.params["sampling"]) == ("authors-code", "edge-count")
    assert TrainConfig(sampling="edge-count").validate(check_env=False).variant == "paper"


def test_gwr_settings_are_checked_for_fifo_runs_too():
    with pytest.raises(ValueError, match="activation_threshold"):
        TrainConfig(memory="fifo", activation_threshold=2.0).validate(check_env=False)


def test_paper_defaults_validate_with_the_environment():
    assert TrainConfig().validate() is not None
    assert env_spaces("HalfCheetah-v5") == (17, 6)


@pytest.mark.parametrize(
    "env_id, message",
    [
        ("NoSuchEnv-v0", "unknown environment 'NoSuchEnv-v0'"),
        ("CartPole-v1", "CartPole-v1: the action space must be a 1-d Box"),
        ("FrozenLake-v1", "FrozenLake-v1: the observation space must be a 1-d Box"),
    ],
)
def test_environment_checks(env_id, message):
    with pytest.raises(ValueError) as exc:
        TrainConfig(env=env_id).validate()
    assert str(exc.value).startswith(message)


def test_make_memory():
    fifo = make_memory(TrainConfig(memory="fifo", capacity=10, seed=3), 4, 1)
    assert isinstance(fifo, FIFOReplay) and fifo.capacity == 10 and len(fifo) == 0
    gwr = make_memory(TrainConfig(memory="gwr", activation_threshold=0.9), 4, 1)
    assert isinstance(gwr, GWRReplay) and gwr.a_T == 0.9 and len(gwr) == 2  # two start nodes
    res = make_memory(TrainConfig(memory="reservoir", capacity=7, seed=3), 4, 1)
    assert isinstance(res, ReservoirReplay) and (res.capacity, res.state_dim, res.action_dim) == (7, 4, 1)
    assert res.rng.integers(1 << 30) == np.random.default_rng(3).integers(1 << 30)  # seeded from cfg.seed


def test_reservoir_is_a_memory_choice_with_the_fifos_capacity():
    assert TrainConfig(memory="reservoir", capacity=5000).validate(check_env=False).capacity == 5000
    assert TrainConfig(memory="reservoir").capacity == 1_000_000  # the FIFO's default
    with pytest.raises(ValueError, match="capacity must be a positive integer; got 0"):
        TrainConfig(memory="reservoir", capacity=0).validate(check_env=False)


def test_a_sweep_takes_the_reservoir(tmp_path, capsys):
    from mapreplay.experiments import sweep as sw

    cfg = tmp_path / "res.toml"
    cfg.write_text(
        'name = "res"\nseeds = [0, 1]\n\n[base]\nenv = "InvertedPendulum-v5"\nmax_timesteps = 300\n\n'
        '[[settings]]\nname = "reservoir"\nmemory = "reservoir"\ncapacity = 100\n\n'
        '[[settings]]\nname = "baseline"\nmemory = "fifo"\n'
    )
    assert cli_main(["sweep", str(cfg), "--storage", str(tmp_path / "sweeps"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "reservoir/InvertedPendulum-v5__reservoir__0" in out and "4 trials" in out
    trials = sw.load_sweep(cfg, tmp_path / "sweeps").trials
    res = [TrainConfig.from_dict(t.config).validate(check_env=False) for t in trials[:2]]
    assert [(c.memory, c.capacity, c.seed) for c in res] == [("reservoir", 100, 0), ("reservoir", 100, 1)]
    assert not (tmp_path / "sweeps").exists() or not any((tmp_path / "sweeps").rglob("*.csv"))


def test_dict_round_trip_and_unknown_keys():
    cfg = TrainConfig(env="Reacher-v5", seed=4, run_name="x")
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown TrainConfig settings: actvation_threshold"):
        TrainConfig.from_dict({"actvation_threshold": 0.9})
