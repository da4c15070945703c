"""Stable-Baselines3 plug-in: the map-based replay memory (GWR-R) as an SB3 replay buffer.

SB3's DDPG, TD3 and SAC take it through ``replay_buffer_class``::

    from stable_baselines3 import TD3
    from mapreplay.integrations.sb3 import GWRReplayBuffer

    model = TD3("MlpPolicy", "HalfCheetah-v5", replay_buffer_class=GWRReplayBuffer,
                replay_buffer_kwargs=dict(activation_threshold=0.55))
    model.learn(100_000)

:class:`GWRReplayBuffer` is a thin adaptor: every transition goes to one
:class:`mapreplay.GWRReplay` (``.memory``), the same implementation the project's own DDPG
uses, and every batch comes from it. What SB3 maps to what is in ``docs/sb3.md``.
:func:`make_sb3_model` builds an SB3 agent with this buffer from the project's settings, for
SB3's own loop (``model.learn``); ``mapreplay train --agent sb3-*`` runs SB3's learners in the
project's loop instead, through :class:`~mapreplay.integrations.sb3_agent.SB3Agent`.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

try:
    import torch as th
    from gymnasium import spaces
    from stable_baselines3.common.buffers import ReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
    from stable_baselines3.common.preprocessing import get_action_dim, is_image_space
    from stable_baselines3.common.type_aliases import ReplayBufferSamples
    from stable_baselines3.common.vec_env import VecNormalize
except ImportError as exc:  # the sb3 extra is optional
    raise ImportError(
        "mapreplay.integrations.sb3 needs Stable-Baselines3, an optional extra: "
        f"pip install mapreplay[sb3]  (import failed: {exc})"
    ) from exc

from mapreplay.memory.gwr import GWRReplay
from mapreplay.memory.map.params import GWR_KEYS

__all__ = [
    "ALGOS",
    "GWR_KEYWORDS",
    "GWRReplayBuffer",
    "SB3Agent",
    "StepCallback",  # noqa: F822
    "UnknownKeywordError",
    "algo_class",
    "load_replay_buffer",
    "load_sb3",
    "make_sb3_model",
    "memory_stats",
    "save_sb3",
]

# the GWRReplay keywords the buffer accepts: GWRParams's (mapreplay.memory.map.params), and the seed
GWR_KEYWORDS: tuple[str, ...] = (*GWR_KEYS, "seed")

# ReplayBuffer's row arrays: the map has none
ROW_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


class UnknownKeywordError(TypeError, ValueError):
    """A keyword ``GWRReplayBuffer`` does not take: a ``TypeError``, as Python's and SB3's own
    buffers raise for one (SB3's tests expect it), and a ``ValueError``, as this buffer raised."""


def unknown_keyword_message(cls: str, unknown: list[str], valid: tuple[str, ...]) -> str:
    """Python's own wording for an unknown keyword (SB3's tests match it), then what is taken."""
    more = f" (and {', '.join(map(repr, unknown[1:]))})" if len(unknown) > 1 else ""
    return (
        f"{cls}.__init__() got an unexpected keyword argument {unknown[0]!r}{more}; "
        f"the keywords it takes besides SB3's are {', '.join(valid)}"
    )


def _no_rows(name: str) -> property:
    def get(self: Any) -> Any:
        raise AttributeError(
            f"GWRReplayBuffer has no .{name}: the map keeps no rows of transitions; they are in "
            f".memory (a GWRReplay: its nodes, temporal edges and sample())"
        )

    return property(get, doc="Not kept: reading it raises AttributeError (see ``memory``).")


class GWRReplayBuffer(ReplayBuffer):
    """A :class:`mapreplay.GWRReplay` behind SB3's ``ReplayBuffer`` interface.

    Takes what SB3 passes (``buffer_size, observation_space, action_space, device, n_envs,
    optimize_memory_usage, handle_timeout_termination``) and the ``GWRReplay`` keywords
    (``activation_threshold=0.95, ...``, ``seed=0``), given as SB3's ``replay_buffer_kwargs``.
    None of ``ReplayBuffer``'s arrays are allocated; the map grows with what it is shown, so
    ``buffer_size`` is accepted and not used.

    - Environment ``i`` of a vectorised environment is the map's temporal chain ``i``: one
      shared map, one chain per environment.
    - ``done`` given to the map is *terminated*: with ``handle_timeout_termination`` (SB3's
      default) a time-limit truncation (``infos[i]["TimeLimit.truncated"]``) is stored with
      done 0, as SB3 itself does. Every episode end (terminated or truncated) ends the chain,
      so the reset observation is never linked to the last one (no fake transition; with
      ``variant="authors-code"`` a truncated one is, as the authors' code does).
    - ``next_obs`` must be the true next observation, the same contract as ``ReplayBuffer``:
      SB3's ``_store_transition`` has already put ``infos[i]["terminal_observation"]``
      (un-normalised under ``VecNormalize``) in place of the reset observation.
    - ``size()`` is the number of transitions linked into the map (0: nothing to sample yet);
      ``len(buffer.memory)`` is the number of nodes, the paper's memory size. ``pos`` counts
      ``add`` calls (vectorised steps); ``full`` stays ``False``.
    - ``observations``, ``actions``, ``rewards``, ``dones``, ``timeouts`` (and
      ``next_observations``) raise ``AttributeError``: there are no rows, only the map.
    - A keyword it does not take raises :class:`UnknownKeywordError` (a ``TypeError``).
    """

    observations, next_observations, actions, rewards, dones, timeouts = map(_no_rows, ROW_ARRAYS)

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        **gwr_kwargs: Any,
    ):
        state_dim, action_dim = _check_spaces(observation_space, action_space)
        if optimize_memory_usage:
            raise ValueError(
                "GWRReplayBuffer does not support optimize_memory_usage=True: the map stores "
                "states as nodes, not consecutive rows; leave it False"
            )
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ValueError(f"n_envs must be a positive integer; got {n_envs!r}")
        unknown = sorted(set(gwr_kwargs) - set(GWR_KEYWORDS))
        if unknown:
            raise UnknownKeywordError(unknown_keyword_message("GWRReplayBuffer", unknown, GWR_KEYWORDS))
        # BaseBuffer only: ReplayBuffer.__init__ would allocate buffer_size rows per field
        super(ReplayBuffer, self).__init__(
            buffer_size, observation_space, action_space, device, n_envs=int(n_envs)
        )
        self.optimize_memory_usage = False
        self.handle_timeout_termination = bool(handle_timeout_termination)
        self._gwr_kwargs = dict(gwr_kwargs)
        self.memory = GWRReplay(state_dim, action_dim, **self._gwr_kwargs)
        # cumulative seconds in add / sample (the loop's mem_add_s and mem_sample_s columns)
        self.timings = {"mem_add_s": 0.0, "mem_sample_s": 0.0}

    # ------------------------------------------------------------------------------------------
    # what the SB3 algorithms call

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """One vectorised step: row ``i`` of each argument is environment ``i``'s transition."""
        t0 = time.perf_counter()
        n, d, a_dim = self.n_envs, self.memory.state_dim, self.memory.action_dim
        obs_ = _rows("obs", obs, (n, d))
        next_ = _rows("next_obs", next_obs, (n, d))
        act = _rows("action", action, (n, a_dim))
        rew = _rows("reward", reward, (n,))
        dones = _rows("done", done, (n,))
        if len(infos) != n:
            raise ValueError(f"infos must hold one dict per environment ({n}); got {len(infos)}")
        for i in range(n):
            ended = bool(dones[i])
            # SB3 issue #284: a time-limit truncation is not a terminal state, so its done is 0
            timeout = self.handle_timeout_termination and bool(infos[i].get("TimeLimit.truncated"))
            terminated = 1.0 if ended and not timeout else 0.0
            self.memory.add(obs_[i], act[i], next_[i], float(rew[i]), terminated, chain=i)
            if ended:  # Algorithm 1 l. 17: the reset state starts a new chain, unlinked
                self.memory.end_chain(i)
        self.pos += 1
        self.timings["mem_add_s"] += time.perf_counter() - t0

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """``batch_size`` transitions drawn from the map (``GWRReplay.sample``), as SB3's
        ``ReplayBufferSamples`` on ``self.device``: observations and next observations
        ``(B, obs_dim)``, actions ``(B, act_dim)``, dones and rewards ``(B, 1)``, all float32;
        normalised by ``env`` when it is a ``VecNormalize``, as SB3's buffer does."""
        t0 = time.perf_counter()
        b = self.memory.sample(batch_size)
        data = (
            self._normalize_obs(b.states, env),
            b.actions,
            self._normalize_obs(b.next_states, env),
            b.dones,  # d_{s'} of the node: already 0 for time-limit truncations
            self._normalize_reward(b.rewards, env),
        )
        out = ReplayBufferSamples(*(self.to_torch(np.asarray(x, np.float32)) for x in data))
        self.timings["mem_sample_s"] += time.perf_counter() - t0
        return out

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> ReplayBufferSamples:
        raise NotImplementedError("GWRReplayBuffer has no row indices: use sample(batch_size)")

    def size(self) -> int:
        """Transitions linked into the map so far (``memory.num_transitions``)."""
        return self.memory.num_transitions

    def reset(self) -> None:
        """Forget everything: a fresh map with the same keywords (and seed)."""
        super().reset()
        self.memory = GWRReplay(self.memory.state_dim, self.memory.action_dim, **self._gwr_kwargs)
        self.timings = dict.fromkeys(self.timings, 0.0)

    @property
    def nbytes(self) -> int:
        """Bytes the map holds (``memory.nbytes``)."""
        return self.memory.nbytes

    def load_memory(self, path: str | os.PathLike[str]) -> None:
        """Replace the map with the one ``memory.save(path)`` wrote (a GWRReplay ``.npz``: arrays
        and a JSON header, no pickle, so loading it runs no code from the file). Its states and
        actions must have this buffer's dimensions: ``ValueError`` otherwise
        (``MemoryFileError`` for a file that is not a GWRReplay memory), and the buffer is left
        as it was. The episodes in progress when it was saved are not these environments', so
        every chain is ended: the next ``add`` of each environment starts a new one."""
        memory = GWRReplay.load(os.path.expanduser(os.fspath(path)))
        want = (self.memory.state_dim, self.memory.action_dim)
        if (memory.state_dim, memory.action_dim) != want:
            raise ValueError(
                f"{os.fspath(path)!r} holds a map of {memory.state_dim}-d states and "
                f"{memory.action_dim}-d actions; this buffer's are {want[0]}-d and {want[1]}-d "
                "(nothing was loaded)"
            )
        for i in range(self.n_envs):
            memory.end_chain(i)
        self.memory = memory

    def __repr__(self) -> str:
        return f"GWRReplayBuffer(n_envs={self.n_envs}, device={self.device}, {self.memory!r})"


def _check_spaces(observation_space: Any, action_space: Any) -> tuple[int, int]:
    """``(state_dim, action_dim)``, or a ``ValueError`` saying why the map cannot hold them."""
    if isinstance(observation_space, spaces.Dict):
        raise ValueError(
            "GWRReplayBuffer cannot hold Dict observations (a map node is one "
            "vector): flatten them, e.g. gymnasium.wrappers.FlattenObservation"
        )
    if not isinstance(observation_space, spaces.Box):
        raise ValueError(f"GWRReplayBuffer needs a Box observation space; got {observation_space}")
    if is_image_space(observation_space) or len(observation_space.shape) >= 3:
        raise ValueError(
            "GWRReplayBuffer cannot hold image observations (shape "
            f"{observation_space.shape}): the map compares states by Euclidean "
            "distance; use vector observations or learned features"
        )
    if len(observation_space.shape) != 1:
        raise ValueError(
            "GWRReplayBuffer needs 1-d observations; got shape "
            f"{observation_space.shape} (gymnasium.wrappers.FlattenObservation)"
        )
    if not isinstance(action_space, spaces.Box) or len(action_space.shape) != 1:
        raise ValueError(
            "GWRReplayBuffer needs a 1-d Box action space (continuous actions, "
            f"as DDPG, TD3 and SAC use); got {action_space}"
        )
    return int(observation_space.shape[0]), int(action_space.shape[0])


def _rows(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value)
    if arr.size != int(np.prod(shape)):
        raise ValueError(f"{name} must have shape {shape} (one row per environment); got shape {arr.shape}")
    return arr.reshape(shape)


# ==============================================================================================
# for the training loop (``mapreplay train --agent sb3-ddpg | sb3-td3 | sb3-sac``)

ALGOS = ("ddpg", "td3", "sac")


def make_sb3_model(
    algo: str,
    env: Any,
    memory_kwargs: Mapping[str, Any] | None,
    *,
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

    ``memory_kwargs``: the GWR-R keywords (``TrainConfig.gwr_kwargs()``) for a
    :class:`GWRReplayBuffer` seeded ``seed``; ``None`` keeps SB3's own ``ReplayBuffer`` of
    ``buffer_size`` rows (the FIFO baseline). ``seed`` also seeds SB3 (torch, numpy, the env).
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
    if memory_kwargs is not None:
        kwargs["replay_buffer_class"] = GWRReplayBuffer
        kwargs["replay_buffer_kwargs"] = {"seed": seed, **memory_kwargs}
    model = cls(
        "MlpPolicy", env, buffer_size=buffer_size, seed=seed, device=device, verbose=verbose, **kwargs
    )
    if name != "sac" and expl_noise > 0:
        act_dim = get_action_dim(model.action_space)  # vectorised per env by SB3 in learn()
        model.action_noise = NormalActionNoise(np.zeros(act_dim), np.full(act_dim, float(expl_noise)))
    return model


def algo_class(algo: str) -> tuple[str, type[OffPolicyAlgorithm]]:
    """``(name, class)`` of an SB3 algorithm: ``"td3"`` or ``"sb3-td3"`` is ``("td3", TD3)``."""
    from stable_baselines3 import DDPG, SAC, TD3

    classes: dict[str, type[OffPolicyAlgorithm]] = {"ddpg": DDPG, "td3": TD3, "sac": SAC}
    name = algo.lower().removeprefix("sb3-") if isinstance(algo, str) else ""
    if name not in classes:
        raise ValueError(f"algo must be one of {', '.join(ALGOS)} (or sb3-...); got {algo!r}")
    return name, classes[name]


def memory_stats(model: OffPolicyAlgorithm) -> tuple[int, int]:
    """``(memory_size, memory_bytes)`` of ``model``'s replay buffer, for ``metrics.csv``: nodes
    and ``nbytes`` for a :class:`GWRReplayBuffer`; stored transitions and the allocated
    arrays' bytes for SB3's ``ReplayBuffer`` (the FIFO baseline)."""
    buf = model.replay_buffer
    if buf is None:
        return 0, 0
    if isinstance(buf, GWRReplayBuffer):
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
    hold a buffer of the model's kind (a :class:`GWRReplayBuffer` for a model with one, SB3's
    own otherwise; SB3 would let a plain ``ReplayBuffer`` replace the map), and of its
    observation and action shapes and number of environments (SB3 fails only at the next
    ``learn``). ``ValueError`` otherwise, and ``model.replay_buffer`` is left as it was.

    SB3's buffer files are pickles: loading one runs code from it, so load only files you
    trust. A map alone is saved without pickle by ``model.replay_buffer.memory.save(path)`` and
    read back by ``model.replay_buffer.load_memory(path)``."""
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
    if isinstance(current, GWRReplayBuffer) != isinstance(loaded, GWRReplayBuffer):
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
    if isinstance(loaded, HerReplayBuffer):  # the rest of SB3's load_replay_buffer
        if model.env is None:
            raise ValueError("a HerReplayBuffer needs the model's environment: load the model with env=")
        loaded.set_env(model.env)
        loaded.truncate_last_trajectory()
    model.replay_buffer = loaded
    model.replay_buffer.device = model.device  # as SB3's load_replay_buffer does (GH#1561)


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


def __getattr__(name: str) -> Any:
    if name == "SB3Agent":  # an SB3 learner in the project's own loop, a module of its own
        from mapreplay.integrations.sb3_agent import SB3Agent

        return SB3Agent
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
