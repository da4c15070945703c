"""The row memories' choice of which row a transition overwrites, as TorchRL ``Writer``s:
:class:`ReservoirWriter` (Algorithm R, the rows :class:`mapreplay.ReservoirReplay` keeps) and
:class:`CoverageWriter` (the coverage memory's choice, the rows :class:`mapreplay.CoverageReplay`
keeps). Each writes over any 1-d TorchRL storage (``LazyTensorStorage``, ``LazyMemmapStorage``,
``ListStorage``) and works with any sampler, prioritised ones included::

    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100_000), writer=ReservoirWriter(seed=0))

The choice itself is the project's own code (``memory.reservoir.reservoir_slot``,
``memory.coverage_choice.CoverageChoice``): the same seed and the same stream keep the same rows
in the storage as the memory keeps in its own (slot ``i`` holds what the memory's row ``i`` does).

TorchRL's writer contract, as its ``TensorDictMaxValueWriter`` keeps it: ``extend`` returns one
index per entry, ``-1`` for an entry not written (dropped, or overwritten later in the same batch),
which samplers and priority updates skip. Index tensors are on the storage's device."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from mapreplay.integrations.errors import missing_extra

try:
    import torch
    from tensordict import is_tensor_collection
    from torchrl.data.replay_buffers.writers import Writer
except ImportError as exc:  # the torchrl extra is optional
    raise missing_extra("mapreplay.integrations.torchrl", "TorchRL", "torchrl", exc) from exc

from mapreplay.integrations.torchrl_files import file_tensor, from_file_tensor
from mapreplay.memory.base import rng_from_json, rng_state_json
from mapreplay.memory.checks import check_vector
from mapreplay.memory.coverage.choice import (
    CoverageChoice,
    check_max_nodes,
    load_choice,
    new_map,
    save_choice,
)
from mapreplay.memory.reservoir import reservoir_slot

__all__ = ["CoverageWriter", "ReservoirWriter"]


class _ChoosingWriter(Writer):
    """What both writers share: each entry goes to the slot :meth:`_slots` chooses, or nowhere."""

    def __init__(self, seed: int | None) -> None:
        super().__init__()
        self._seed = seed
        self._count = 0  # entries given a slot (TorchRL's write_count), later ones of a batch included
        self._restart()

    def _restart(self) -> None:
        raise NotImplementedError

    def _slots(self, data: Any, n: int, single: bool) -> list[int]:
        """The slot of each of the ``n`` entries of ``data``, in order, or -1 (not written)."""
        raise NotImplementedError

    @property
    def _write_count(self) -> int:  # what ReplayBuffer.write_count reads
        return self._count

    @_write_count.setter
    def _write_count(self, value: int) -> None:
        self._count = int(value)

    def register_storage(self, storage: Any) -> None:
        if storage.ndim > 1:
            raise ValueError(
                f"{type(self).__name__} writes one transition per slot of a 1-d storage; got a storage "
                f"of ndim={storage.ndim} (make it with ndim=1 and extend with data.reshape(-1))"
            )
        super().register_storage(storage)

    @property
    def capacity(self) -> int:
        """The storage's slots."""
        return int(self._storage.max_size)

    def _index_device(self, data: Any) -> torch.device:
        device = getattr(self._storage, "device", None)
        if isinstance(device, (str, torch.device)) and str(device) != "auto":
            return torch.device(device)
        data_device = getattr(data, "device", None)
        return data_device if isinstance(data_device, torch.device) else torch.device("cpu")

    def add(self, data: Any) -> int:
        """One entry: its slot, or -1 when it is not written."""
        (slot,) = self._slots(data, 1, single=True)
        if slot >= 0:
            self._storage.set(slot, data)
            self._count += 1
            self._mark_update(torch.as_tensor([slot], device=self._index_device(data)))
        return slot

    def extend(self, data: Any) -> torch.Tensor:
        """Entries ``data[0], data[1], ...`` in order; one slot (or -1) per entry."""
        if is_tensor_collection(data) and data.batch_dims != 1:
            raise ValueError(
                f"{type(self).__name__} writes one transition per entry: extend it with a (batch,)-shaped "
                f"TensorDict, e.g. data.reshape(-1); got batch size {tuple(data.batch_size)}"
            )
        n = len(data)
        chosen = self._slots(data, n, single=False)
        last = {slot: i for i, slot in enumerate(chosen) if slot >= 0}  # a slot chosen twice keeps the later
        device = self._index_device(data)
        index = torch.full((n,), -1, dtype=torch.long, device=device)
        if last:
            slots = torch.as_tensor(list(last), dtype=torch.long, device=device)
            entries = torch.as_tensor(list(last.values()), dtype=torch.long)
            index[entries.to(device)] = slots
            self._storage.set(slots, _take(data, entries))
            self._count += sum(slot >= 0 for slot in chosen)  # as the memory writes them, one by one
            self._mark_update(slots)
        return index

    def _mark_update(self, slots: torch.Tensor) -> None:
        # the storage's attached buffers (and so their samplers: a prioritised one gives new
        # entries the default priority) learn which slots changed, as TorchRL's own writers tell them
        for entity in self._storage._attached_entities_iter():
            entity.mark_update(slots)

    def _empty(self, empty_write_count: bool = True) -> None:
        """Start again as constructed (the same seed)."""
        self._restart()
        if empty_write_count:
            self._count = 0

    def dumps(self, path: str | os.PathLike[str]) -> None:
        path = Path(path).absolute()
        path.mkdir(parents=True, exist_ok=True)
        self._dump(path)

    def loads(self, path: str | os.PathLike[str]) -> None:
        self._load(Path(path).absolute())

    def _dump(self, path: Path) -> None:
        raise NotImplementedError

    def _load(self, path: Path) -> None:
        raise NotImplementedError


class ReservoirWriter(_ChoosingWriter):
    """Algorithm R over a TorchRL storage of ``max_size`` slots: the first ``max_size`` entries
    fill the slots in order; entry ``t`` after them draws ``j`` uniformly from ``[0, t]`` (a
    generator seeded ``seed``) and replaces slot ``j`` if ``j < max_size``, else is dropped. The
    same rows as ``ReservoirReplay(..., capacity=max_size, seed=seed)`` given the same stream
    (and no ``sample`` between: the memory samples from the same generator, the buffer from
    TorchRL's sampler). Any data the storage takes: the choice reads none of it."""

    def __init__(self, seed: int | None = 0) -> None:
        super().__init__(seed)

    def _restart(self) -> None:
        self.seen = 0  # entries offered, written or not
        self.rng = np.random.default_rng(self._seed)

    def _slots(self, data: Any, n: int, single: bool) -> list[int]:
        out = []
        for _ in range(n):
            out.append(reservoir_slot(self.seen, self.capacity, self.rng))
            self.seen += 1
        return out

    def state_dict(self) -> dict[str, Any]:
        return {"seen": self.seen, "rng": rng_state_json(self.rng), "write_count": self._count}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        seen = state_dict["seen"]
        if isinstance(seen, bool) or not isinstance(seen, int) or seen < 0:
            raise ValueError(f"ReservoirWriter state: 'seen' must be an integer >= 0; got {seen!r}")
        self.rng = rng_from_json(state_dict["rng"])
        self.seen, self._count = seen, int(state_dict.get("write_count", 0))

    def _dump(self, path: Path) -> None:
        (path / "metadata.json").write_text(json.dumps(self.state_dict()))

    def _load(self, path: Path) -> None:
        self.load_state_dict(json.loads((path / "metadata.json").read_text()))

    def __repr__(self) -> str:
        return f"ReservoirWriter(seed={self._seed}, seen={self.seen})"


class CoverageWriter(_ChoosingWriter):
    """The coverage memory's choice over a TorchRL storage of ``max_size`` slots: until the slots
    are full every entry takes the next; then an entry overwrites a uniformly random slot of the map
    node holding the most (the map over the stored ``observation_key`` vectors; ``max_nodes``,
    ``activation_threshold``, ``habituation_threshold`` and ``seed`` as
    :class:`mapreplay.CoverageReplay` takes them). The same rows as ``CoverageReplay(...,
    capacity=max_size, seed=seed)`` given the same stream (and no ``sample`` between). The data
    must be a TensorDict (or tensorclass) with a 1-d float ``observation_key`` entry; the map is
    built at the first write, when the storage's size and the observations' length are known."""

    def __init__(
        self,
        seed: int | None = 0,
        *,
        max_nodes: int | None = None,
        activation_threshold: float = 1.0,
        habituation_threshold: float = 0.8,
        observation_key: Any = "observation",
    ) -> None:
        self.max_nodes = check_max_nodes(max_nodes)
        new_map(1, 0, activation_threshold, habituation_threshold)  # the map judges its thresholds now
        self.thresholds = {
            "activation_threshold": activation_threshold,
            "habituation_threshold": habituation_threshold,
        }
        self.observation_key = observation_key
        super().__init__(seed)

    def _restart(self) -> None:
        self.choice: CoverageChoice | None = None

    def _slots(self, data: Any, n: int, single: bool) -> list[int]:
        if not is_tensor_collection(data):
            raise ValueError(
                f"CoverageWriter reads the states from a TensorDict's {self.observation_key!r} entry; "
                f"got a {type(data).__name__}"
            )
        obs = data.get(self.observation_key, None)
        if obs is None:
            raise KeyError(
                f"CoverageWriter: the data has no {self.observation_key!r} entry (observation_key)"
            )
        obs = np.asarray(obs.detach().cpu().float().numpy())
        obs = obs[None] if single else obs
        if obs.ndim != 2:
            raise ValueError(f"CoverageWriter needs 1-d observations; got shape {tuple(obs.shape[1:])}")
        choice = self.choice or CoverageChoice(
            obs.shape[1], self.capacity, seed=self._seed, max_nodes=self.max_nodes, **self.thresholds
        )
        states = [check_vector("observation", s, choice.state_dim) for s in obs]  # all checked, then placed
        self.choice = choice
        return [choice.place(s) for s in states]

    def state_dict(self) -> dict[str, Any]:
        """The whole choice (map, row index, generator) as the bytes of its ``.npz`` file."""
        choice = self.choice
        data = None if choice is None else file_tensor(lambda path: save_choice(choice, path))
        return {"write_count": self._count, "choice": data}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        data = state_dict["choice"]
        choice = None if data is None else from_file_tensor(load_choice, data)
        self.choice, self._count = choice, int(state_dict.get("write_count", 0))

    def _dump(self, path: Path) -> None:
        if self.choice is not None:
            save_choice(self.choice, path / "choice.npz")
        elif (path / "choice.npz").exists():
            (path / "choice.npz").unlink()
        (path / "metadata.json").write_text(json.dumps({"write_count": self._count}))

    def _load(self, path: Path) -> None:
        count = int(json.loads((path / "metadata.json").read_text())["write_count"])
        self.choice = load_choice(path / "choice.npz") if (path / "choice.npz").exists() else None
        self._count = count

    def __repr__(self) -> str:
        seen = 0 if self.choice is None else self.choice.seen
        return f"CoverageWriter(seed={self._seed}, max_nodes={self.max_nodes}, seen={seen})"


def _take(data: Any, entries: torch.Tensor) -> Any:
    """Entries ``entries`` of a batch: a TensorDict, a tensor or a list."""
    if isinstance(data, list):
        return [data[i] for i in entries.tolist()]
    return data[entries.to(getattr(data, "device", None) or "cpu")]
