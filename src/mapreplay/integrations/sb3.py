"""Stable-Baselines3 plug-in: the project's memories as SB3 replay buffers.

SB3's DDPG, TD3 and SAC take them through ``replay_buffer_class``::

    from stable_baselines3 import TD3
    from mapreplay.integrations.sb3 import GWRReplayBuffer

    model = TD3("MlpPolicy", "HalfCheetah-v5", replay_buffer_class=GWRReplayBuffer,
                replay_buffer_kwargs=dict(activation_threshold=0.55))
    model.learn(100_000)

:class:`GWRReplayBuffer` (the map, GWR-R), :class:`ReservoirReplayBuffer` and
:class:`CoverageReplayBuffer` (rows) are thin adaptors on one base
(:mod:`~mapreplay.integrations.sb3_buffers`): every transition goes to one project memory
(``.memory``), the same implementation the project's own DDPG uses, and every batch comes from
it; CleanRL's scripts build them by hand in place of SB3's ``ReplayBuffer``. What SB3 maps to
what is in ``docs/sb3.md``. :func:`make_sb3_model` builds an SB3 agent with one of them from the
project's settings, for SB3's own loop (``model.learn``); ``mapreplay train --agent sb3-*`` runs
SB3's learners in the project's loop instead, through
:class:`~mapreplay.integrations.sb3_agent.SB3Agent`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from mapreplay.integrations.errors import UnknownKeywordError, missing_extra, unknown_keyword_message

try:
    from stable_baselines3.common.buffers import ReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
    from stable_baselines3.common.preprocessing import get_action_dim
except ImportError as exc:  # the sb3 extra is optional
    raise missing_extra("mapreplay.integrations.sb3", "Stable-Baselines3", "sb3", exc) from exc

from mapreplay.integrations.sb3_agent import SB3Agent
from mapreplay.integrations.sb3_algos import ALGOS, algo_class
from mapreplay.integrations.sb3_buffers import (
    COVERAGE_KEYWORDS,
    GWR_KEYWORDS,
    RESERVOIR_KEYWORDS,
    ROW_ARRAYS,
    CoverageReplayBuffer,
    GWRReplayBuffer,
    MemoryReplayBuffer,
    ReservoirReplayBuffer,
    check_spaces,
)

__all__ = [
    "ALGOS",
    "BUFFERS",
    "COVERAGE_KEYWORDS",
    "GWR_KEYWORDS",
    "RESERVOIR_KEYWORDS",
    "CoverageReplayBuffer",
    "GWRReplayBuffer",
    "MemoryReplayBuffer",
    "ReservoirReplayBuffer",
    "SB3Agent",
    "StepCallback",
    "UnknownKeywordError",
    "algo_class",
    "load_replay_buffer",
    "load_sb3",
    "make_sb3_model",
    "memory_stats",
    "save_sb3",
    "sb3_memory",
    "unknown_keyword_message",
]

# the buffer of each project memory (fifo: SB3's own ReplayBuffer)
BUFFERS: dict[str, type[ReplayBuffer]] = {
    "gwr": GWRReplayBuffer,
    "fifo": ReplayBuffer,
    "reservoir": ReservoirReplayBuffer,
    "coverage": CoverageReplayBuffer,
}


# ==============================================================================================
# for SB3's own loop from the project's settings


def make_sb3_model(
    algo: str,
    env: Any,
    memory_kwargs: Mapping[str, Any] | None,
    *,
    memory: str = "gwr",
    seed: int = 0,
    batch_size: int | None = None,
    discount: float | None = None,
    tau: float | None = None,
    learning_starts: int | None = None,
    learning_rate: float | None = None,
    expl_noise: float = 0.1,
    buffer_size: int = 1_000_000,
    device: str = "cpu",
    verbose: int = 0,
    **algo_kwargs: Any,
) -> OffPolicyAlgorithm:
    """An SB3 ``DDPG``, ``TD3`` or ``SAC`` (``algo``, with or without an ``sb3-`` prefix) with
    ``"MlpPolicy"`` on ``env`` (a Gymnasium id, env or VecEnv).

    ``memory`` names the replay buffer (:data:`BUFFERS`), ``memory_kwargs`` its keywords, and
    ``seed`` seeds it (and SB3: torch, numpy, the env):

    - ``"gwr"`` (the default): the GWR-R keywords (``TrainConfig.gwr_kwargs()``) for a
      :class:`GWRReplayBuffer`; ``memory_kwargs=None`` keeps SB3's own ``ReplayBuffer`` of
      ``buffer_size`` rows (the FIFO baseline), as ``"fifo"`` does;
    - ``"fifo"``: SB3's own ``ReplayBuffer`` of ``buffer_size`` rows (it takes no keywords);
    - ``"reservoir"`` / ``"coverage"``: a :class:`ReservoirReplayBuffer` /
      :class:`CoverageReplayBuffer` of ``buffer_size`` rows (or ``capacity_bytes``), with
      ``memory_kwargs`` (``None``: the memory's defaults).

    :func:`sb3_memory` gives ``memory``, ``memory_kwargs`` and ``buffer_size`` from a
    ``TrainConfig``.
    ``discount`` is SB3's ``gamma``; ``learning_starts`` is the number of uniform random-action
    steps before the first update (Algorithm 1's start steps). ``None`` keeps SB3's default.
    ``expl_noise``: std of Gaussian action noise in SB3's scaled action space [-1, 1] (so a
    fraction of the half-width, as the project's DDPG), for DDPG and TD3; SAC explores by its
    own entropy term and ignores it. Other keywords go to the SB3 constructor unchanged.
    """
    from stable_baselines3.common.noise import NormalActionNoise

    name, cls = algo_class(algo)
    if not (isinstance(expl_noise, (int, float)) and np.isfinite(expl_noise) and expl_noise >= 0):
        raise ValueError(f"expl_noise must be a finite number >= 0; got {expl_noise!r}")
    kwargs: dict[str, Any] = dict(algo_kwargs)
    for key, value in (
        ("batch_size", batch_size),
        ("gamma", discount),
        ("tau", tau),
        ("learning_starts", learning_starts),
        ("learning_rate", learning_rate),
    ):
        if value is not None:
            kwargs[key] = value
    if memory not in BUFFERS:
        raise ValueError(f"memory must be one of {', '.join(BUFFERS)}; got {memory!r}")
    if memory == "fifo" and memory_kwargs:
        raise ValueError(
            f"memory 'fifo' is SB3's own ReplayBuffer, which takes no memory keywords; got "
            f"{', '.join(sorted(memory_kwargs))}"
        )
    if memory != "fifo" and (memory_kwargs is not None or memory != "gwr"):
        kwargs["replay_buffer_class"] = BUFFERS[memory]
        kwargs["replay_buffer_kwargs"] = {"seed": seed, **(memory_kwargs or {})}
    model = cls(
        "MlpPolicy", env, buffer_size=buffer_size, seed=seed, device=device, verbose=verbose, **kwargs
    )
    if name != "sac" and expl_noise > 0:
        act_dim = get_action_dim(model.action_space)  # vectorised per env by SB3 in learn()
        model.action_noise = NormalActionNoise(np.zeros(act_dim), np.full(act_dim, float(expl_noise)))
    return model


def memory_stats(model: OffPolicyAlgorithm) -> tuple[int, int]:
    """``(memory_size, memory_bytes)`` of ``model``'s replay buffer, for ``metrics.csv``: nodes
    (rows for the row memories) and ``nbytes`` for the project's buffers; stored transitions and
    the allocated arrays' bytes for SB3's ``ReplayBuffer`` (the FIFO baseline)."""
    buf = model.replay_buffer
    if buf is None:
        return 0, 0
    if isinstance(buf, MemoryReplayBuffer):
        return len(buf.memory), buf.nbytes
    nbytes = sum(getattr(buf, k).nbytes for k in ROW_ARRAYS if hasattr(buf, k))
    return buf.size() * buf.n_envs, nbytes


AGENT_FILE = "sb3_agent.zip"
BUFFER_FILE = "sb3_replay_buffer.pkl"


def save_sb3(model: OffPolicyAlgorithm, folder: str | os.PathLike[str]) -> None:
    """Write ``model`` (networks, optimisers, step count: ``model.save``) and its replay buffer
    (``save_replay_buffer``: the whole map and its random state) into ``folder``, as
    ``sb3_agent.zip`` and ``sb3_replay_buffer.pkl``."""
    os.makedirs(folder, exist_ok=True)
    model.save(os.path.join(folder, AGENT_FILE))
    model.save_replay_buffer(os.path.join(folder, BUFFER_FILE))


def load_replay_buffer(model: OffPolicyAlgorithm, path: str | os.PathLike[str]) -> None:
    """``model.load_replay_buffer(path)``, checked before the buffer is replaced: the file must
    hold a buffer of the model's kind (a :class:`GWRReplayBuffer` for a model with one, and so
    for the other buffers of this plug-in, SB3's own otherwise; SB3 would let a plain
    ``ReplayBuffer`` replace the map), and of its
    observation and action shapes and number of environments (SB3 fails only at the next
    ``learn``). ``ValueError`` otherwise, and ``model.replay_buffer`` is left as it was.

    SB3's buffer files are pickles: loading one runs code from it, so load only files you
    trust. A map alone is saved without pickle by ``model.replay_buffer.memory.save(path)`` and
    read back by ``model.replay_buffer.load_memory(path)`` (and so for the row memories)."""
    from stable_baselines3.common.save_util import load_from_pkl
    from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

    name = os.fspath(path)
    try:
        loaded = load_from_pkl(name, model.verbose)
    except OSError:
        raise
    except Exception as exc:  # noqa: BLE001 - unpickling a file that is not one raises anything
        why = " ".join(f"{type(exc).__name__}: {exc}".split())[:160]
        raise ValueError(
            f"{name!r} is not an SB3 replay-buffer pickle ({why}); a GWRReplay .npz "
            "(memory.save) loads with model.replay_buffer.load_memory(path)"
        ) from exc
    current = model.replay_buffer
    if not isinstance(loaded, ReplayBuffer):
        raise ValueError(
            f"{name!r} holds a {type(loaded).__name__}, not an SB3 replay buffer (nothing was loaded)"
        )
    if _kind(current) is not _kind(loaded):
        have = type(current).__name__ if current is not None else "none"
        raise ValueError(
            f"{name!r} holds a {type(loaded).__name__}, but this model's buffer is a {have}: "
            "loading it would replace the one with the other (nothing was loaded)"
        )
    got = (loaded.observation_space.shape, loaded.action_space.shape, loaded.n_envs)
    want = (model.observation_space.shape, model.action_space.shape, model.n_envs)
    if got != want:
        raise ValueError(
            f"{name!r} holds a buffer of observations {got[0]}, actions {got[1]} and "
            f"{got[2]} environment(s); this model has observations {want[0]}, actions {want[1]} "
            f"and {want[2]} (nothing was loaded)"
        )
    if isinstance(loaded, MemoryReplayBuffer):  # the memory inside must fit too: learn used it
        dims = check_spaces(type(loaded).__name__, model.observation_space, model.action_space)
        inner = (loaded.memory.state_dim, loaded.memory.action_dim)
        if inner != dims:
            raise ValueError(
                f"{name!r} holds a {type(loaded).__name__} whose {loaded.WHAT} is of {inner[0]}-d states and "
                f"{inner[1]}-d actions; this model's are {dims[0]}-d and {dims[1]}-d (nothing was loaded)"
            )
    if isinstance(loaded, HerReplayBuffer):  # the rest of SB3's load_replay_buffer
        if model.env is None:
            raise ValueError("a HerReplayBuffer needs the model's environment: load the model with env=")
        loaded.set_env(model.env)
        loaded.truncate_last_trajectory()
    model.replay_buffer = loaded
    model.replay_buffer.device = model.device  # as SB3's load_replay_buffer does (GH#1561)


def _kind(buf: Any) -> type | None:
    """A buffer's kind for :func:`load_replay_buffer`: this plug-in's class, or SB3's own buffer."""
    if buf is None:
        return None
    return type(buf) if isinstance(buf, MemoryReplayBuffer) else ReplayBuffer


def load_sb3(algo: str, folder: str | os.PathLike[str], env: Any, device: str = "cpu") -> OffPolicyAlgorithm:
    """The model :func:`save_sb3` wrote into ``folder``, on ``env``, with its replay buffer.
    Continue with ``model.learn(n, reset_num_timesteps=False)``. SB3 resets ``env`` then (it
    keeps no observation of a loaded model), so every environment's episode in progress ends:
    its chain in the map is ended here too. The buffer is read by :func:`load_replay_buffer`
    (checked; a pickle, so only from a folder you trust)."""
    _, cls = algo_class(algo)
    model = cls.load(os.path.join(folder, AGENT_FILE), env=env, device=device)
    load_replay_buffer(model, os.path.join(folder, BUFFER_FILE))
    buf = model.replay_buffer
    if isinstance(buf, GWRReplayBuffer):
        for i in range(buf.n_envs):
            buf.memory.end_chain(i)
    return model


class StepCallback(BaseCallback):
    """Calls ``fn(num_timesteps)`` each time ``model.learn`` passes a multiple of ``every``
    environment steps (with ``n_envs`` > 1 a step adds ``n_envs``; a multiple is called
    once, late by at most ``n_envs - 1``). ``fn`` returning ``False`` stops training."""

    def __init__(self, every: int, fn: Callable[[int], bool | None]):
        super().__init__()
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"every must be a positive integer; got {every!r}")
        self.every, self.fn = every, fn
        self._done_upto = 0  # multiples of every already called

    def _on_training_start(self) -> None:
        self._done_upto = self.num_timesteps // self.every

    def _on_step(self) -> bool:
        k = self.num_timesteps // self.every
        if k > self._done_upto:
            self._done_upto = k
            return self.fn(self.num_timesteps) is not False
        return True


def sb3_memory(cfg: Any) -> dict[str, Any]:
    """``memory``, ``memory_kwargs`` and ``buffer_size`` for :func:`make_sb3_model` from a
    ``TrainConfig`` (``--memory gwr | fifo | reservoir | coverage`` and its settings), as the
    project's loop builds its memory (``config.make_memory``)::

        model = make_sb3_model("sb3-td3", cfg.env, seed=cfg.seed, **sb3_memory(cfg))
    """
    if cfg.memory == "gwr":
        return {"memory": "gwr", "memory_kwargs": cfg.gwr_kwargs(), "buffer_size": 1_000_000}
    # one of the two, as training.config.memory_capacity gives them (not imported: a layer above)
    budget = cfg.capacity_bytes
    capacity = None if budget is not None else cfg.capacity
    if cfg.memory == "fifo":
        if budget is not None or cfg.storage_dtype != "float32":
            raise ValueError(
                "memory 'fifo' is SB3's own ReplayBuffer: it takes no capacity_bytes or storage_dtype "
                "(use --memory reservoir, or the project's loop: mapreplay train --agent sb3-*)"
            )
        return {"memory": "fifo", "memory_kwargs": None, "buffer_size": capacity}
    kwargs: dict[str, Any] = {"storage_dtype": cfg.storage_dtype}
    if budget is not None:
        kwargs["capacity_bytes"] = budget
    if cfg.memory == "coverage":
        kwargs.update(sampling=cfg.coverage_sampling, max_nodes=cfg.coverage_max_nodes)
    return {"memory": cfg.memory, "memory_kwargs": kwargs, "buffer_size": capacity or 1_000_000}
