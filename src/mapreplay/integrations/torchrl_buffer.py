"""The map (GWR-R) as a TorchRL replay buffer: :class:`GWRReplayBuffer`, a subclass of
``torchrl.data.ReplayBuffer`` that TorchRL's training scripts take where they build theirs::

    replay_buffer = GWRReplayBuffer(batch_size=256, activation_threshold=0.95)
    for data in collector:
        replay_buffer.extend(data)          # a collector's batch: (time,) or (n_envs, time)
        batch = replay_buffer.sample()      # observation, action, ("next", ...): TD3Loss, SACLoss

GWR-R stores no rows: it makes transitions from its nodes and temporal edges. So there is no
TorchRL storage, sampler or writer inside, no row index to return or prioritise, and a batch is
built from the map (float32), not read back from what was written (``docs/torchrl.md``)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from mapreplay.integrations.errors import check_keywords, missing_extra

try:
    import torch
    from tensordict import TensorDict, is_tensor_collection
    from torchrl.data import ListStorage, ReplayBuffer
except ImportError as exc:  # the torchrl extra is optional
    raise missing_extra("mapreplay.integrations.torchrl", "TorchRL", "torchrl", exc) from exc

from mapreplay.integrations.torchrl_files import file_tensor, from_file_tensor
from mapreplay.memory.gwr import GWRReplay
from mapreplay.memory.map.params import GWR_KEYWORDS

__all__ = ["GWRReplayBuffer"]

SHAPES = "(batch,), (batch, time) or (n_envs, time)"
NO_INDEX = (
    "GWRReplayBuffer has no row indices: the map makes its transitions from nodes and edges and keeps no rows"
)


class GWRReplayBuffer(ReplayBuffer):
    """A :class:`mapreplay.GWRReplay` behind TorchRL's ``ReplayBuffer`` interface.

    Keywords: ``batch_size`` (as TorchRL's), ``device`` (where batches go, as a
    ``LazyTensorStorage(device=...)`` puts its samples; ``"cpu"``) and every ``GWRReplay`` keyword
    (``activation_threshold=0.95, ...``, ``seed=0``). An unknown keyword is a ``TypeError`` in
    Python's wording. The map is built at the first ``extend``, from the lengths of its
    ``observation`` and ``action``.

    - ``extend(td)``: a collector's batch. ``observation``, ``action``, ``("next",
      "observation")``, ``("next", "reward")`` and ``("next", "done")`` are read;
      ``("next", "terminated")`` is stored as the map's done (without it: done and not
      ``("next", "truncated")``); an entry whose ``("next", "done")`` or ``("next", "truncated")``
      is set ends its trajectory. A ``(time,)`` batch is one stream in time order; a
      ``(batch, time)`` or ``(n_envs, time)`` batch is one stream per row, taken step by step.
      With ``("collector", "traj_ids")`` each trajectory is a temporal chain of its own (several
      environments, several chains, in one shared map) and continues across batches; without
      it each row is one. Other shapes are refused with one line. Returns ``-1`` for every entry:
      none gets a row index.
    - ``sample(batch_size)``: a TensorDict of ``batch_size`` on ``device``: ``observation``,
      ``action``, ``("next", "observation")`` float32 ``(B, d)`` / ``(B, A)``; ``("next",
      "reward")`` float32 ``(B, 1)``; ``("next", "done")`` and ``("next", "terminated")`` bool
      ``(B, 1)``: the map's done estimate ``d_{s'}`` (Eq. 1) rounded at 0.5, the same in both
      (truncation is no property of a state). Those are the keys, shapes and dtypes that
      ``TD3Loss`` and ``SACLoss`` read.
    - ``len()``: transitions linked into the map (0: nothing to sample yet); ``nbytes`` and
      ``memory_report()`` are the map's; ``memory`` is the map (``None`` before the first extend).
    - ``state_dict`` / ``load_state_dict`` and ``dumps(path)`` / ``loads(path)`` (a folder
      holding the map as the project's ``.npz``, no pickle, and the trajectories in progress)
      continue exactly; ``memory.save("map.npz")`` and ``load_memory("map.npz")`` move the map alone.
    """

    _accepts_transport_backend = False  # a direct buffer only

    def __init__(self, *, batch_size: int | None = None, device: Any = "cpu", **gwr_kwargs: Any) -> None:
        check_keywords("GWRReplayBuffer", gwr_kwargs, ("batch_size", "device", *GWR_KEYWORDS), besides=None)
        GWRReplay(1, 1, **gwr_kwargs)  # the map judges its keywords now, not at the first extend
        super().__init__(
            storage=ListStorage(max_size=1), batch_size=batch_size
        )  # never written: the map is it
        self.device = torch.device(device)
        self._gwr_kwargs = dict(gwr_kwargs)
        self._restart()

    def _restart(self) -> None:
        self.memory: GWRReplay | None = None
        self._chains: dict[int, int] = {}  # open trajectory (traj id, or -1 - row) -> the map's chain
        self._added = 0

    # ------------------------------------------------------------------------------------------
    # writing

    def extend(self, data: Any, *, update_priority: bool | None = None) -> torch.Tensor:
        """Every transition of a collector's batch, in time order (see the class)."""
        if update_priority:
            raise TypeError(f"{NO_INDEX}, so it has no priorities to update")
        if not is_tensor_collection(data):
            raise ValueError(f"GWRReplayBuffer.extend takes a TensorDict; got a {type(data).__name__}")
        shape = tuple(data.batch_size)
        if len(shape) not in (1, 2):
            hint = "use add() for one transition" if not shape else "reshape it to (-1, time)"
            raise ValueError(f"GWRReplayBuffer.extend takes a batch of shape {SHAPES}; got {shape}: {hint}")
        s, a, s2, r, done, terminated, truncated, traj = _steps(data, shape)
        if self.memory is None:
            self.memory = GWRReplay(s.shape[-1], a.shape[-1], **self._gwr_kwargs)
        elif (s.shape[-1], a.shape[-1]) != (self.memory.state_dim, self.memory.action_dim):
            raise ValueError(
                f"this map holds {self.memory.state_dim}-d observations and {self.memory.action_dim}-d "
                f"actions; the batch has {s.shape[-1]}-d and {a.shape[-1]}-d"
            )
        mem = self.memory
        for t in range(shape[-1]):  # step by step; within a step, row by row
            for b in range(s.shape[0]):
                key = int(traj[b, t]) if traj is not None else -1 - b
                chain = self._chain(key)
                mem.add(s[b, t], a[b, t], s2[b, t], float(r[b, t]), float(terminated[b, t]), chain=chain)
                if done[b, t] or truncated[b, t]:  # the trajectory ends: its next state is a new chain
                    mem.end_chain(chain)
                    del self._chains[key]
        self._added += int(np.prod(shape))
        return torch.full(shape, -1, dtype=torch.long, device=self.device)

    def add(self, data: Any) -> int:
        """One transition (a TensorDict with no batch dimension)."""
        if not is_tensor_collection(data) or data.batch_dims:
            raise ValueError(
                "GWRReplayBuffer.add takes one transition (a TensorDict of batch size ()); use extend()"
            )
        self.extend(data.unsqueeze(0))
        return -1

    def _chain(self, key: int) -> int:
        """The map's chain of trajectory ``key``: a new one gets the lowest chain not in use."""
        chain = self._chains.get(key)
        if chain is None:
            used = set(self._chains.values())
            chain = self._chains[key] = next(c for c in range(len(used) + 1) if c not in used)
        return chain

    # ------------------------------------------------------------------------------------------
    # reading

    def sample(self, batch_size: int | None = None, return_info: bool = False, **kwargs: Any) -> Any:
        """``batch_size`` transitions drawn from the map (``GWRReplay.sample``), as a TensorDict."""
        if kwargs:
            raise TypeError(
                f"GWRReplayBuffer.sample() got an unexpected keyword argument {next(iter(kwargs))!r}"
            )
        n = batch_size if batch_size is not None else self._batch_size
        if n is None:
            raise RuntimeError(
                "batch_size not specified: give it to GWRReplayBuffer(batch_size=...) or sample()"
            )
        if self.memory is None:
            raise ValueError("cannot sample from an empty GWRReplayBuffer: extend it with a batch first")
        b = self.memory.sample(n)
        ended = torch.from_numpy(b.dones >= 0.5)
        td = TensorDict(
            {
                "observation": torch.from_numpy(b.states),
                "action": torch.from_numpy(b.actions),
                "next": {
                    "observation": torch.from_numpy(b.next_states),
                    "reward": torch.from_numpy(b.rewards),
                    "done": ended,
                    "terminated": ended.clone(),
                },
            },
            batch_size=[n],
        ).to(self.device)
        return (td, {}) if return_info else td

    def __len__(self) -> int:
        return 0 if self.memory is None else self.memory.num_transitions

    @property
    def write_count(self) -> int:
        """Transitions given to ``extend`` and ``add`` so far."""
        return self._added

    @property
    def nbytes(self) -> int:
        return 0 if self.memory is None else self.memory.nbytes

    def memory_report(self) -> dict[str, int]:
        return {} if self.memory is None else self.memory.memory_report()

    def empty(self, empty_write_count: bool = True) -> None:
        """Forget everything: the next extend builds a fresh map with the same keywords (and seed)."""
        added = self._added
        self._restart()
        self._added = 0 if empty_write_count else added

    def __getitem__(self, index: Any) -> Any:
        raise TypeError(f"{NO_INDEX}: draw batches with sample()")

    def update_priority(self, index: Any, priority: Any) -> None:
        raise TypeError(f"{NO_INDEX}, so it has none to prioritise")

    def mark_update(self, index: Any) -> None:
        raise TypeError(f"{NO_INDEX}, so none can be marked updated")

    # ------------------------------------------------------------------------------------------
    # state and files

    def state_dict(self) -> dict[str, Any]:
        """The map (the bytes of its ``.npz``, random state included), the trajectories in
        progress and the counts: ``load_state_dict`` continues exactly."""
        mem = self.memory
        return {
            "memory": None if mem is None else file_tensor(mem.save),
            "chains": dict(self._chains),
            "added": self._added,
            "batch_size": self._batch_size,
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        data = state_dict["memory"]
        self.memory = None if data is None else from_file_tensor(GWRReplay.load, data)
        self._chains = {int(k): int(v) for k, v in state_dict["chains"].items()}
        self._added, self._batch_size = int(state_dict["added"]), state_dict["batch_size"]

    def dumps(self, path: str | os.PathLike[str]) -> None:
        """Write the buffer into folder ``path``: ``memory.npz`` (the project's map file, no pickle)
        and ``buffer.json`` (the trajectories in progress, the counts)."""
        folder = Path(path).absolute()
        folder.mkdir(parents=True, exist_ok=True)
        if self.memory is not None:
            self.memory.save(folder / "memory.npz")
        state = {
            "chains": list(self._chains.items()),
            "added": self._added,
            "batch_size": self._batch_size,
            "has_memory": self.memory is not None,
        }
        (folder / "buffer.json").write_text(json.dumps(state))

    def loads(self, path: str | os.PathLike[str]) -> None:
        """Read what :meth:`dumps` wrote into ``path``."""
        folder = Path(path).absolute()
        state = json.loads((folder / "buffer.json").read_text())
        self.memory = GWRReplay.load(folder / "memory.npz") if state["has_memory"] else None
        self._chains = {int(k): int(v) for k, v in state["chains"]}
        self._added, self._batch_size = int(state["added"]), state["batch_size"]

    def load_memory(self, path: str | os.PathLike[str]) -> None:
        """Replace the map with the one ``memory.save(path)`` wrote; every trajectory in progress
        ends (the next batch's states start new chains)."""
        self.memory = GWRReplay.load(os.path.expanduser(os.fspath(path)))
        self._chains = {}

    def __repr__(self) -> str:
        return f"GWRReplayBuffer(batch_size={self._batch_size}, device={self.device}, {self.memory!r})"


class _Steps(NamedTuple):
    """A batch's entries as arrays of ``(rows, time)`` entries (a ``(time,)`` batch is one row)."""

    s: np.ndarray  # (rows, time, d) float32, and so a, s2
    a: np.ndarray
    s2: np.ndarray
    r: np.ndarray  # (rows, time)
    done: np.ndarray  # bool
    terminated: np.ndarray  # bool
    truncated: np.ndarray  # bool
    traj: np.ndarray | None  # trajectory ids, if the collector gave them


def _steps(data: Any, shape: tuple[int, ...]) -> _Steps:
    """The entries ``extend`` reads, checked (shapes, finite values) before anything is added."""
    rows = (1, *shape) if len(shape) == 1 else shape

    def read(key: Any, required: bool = True) -> np.ndarray | None:
        value = data.get(key, None)
        if value is None and required:
            raise KeyError(f"GWRReplayBuffer.extend needs the entry {key!r}")
        return None if value is None else np.asarray(value.detach().cpu().numpy())

    def vectors(key: Any) -> np.ndarray:
        arr = read(key)
        assert arr is not None
        if arr.ndim != len(shape) + 1 or not np.isfinite(arr).all():
            got = arr.shape[len(shape) :]
            raise ValueError(
                f"GWRReplayBuffer.extend needs finite 1-d {key!r} entries; got shape {got} per entry"
            )
        return arr.astype(np.float32).reshape(*rows, arr.shape[-1])

    def scalars(key: Any, required: bool = True) -> np.ndarray | None:
        arr = read(key, required)
        if arr is not None and arr.size != int(np.prod(rows)):
            raise ValueError(f"GWRReplayBuffer.extend needs one {key!r} per entry; got shape {arr.shape}")
        return None if arr is None else arr.reshape(rows)

    r, done = scalars(("next", "reward")), scalars(("next", "done"))
    terminated, truncated = scalars(("next", "terminated"), False), scalars(("next", "truncated"), False)
    assert r is not None and done is not None
    if not np.isfinite(r).all():
        raise ValueError("GWRReplayBuffer.extend needs finite ('next', 'reward') entries")
    trunc = np.zeros(rows, bool) if truncated is None else truncated.astype(bool)
    term = done.astype(bool) & ~trunc if terminated is None else terminated.astype(bool)
    traj = scalars(("collector", "traj_ids"), False)
    return _Steps(
        vectors("observation"),
        vectors("action"),
        vectors(("next", "observation")),
        r,
        done.astype(bool),
        term,
        trunc,
        traj,
    )
