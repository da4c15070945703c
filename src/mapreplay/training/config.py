"""Every setting of one training run, in one dataclass (tyro turns it into the flags of
``mapreplay train``). Defaults are the paper's (Table 1, Algorithm 1, Section 5.1).

The GWR-R parameters are :class:`~mapreplay.memory.map.params.GWRParams`, nested as ``cfg.gwr``;
they stay flat everywhere else: in the flags (``--activation-threshold``), in ``config.json``
(:meth:`TrainConfig.to_dict`), in sweep files, and as keywords and attributes of the config
(``TrainConfig(activation_threshold=0.9).activation_threshold``)."""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import tyro

from mapreplay.memory.base import ReplayMemory
from mapreplay.memory.map.params import GWR_KEYS, GWRParams

MEMORIES = ("gwr", "fifo", "reservoir", "coverage")
ROW_MEMORIES = ("fifo", "reservoir", "coverage")  # sized by capacity or capacity_bytes
DEFAULT_CAPACITY = 1_000_000
AGENTS = ("ddpg", "sb3-ddpg", "sb3-td3", "sb3-sac")  # sb3-*: Stable-Baselines3's, in this loop


@dataclass
class TrainConfig:
    """Train a DDPG agent from a replay memory (GWR-R, the FIFO baseline, reservoir replay or the
    coverage memory):
    Algorithm 1 of Hafez et al. 2023 with the settings of its Table 1."""

    # --- the task and the run ------------------------------------------------------------
    env: str = "InvertedPendulum-v5"
    """Gymnasium environment id (Box observations and actions)."""
    memory: Literal["gwr", "fifo", "reservoir", "coverage"] = "gwr"
    """Replay memory: gwr (the map, GWR-R), fifo (baseline), reservoir (uniform), coverage (map-kept rows)."""
    seed: int = 0
    """Seeds torch, numpy, the environment, its action space and the memory."""
    max_timesteps: int = 100_000
    """Environment steps in all (Algorithm 1)."""
    start_timesteps: int = 15_000
    """Random-action steps before the first update (Algorithm 1)."""
    eval_freq: int = 2_500
    """Evaluate at step 0 and every this many steps (and at the end)."""
    eval_episodes: int = 6
    """Noise-free episodes per evaluation, on an environment seeded seed + 100."""
    switch_at: int | None = None
    """Task-switching envs (mapreplay/...Switch-v0): steps of task A before B (default: the env's)."""

    # --- DDPG (Table 1) ------------------------------------------------------------------
    agent: str = "ddpg"
    """Learner: ddpg (the paper's, Table 1) or sb3-ddpg / sb3-td3 / sb3-sac (SB3's, same loop)."""
    batch_size: int = 64
    """Transitions per gradient step."""
    discount: float = 0.99
    """Discount factor gamma."""
    tau: float = 0.005
    """Target network soft-update rate."""
    actor_lr: float = 4e-4
    """Actor Adam learning rate."""
    critic_lr: float = 1e-3
    """Critic Adam learning rate."""
    critic_weight_decay: float = 1e-2
    """Critic Adam L2 weight decay."""
    expl_noise: float = 0.1
    """Std of the Gaussian exploration noise, as a fraction of the action range's half-width."""
    flush_denormals: bool = True
    """DDPG's update counts float32 values below 1.2e-38 as 0: 2-4.6x faster late in a run (rounding only)."""

    # --- GWR-R (Table 1): GWRParams's fields, flat flags (--activation-threshold) --------
    gwr: Annotated[GWRParams, tyro.conf.OmitArgPrefixes] = dataclasses.field(default_factory=GWRParams)
    """The GWR-R parameters (mapreplay.memory.map.params.GWRParams); flat in flags and config.json."""

    # --- FIFO, reservoir and coverage ---------------------------------------------------------
    capacity: int = DEFAULT_CAPACITY
    """Capacity in transitions of the fifo, reservoir and coverage memories (not gwr)."""
    capacity_bytes: int | str | None = None
    """A byte budget instead: the largest capacity that fits (3.5MB, 512KiB; kB, MB, GB: powers of 1000)."""
    storage_dtype: Literal["float32", "float16"] = "float32"
    """States, next states and actions of fifo, reservoir and coverage rows: float32, or float16 (half)."""
    coverage_sampling: Literal["row", "node"] = "row"
    """coverage: sample rows uniformly (row), or a node uniformly and then one of its rows (node)."""
    coverage_max_nodes: int | None = None
    """coverage: the map's node limit (default capacity // 16)."""

    # --- output -----------------------------------------------------------------------------
    runs_dir: str = "runs"
    """Folder that holds the run folders."""
    run_name: str | None = None
    """Run folder name (default {env}__{memory}__{seed}__{time})."""
    checkpoint_every: int = 0
    """Save a resumable checkpoint every this many steps (0 = only on Ctrl-C)."""
    torch_threads: int = 1
    """torch.set_num_threads for this run (1: two runs side by side beat one 2-thread run)."""
    progress: bool = True
    """Show a progress bar."""
    tensorboard: bool = False
    """Also write every metrics.csv column to TensorBoard event files in the run folder."""

    # ----------------------------------------------------------------------------------------

    def __post_init__(self) -> None:
        if isinstance(self.gwr, dict):  # from_dict's nested form, or a caller's
            self.gwr = GWRParams.from_dict(self.gwr)
        if isinstance(self.gwr, GWRParams) and self.gwr.sampling is None:  # recorded as what the run uses
            sampling: Any = default_sampling(self.gwr.variant)
            self.gwr = dataclasses.replace(self.gwr, sampling=sampling)

    def gwr_kwargs(self) -> dict[str, Any]:
        """The GWRReplay keyword arguments of this config (without seed)."""
        return self.gwr.to_dict()

    def to_dict(self) -> dict[str, Any]:
        """Every setting, flat (the GWR-R ones where ``gwr`` stands): ``config.json``'s form."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            if f.name == "gwr":
                out |= self.gwr_kwargs()
            else:
                out[f.name] = getattr(self, f.name)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """A config from :meth:`to_dict` output (flat), or with the GWR-R settings nested under
        ``"gwr"``; unknown keys are an error (a typo is not a setting)."""
        names = {f.name for f in dataclasses.fields(cls)} | set(GWR_KEYS)
        nested = data["gwr"] if isinstance(data.get("gwr"), dict) else {}
        unknown = sorted(set(data) - names) + sorted(f"gwr.{k}" for k in set(nested) - set(GWR_KEYS))
        if unknown:
            raise ValueError(f"unknown TrainConfig settings: {', '.join(unknown)}")
        return cls(**data)

    def validate(self, check_env: bool = True) -> TrainConfig:
        """Raise ``ValueError`` with a one-line message for the first bad setting; with
        ``check_env`` also make the environment once to check its spaces. Returns ``self``.
        numpy integers and floats are taken as Python's (so that config.json records them)."""
        _plain_numbers(self)
        _positive_int("max_timesteps", self.max_timesteps)
        _nonneg_int("start_timesteps", self.start_timesteps)
        _positive_int("eval_freq", self.eval_freq)
        _nonneg_int("eval_episodes", self.eval_episodes)
        _positive_int("batch_size", self.batch_size)
        _nonneg_int("checkpoint_every", self.checkpoint_every)
        _positive_int("torch_threads", self.torch_threads)
        _positive_int("capacity", self.capacity)
        if self.capacity >= 2**62:  # bounded where it is read, whichever memory (row numbers: int64)
            raise ValueError(f"capacity must be below 2**62; got {self.capacity!r}")
        _check_row_memory(self)
        _check_switch_at(self.env, self.switch_at)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer; got {self.seed!r}")
        if self.memory not in MEMORIES:
            raise ValueError(f"memory must be one of {', '.join(MEMORIES)}; got {self.memory!r}")
        if self.agent not in AGENTS:
            raise ValueError(f"agent must be one of {', '.join(AGENTS)}; got {self.agent!r}")
        if self.agent.startswith("sb3-"):
            import importlib.util

            if importlib.util.find_spec("stable_baselines3") is None:
                raise ValueError(f"agent {self.agent} needs Stable-Baselines3: pip install 'mapreplay[sb3]'")
        if self.tensorboard:
            from mapreplay.training.tensorboard_log import require_tensorboard

            require_tensorboard()
        _in_range("discount", self.discount, 0.0, 1.0)
        _in_range("tau", self.tau, 0.0, 1.0, low_open=True)
        _in_range("expl_noise", self.expl_noise, 0.0, math.inf)
        for name in ("actor_lr", "critic_lr"):
            _in_range(name, getattr(self, name), 0.0, math.inf, low_open=True)
        _in_range("critic_weight_decay", self.critic_weight_decay, 0.0, math.inf)
        if not isinstance(self.gwr, GWRParams):
            raise ValueError(f"gwr must be GWRParams; got {type(self.gwr).__name__}")
        _check_gwr(self)  # GWRReplay judges its own keywords: one source of truth
        run_name = self.run_name
        if run_name is not None and (not run_name or "/" in run_name or run_name in (".", "..")):
            raise ValueError(f"run_name must be a plain folder name; got {self.run_name!r}")
        if check_env:
            dims = env_spaces(self.env)
            if self.memory in ROW_MEMORIES:  # a budget too small for one row of this task's shapes
                make_memory(self, *dims)
        return self


def _flat_gwr_keywords(init: Any) -> Any:
    """``TrainConfig.__init__`` that also takes the GWR-R settings as keywords of their own
    (``TrainConfig(activation_threshold=0.9)``, ``dataclasses.replace(cfg, variant=...)``), laid
    over ``gwr`` (a :class:`GWRParams` or its dict)."""

    @functools.wraps(init)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:
        flat = {k: kwargs.pop(k) for k in GWR_KEYS if k in kwargs}
        if flat:
            gwr = kwargs.get("gwr", GWRParams())
            gwr = GWRParams.from_dict(gwr) if isinstance(gwr, dict) else gwr
            kwargs["gwr"] = dataclasses.replace(gwr, **flat)
        init(self, *args, **kwargs)

    return __init__


def _gwr_attribute(key: str) -> property:
    def get(self: TrainConfig) -> Any:
        return getattr(self.gwr, key)

    return property(get, doc=f"``gwr.{key}`` (read-only: GWRParams is frozen)")


setattr(TrainConfig, "__init__", _flat_gwr_keywords(TrainConfig.__init__))  # noqa: B010
for _key in GWR_KEYS:  # cfg.activation_threshold is cfg.gwr.activation_threshold
    setattr(TrainConfig, _key, _gwr_attribute(_key))


def flat_defaults() -> dict[str, Any]:
    """Every setting with its default, flat, before :class:`TrainConfig` resolves anything
    (``sampling`` is None: the variant's): what a sweep file's keys may be."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(TrainConfig):
        if f.name == "gwr":
            out |= GWRParams().to_dict()
        else:
            out[f.name] = f.default if f.default is not dataclasses.MISSING else None
    return out


def default_sampling(variant: Any) -> str | None:
    """The sampling of ``variant`` when ``sampling`` is not set: uniform-node for the paper,
    edge-count for the authors' code (None for an unknown variant: ``validate`` says so)."""
    from mapreplay.memory.map.variant import SAMPLING

    return SAMPLING.get(variant) if isinstance(variant, str) else None


def _plain_numbers(cfg: TrainConfig) -> None:
    """numpy integers and floats among the settings as Python's (``switch_at=np.int64(5)``)."""
    import numpy as np

    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if isinstance(value, np.integer) and not isinstance(value, np.bool_):
            setattr(cfg, f.name, int(value))
        elif isinstance(value, np.floating):
            setattr(cfg, f.name, float(value))


def _positive_int(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer; got {value!r}")


def _nonneg_int(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"{name} must be a non-negative integer; got {value!r}")


def _in_range(name: str, value: Any, low: float, high: float, low_open: bool = False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (value > low if low_open else value >= low) and value <= high
    if not ok:
        lo = "(" if low_open else "["
        hi = "inf)" if high == math.inf else f"{high:g}]"
        raise ValueError(f"{name} must be in {lo}{low:g}, {hi}; got {value!r}")


def _check_row_memory(cfg: TrainConfig) -> None:
    """The row memories' settings: a budget for a row memory only, not beside a capacity; the
    budget's units; the storage dtype and the coverage settings (judged by the memory itself)."""
    from mapreplay.memory.budget import parse_bytes
    from mapreplay.memory.checks import check_storage_dtype

    if cfg.capacity_bytes is not None:
        parse_bytes(cfg.capacity_bytes)
        if cfg.memory not in ROW_MEMORIES:
            raise ValueError(f"capacity_bytes sizes the {', '.join(ROW_MEMORIES)} memories; memory "
                             f"{cfg.memory!r} grows with its thresholds (for a map of a given size, set "
                             "activation_threshold)")  # fmt: skip
        if cfg.capacity != DEFAULT_CAPACITY:
            raise ValueError(f"give capacity or capacity_bytes, not both; got capacity={cfg.capacity!r} and "
                             f"capacity_bytes={cfg.capacity_bytes!r}")  # fmt: skip
    check_storage_dtype(cfg.storage_dtype)
    if cfg.coverage_sampling not in ("row", "node"):
        raise ValueError(f"coverage_sampling must be row or node; got {cfg.coverage_sampling!r}")
    if cfg.coverage_max_nodes is not None:
        _positive_int("coverage_max_nodes", cfg.coverage_max_nodes)
    if cfg.memory in ROW_MEMORIES:
        make_memory(cfg, 1, 1)  # the memory judges the rest (a budget too small for one row, say)


def memory_capacity(cfg: TrainConfig) -> tuple[int | None, int | str | None]:
    """``(capacity, capacity_bytes)`` as the row memories take them: one of the two."""
    if cfg.capacity_bytes is not None:
        return None, cfg.capacity_bytes
    return cfg.capacity, None


def _check_switch_at(env: str, switch_at: Any) -> None:
    if switch_at is None:
        return
    _nonneg_int("switch_at", switch_at)
    from mapreplay.envs import SWITCHING_ENVS

    if env not in SWITCHING_ENVS:
        raise ValueError(
            f"switch_at is for the task-switching environments ({', '.join(SWITCHING_ENVS)}); "
            f"{env!r} is not one"
        )


def _check_gwr(cfg: TrainConfig) -> None:
    """Let GWRReplay judge its own keywords (a 1-d map costs nothing to build); checked for
    ``--memory fifo`` too, so a typo in a sweep is caught whichever memory it runs."""
    from mapreplay.memory import GWRReplay

    try:
        GWRReplay(1, 1, seed=0, **cfg.gwr_kwargs())
    except ValueError as exc:
        raise ValueError(str(exc).splitlines()[0] if str(exc) else "invalid GWR-R setting") from exc


def env_spaces(env_id: str) -> tuple[int, int]:
    """``(state_dim, action_dim)`` of ``env_id``; ``ValueError`` unless it is a registered
    Gymnasium environment with flat Box observations and a bounded Box action space."""
    import gymnasium as gym

    try:
        gym.spec(env_id)
    except gym.error.Error as exc:
        raise ValueError(f"unknown environment {env_id!r} ({exc})") from exc
    try:
        env = gym.make(env_id)
    except Exception as exc:  # a registered id whose dependencies are missing, etc.
        msg = f"cannot make environment {env_id!r}: {type(exc).__name__}: {exc}"
        raise ValueError(msg) from exc
    try:
        return check_spaces(env_id, env.observation_space, env.action_space)
    finally:
        env.close()


def check_spaces(env_id: str, obs_space: Any, act_space: Any) -> tuple[int, int]:
    import numpy as np
    from gymnasium.spaces import Box

    for what, space in (("observation", obs_space), ("action", act_space)):
        if not isinstance(space, Box) or len(space.shape) != 1:
            raise ValueError(f"{env_id}: the {what} space must be a 1-d Box (continuous vector); got {space}")
    if not (np.isfinite(act_space.low).all() and np.isfinite(act_space.high).all()):
        raise ValueError(f"{env_id}: the action space must be bounded; got {act_space}")
    return int(obs_space.shape[0]), int(act_space.shape[0])


def make_memory(cfg: TrainConfig, state_dim: int, action_dim: int) -> ReplayMemory:
    """The replay memory ``cfg`` asks for, seeded from ``cfg.seed``."""
    if cfg.memory == "gwr":
        from mapreplay.memory import GWRReplay

        return GWRReplay(state_dim, action_dim, seed=cfg.seed, **cfg.gwr_kwargs())
    capacity, budget = memory_capacity(cfg)
    rows: dict[str, Any] = {
        "capacity": capacity,
        "capacity_bytes": budget,
        "storage_dtype": cfg.storage_dtype,
    }
    if cfg.memory == "fifo":
        from mapreplay.memory import FIFOReplay

        return FIFOReplay(state_dim, action_dim, seed=cfg.seed, **rows)
    if cfg.memory == "reservoir":
        from mapreplay.memory import ReservoirReplay

        return ReservoirReplay(state_dim, action_dim, seed=cfg.seed, **rows)
    if cfg.memory == "coverage":
        from mapreplay.memory import CoverageReplay

        return CoverageReplay(state_dim, action_dim, seed=cfg.seed, sampling=cfg.coverage_sampling,
                              max_nodes=cfg.coverage_max_nodes, **rows)  # fmt: skip
    raise ValueError(f"memory must be one of {', '.join(MEMORIES)}; got {cfg.memory!r}")
