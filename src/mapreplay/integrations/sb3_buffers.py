"""The project's memories behind SB3's ``ReplayBuffer`` interface: :class:`GWRReplayBuffer` (the
map, GWR-R), :class:`ReservoirReplayBuffer` and :class:`CoverageReplayBuffer` (rows), on one
adaptor base, :class:`MemoryReplayBuffer`.

SB3's DDPG, TD3 and SAC take them through ``replay_buffer_class`` (their keywords through
``replay_buffer_kwargs``), and CleanRL's scripts build them by hand with SB3's positional
arguments and call ``add(obs, real_next_obs, actions, rewards, terminations, infos)`` with a
gymnasium vector env's ``infos`` dict. Every transition goes to one project memory (``.memory``)
and every batch comes from it: ``docs/sb3.md`` says what maps to what."""

from __future__ import annotations

import os
import time
from typing import Any, ClassVar

import numpy as np

# isort: off
from mapreplay.integrations.sb3_algos import ALGOS  # noqa: F401 - first: says how to install SB3
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.preprocessing import is_image_space
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize
# isort: on

from mapreplay.integrations.errors import check_keywords
from mapreplay.memory.coverage import CoverageReplay
from mapreplay.memory.gwr import GWRReplay
from mapreplay.memory.map.params import GWR_KEYWORDS
from mapreplay.memory.reservoir import ReservoirReplay

__all__ = [
    "COVERAGE_KEYWORDS",
    "GWR_KEYWORDS",
    "RESERVOIR_KEYWORDS",
    "ROW_ARRAYS",
    "CoverageReplayBuffer",
    "GWRReplayBuffer",
    "MemoryReplayBuffer",
    "ReservoirReplayBuffer",
    "check_spaces",
    "episode_flags",
]

# the memory keywords each buffer takes (beside SB3's positional arguments)
RESERVOIR_KEYWORDS: tuple[str, ...] = ("capacity_bytes", "storage_dtype", "seed")
COVERAGE_KEYWORDS: tuple[str, ...] = (
    *RESERVOIR_KEYWORDS,
    "sampling",
    "max_nodes",
    "activation_threshold",
    "habituation_threshold",
)

# ReplayBuffer's row arrays: none is allocated, the memory holds the transitions
ROW_ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")
# the masks a gymnasium vector env's infos dict sets for the environments whose episode ended
# (same-step autoreset: gymnasium >= 1.0 names it _final_obs, 0.29 _final_observation)
FINAL_MASKS = ("_final_obs", "_final_observation")


def _no_rows(name: str) -> property:
    def get(self: MemoryReplayBuffer) -> Any:
        raise AttributeError(f"{type(self).__name__} has no .{name}: {self.NO_ROWS}")

    return property(get, doc="Not kept: reading it raises AttributeError (see ``memory``).")


class MemoryReplayBuffer(ReplayBuffer):
    """A project memory (``.memory``) behind SB3's ``ReplayBuffer`` interface: the adaptor the
    three buffers share. Subclasses say which memory (:meth:`_new_memory`), which keywords it
    takes (``KEYWORDS``), how a transition goes in (:meth:`_store`) and what ``size()`` counts.

    - It takes what SB3 passes (``buffer_size, observation_space, action_space, device, n_envs,
      optimize_memory_usage, handle_timeout_termination``) and the memory's keywords, given as
      SB3's ``replay_buffer_kwargs``. None of ``ReplayBuffer``'s arrays is allocated:
      ``observations``, ``actions``, ... raise ``AttributeError`` (the memory holds them).
    - ``done`` given to the memory is *terminated*: with ``handle_timeout_termination`` (SB3's
      default) a time-limit truncation (``infos[i]["TimeLimit.truncated"]``) is stored with done
      0, as SB3 itself does; without it every ``done`` is terminal, as SB3's buffer stores it.
    - ``infos`` is SB3's list of one dict per environment, or a gymnasium vector env's dict (as
      CleanRL passes it): there an environment whose final-observation mask (``_final_obs``) is set
      ended its episode, terminated or truncated, though CleanRL's ``done`` is its termination.
    - ``next_obs`` must be the true next observation, the contract of ``ReplayBuffer``.
    - ``pos`` counts ``add`` calls (vectorised steps). A keyword it does not take raises
      :class:`~mapreplay.integrations.errors.UnknownKeywordError` (a ``TypeError``).
    """

    KEYWORDS: ClassVar[tuple[str, ...]]
    MEMORY: ClassVar[type[Any]]
    WHAT: ClassVar[str] = "memory"  # what load_memory's messages call the memory
    NO_ROWS: ClassVar[str]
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
        **memory_kwargs: Any,
    ):
        name = type(self).__name__
        state_dim, action_dim = check_spaces(name, observation_space, action_space)
        if optimize_memory_usage:
            raise ValueError(
                f"{name} does not support optimize_memory_usage=True: its memory keeps transitions in "
                "its own layout, with no consecutive rows to share; leave it False"
            )
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
            raise ValueError(f"n_envs must be a positive integer; got {n_envs!r}")
        check_keywords(name, memory_kwargs, self.KEYWORDS)
        # BaseBuffer only: ReplayBuffer.__init__ would allocate buffer_size rows per field
        super(ReplayBuffer, self).__init__(
            buffer_size, observation_space, action_space, device, n_envs=int(n_envs)
        )
        self.optimize_memory_usage = False
        self.handle_timeout_termination = bool(handle_timeout_termination)
        self._memory_kwargs = dict(memory_kwargs)
        self._dims = (state_dim, action_dim)
        self.memory = self._new_memory()
        # cumulative seconds in add / sample (the loop's mem_add_s and mem_sample_s columns)
        self.timings = {"mem_add_s": 0.0, "mem_sample_s": 0.0}

    def _new_memory(self) -> Any:
        raise NotImplementedError

    def _store(
        self, i: int, s: np.ndarray, a: np.ndarray, s2: np.ndarray, r: float, d: float, ended: bool
    ) -> None:
        """Environment ``i``'s transition (``d``: terminated; ``ended``: its episode ended)."""
        self.memory.add(s, a, s2, r, d)

    # ------------------------------------------------------------------------------------------
    # what SB3 and CleanRL call

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]] | dict[str, Any],
    ) -> None:
        """One vectorised step: row ``i`` of each argument is environment ``i``'s transition."""
        t0 = time.perf_counter()
        n, (d, a_dim) = self.n_envs, self._dims
        obs_, next_ = _rows("obs", obs, (n, d)), _rows("next_obs", next_obs, (n, d))
        act, rew, dones = (
            _rows("action", action, (n, a_dim)),
            _rows("reward", reward, (n,)),
            _rows("done", done, (n,)),
        )
        timeouts, final = episode_flags(infos, n)
        for i in range(n):
            # SB3 issue #284: a time-limit truncation is not a terminal state, so its done is 0
            terminated = bool(dones[i]) and not (self.handle_timeout_termination and timeouts[i])
            self._store(
                i,
                obs_[i],
                act[i],
                next_[i],
                float(rew[i]),
                1.0 if terminated else 0.0,
                bool(dones[i]) or bool(final[i]),
            )
        self.pos += 1
        self.timings["mem_add_s"] += time.perf_counter() - t0

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        """``batch_size`` transitions drawn from the memory (its ``sample``), as SB3's
        ``ReplayBufferSamples`` on ``self.device``: observations and next observations
        ``(B, obs_dim)``, actions ``(B, act_dim)``, dones and rewards ``(B, 1)``, all float32;
        normalised by ``env`` when it is a ``VecNormalize``, as SB3's buffer does."""
        t0 = time.perf_counter()
        b = self.memory.sample(batch_size)
        data = (
            self._normalize_obs(b.states, env),
            b.actions,
            self._normalize_obs(b.next_states, env),
            b.dones,
            self._normalize_reward(b.rewards, env),
        )
        out = ReplayBufferSamples(*(self.to_torch(np.asarray(x, np.float32)) for x in data))
        self.timings["mem_sample_s"] += time.perf_counter() - t0
        return out

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> ReplayBufferSamples:
        raise NotImplementedError(
            f"{type(self).__name__} draws its batches in its memory: use sample(batch_size)"
        )

    def size(self) -> int:
        """Transitions held (rows; for the map, transitions linked into it)."""
        return len(self.memory)

    def reset(self) -> None:
        """Forget everything: a fresh memory with the same keywords (and seed)."""
        super().reset()
        self.memory = self._new_memory()
        self.timings = dict.fromkeys(self.timings, 0.0)

    @property
    def nbytes(self) -> int:
        """Bytes the memory holds (``memory.nbytes``)."""
        return int(self.memory.nbytes)

    def load_memory(self, path: str | os.PathLike[str]) -> None:
        """Replace the memory with the one ``memory.save(path)`` wrote (an ``.npz``: arrays and a
        JSON header, no pickle, so loading it runs no code from the file). Its states and actions
        must have this buffer's dimensions: ``ValueError`` otherwise (``MemoryFileError`` for a
        file that is not such a memory), and the buffer is left as it was."""
        memory = self.MEMORY.load(os.path.expanduser(os.fspath(path)))
        want = self._dims
        if (memory.state_dim, memory.action_dim) != want:
            raise ValueError(
                f"{os.fspath(path)!r} holds a {self.WHAT} of {memory.state_dim}-d states and "
                f"{memory.action_dim}-d actions; this buffer's are {want[0]}-d and {want[1]}-d "
                "(nothing was loaded)"
            )
        self.memory = memory
        self._loaded()

    def _loaded(self) -> None:
        """A memory was loaded (the map ends its chains here)."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n_envs={self.n_envs}, device={self.device}, {self.memory!r})"


class GWRReplayBuffer(MemoryReplayBuffer):
    """A :class:`mapreplay.GWRReplay` behind SB3's ``ReplayBuffer`` interface
    (:class:`MemoryReplayBuffer` says what all three buffers share).

    Takes the ``GWRReplay`` keywords (``activation_threshold=0.95, ...``, ``seed=0``). The map
    grows with what it is shown, so ``buffer_size`` is accepted and not used.

    - Environment ``i`` of a vectorised environment is the map's temporal chain ``i``: one
      shared map, one chain per environment. Every episode end (terminated or truncated) ends the
      chain, so the reset observation is never linked to the last one (no fake transition; with
      ``variant="authors-code"`` a truncated one is, as the authors' code does).
    - ``size()`` is the number of transitions linked into the map (0: nothing to sample yet);
      ``len(buffer.memory)`` is the number of nodes, the paper's memory size. ``full`` stays
      ``False``.
    """

    KEYWORDS = GWR_KEYWORDS
    MEMORY = GWRReplay
    WHAT = "map"
    NO_ROWS = (
        "the map keeps no rows of transitions; they are in .memory (a GWRReplay: its nodes, "
        "temporal edges and sample())"
    )
    memory: GWRReplay

    def _new_memory(self) -> GWRReplay:
        return GWRReplay(*self._dims, **self._memory_kwargs)

    def _store(
        self, i: int, s: np.ndarray, a: np.ndarray, s2: np.ndarray, r: float, d: float, ended: bool
    ) -> None:
        self.memory.add(s, a, s2, r, d, chain=i)
        if ended:  # Algorithm 1 l. 17: the reset state starts a new chain, unlinked
            self.memory.end_chain(i)

    def size(self) -> int:
        """Transitions linked into the map so far (``memory.num_transitions``)."""
        return self.memory.num_transitions

    def _loaded(self) -> None:
        # the episodes in progress when it was saved are not these environments': every chain
        # ends, so each environment's next add starts a new one
        for i in range(self.n_envs):
            self.memory.end_chain(i)


class _RowBuffer(MemoryReplayBuffer):
    """The row memories' buffers: ``buffer_size`` rows, unless ``capacity_bytes`` is given."""

    memory: ReservoirReplay | CoverageReplay

    def _new_memory(self) -> Any:
        kw = dict(self._memory_kwargs)
        capacity = None if kw.get("capacity_bytes") is not None else self.buffer_size
        return self.MEMORY(*self._dims, capacity=capacity, **kw)

    def add(self, *args: Any, **kwargs: Any) -> None:
        super().add(*args, **kwargs)
        self.full = len(self.memory) >= self.memory.capacity


class ReservoirReplayBuffer(_RowBuffer):
    """A :class:`mapreplay.ReservoirReplay` behind SB3's ``ReplayBuffer`` interface (Algorithm R: a
    uniform random subset of every transition seen; :class:`MemoryReplayBuffer` says what all
    three buffers share).

    ``buffer_size`` is its capacity in transitions (over all environments, as SB3's own buffer
    holds ``buffer_size`` in all), unless ``capacity_bytes`` is given (``replay_buffer_kwargs``:
    an int or ``"3.5MB"``): then the capacity is the largest whose memory fits that many bytes and
    ``buffer_size`` is ignored. Also ``storage_dtype`` (``"float32"`` or ``"float16"``) and
    ``seed`` (0). ``size()`` is the number of rows held; ``full`` is set once it is full."""

    KEYWORDS = RESERVOIR_KEYWORDS
    MEMORY = ReservoirReplay
    NO_ROWS = (
        "its rows are in .memory (a ReservoirReplay: memory.rows, in its own layout and storage dtype; "
        "sample() draws from it)"
    )


class CoverageReplayBuffer(_RowBuffer):
    """A :class:`mapreplay.CoverageReplay` behind SB3's ``ReplayBuffer`` interface (real
    transitions, the row to overwrite chosen by a map; :class:`MemoryReplayBuffer` says what all
    three buffers share).

    ``buffer_size`` is its capacity in transitions, unless ``capacity_bytes`` is given: then the
    capacity is the largest whose memory (rows, index and map) fits that many bytes and
    ``buffer_size`` is ignored. Also ``storage_dtype``, ``seed``, ``sampling`` (``"row"`` or
    ``"node"``), ``max_nodes``, ``activation_threshold`` and ``habituation_threshold``, as
    ``CoverageReplay`` takes them. ``size()`` is the number of rows held."""

    KEYWORDS = COVERAGE_KEYWORDS
    MEMORY = CoverageReplay
    NO_ROWS = (
        "its rows are in .memory (a CoverageReplay: memory.rows, indexed by its map; sample() draws from it)"
    )


def episode_flags(infos: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(timeout, final)`` for each of ``n`` environments from ``infos``: SB3's list of dicts
    (``TimeLimit.truncated``; SB3's ``done`` already marks every episode end) or a gymnasium vector
    env's dict (its ``TimeLimit.truncated`` entry if any, and its final-observation mask: the
    environments whose episode ended this step, truncated ones included)."""
    if isinstance(infos, dict):
        final = np.zeros(n, bool)
        for key in FINAL_MASKS:
            if key in infos:
                final = _rows(f"infos[{key!r}]", infos[key], (n,)).astype(bool)
                break
        timeout = np.zeros(n, bool)
        if "TimeLimit.truncated" in infos:
            timeout = _rows("infos['TimeLimit.truncated']", infos["TimeLimit.truncated"], (n,)).astype(bool)
            if "_TimeLimit.truncated" in infos:  # the environments that set it this step
                timeout &= _rows("infos['_TimeLimit.truncated']", infos["_TimeLimit.truncated"], (n,)).astype(
                    bool
                )
        return timeout, final
    if not isinstance(infos, (list, tuple)):
        raise ValueError(
            "infos must be SB3's list of one dict per environment, or a gymnasium vector env's "
            f"dict; got {type(infos).__name__}"
        )
    if len(infos) != n:
        raise ValueError(f"infos must hold one dict per environment ({n}); got {len(infos)}")
    return np.array([bool(info.get("TimeLimit.truncated", False)) for info in infos], bool), np.zeros(n, bool)


def check_spaces(cls: str, observation_space: Any, action_space: Any) -> tuple[int, int]:
    """``(state_dim, action_dim)``, or a ``ValueError`` saying why buffer ``cls`` cannot hold them."""
    if isinstance(observation_space, spaces.Dict):
        raise ValueError(
            f"{cls} cannot hold Dict observations (a state is one vector): flatten them, "
            "e.g. gymnasium.wrappers.FlattenObservation"
        )
    if not isinstance(observation_space, spaces.Box):
        raise ValueError(f"{cls} needs a Box observation space; got {observation_space}")
    if is_image_space(observation_space) or len(observation_space.shape) >= 3:
        raise ValueError(
            f"{cls} cannot hold image observations (shape {observation_space.shape}): the memories "
            "compare states by Euclidean distance; use vector observations or learned features"
        )
    if len(observation_space.shape) != 1:
        raise ValueError(
            f"{cls} needs 1-d observations; got shape {observation_space.shape} "
            "(gymnasium.wrappers.FlattenObservation)"
        )
    if not isinstance(action_space, spaces.Box) or len(action_space.shape) != 1:
        raise ValueError(
            f"{cls} needs a 1-d Box action space (continuous actions, as DDPG, TD3 and SAC use); "
            f"got {action_space}"
        )
    return int(observation_space.shape[0]), int(action_space.shape[0])


def _rows(name: str, value: Any, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value)
    if arr.size != int(np.prod(shape)):
        raise ValueError(f"{name} must have shape {shape} (one row per environment); got shape {arr.shape}")
    return arr.reshape(shape)
