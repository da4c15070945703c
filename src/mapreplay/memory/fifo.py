"""The baseline: the standard DDPG replay buffer (sfujim/TD3 ``utils.ReplayBuffer``), first in,
first out past ``capacity`` rows. Storage grows by doubling up to ``capacity``, so ``nbytes``
is what the buffer really holds rather than a 1M-row allocation on the first step."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from mapreplay.memory.base import (
    Batch,
    MemoryFileError,
    check_batch_size,
    check_dim,
    check_done,
    check_scalar,
    check_vector,
    load_npz,
    require_arrays,
    rng_from_json,
    rng_state_json,
    save_npz_atomic,
)

_FIELDS = ("states", "actions", "next_states", "rewards", "dones")


class FIFOReplay:
    """Uniform replay over the last ``capacity`` transitions."""

    KIND = "mapreplay.FIFOReplay"
    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray

    def __init__(self, state_dim: int, action_dim: int, capacity: int = 1_000_000, seed: int | None = 0):
        self.state_dim = check_dim("state_dim", state_dim)
        self.action_dim = check_dim("action_dim", action_dim)
        self.capacity = check_dim("capacity", capacity)
        self.rng = np.random.default_rng(seed)
        self.ptr = 0  # next row to write
        self.size = 0  # rows in use
        self._alloc(min(self.capacity, 1024))

    def _alloc(self, rows: int) -> None:
        d, a = self.state_dim, self.action_dim
        new = {
            "states": np.zeros((rows, d), np.float32),
            "actions": np.zeros((rows, a), np.float32),
            "next_states": np.zeros((rows, d), np.float32),
            "rewards": np.zeros((rows, 1), np.float32),
            "dones": np.zeros((rows, 1), np.float32),
        }
        for name, arr in new.items():
            old = getattr(self, name, None)
            if old is not None:
                arr[: self.size] = old[: self.size]
            setattr(self, name, arr)

    def add(self, state: Any, action: Any, next_state: Any, reward: float, done: float) -> None:
        """Store one transition; ``done`` is ``terminated`` (bootstrapping stops)."""
        s = check_vector("state", state, self.state_dim)
        a = check_vector("action", action, self.action_dim)
        s2 = check_vector("next_state", next_state, self.state_dim)
        r = check_scalar("reward", reward)
        d = check_done(done)
        if self.ptr == len(self.states) and self.size < self.capacity:
            self._alloc(min(self.capacity, 2 * len(self.states)))
        i = self.ptr
        self.states[i], self.actions[i], self.next_states[i] = s, a, s2
        self.rewards[i, 0], self.dones[i, 0] = r, d
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int) -> Batch:
        """``batch_size`` rows drawn uniformly with replacement."""
        batch_size = check_batch_size(batch_size)
        if self.size == 0:
            raise ValueError("cannot sample from an empty FIFOReplay: add at least one transition first")
        idx = self.rng.integers(0, self.size, size=batch_size)
        return Batch(
            self.states[idx], self.actions[idx], self.next_states[idx], self.rewards[idx], self.dones[idx]
        )

    def __len__(self) -> int:
        return self.size

    @property
    def nbytes(self) -> int:
        """Bytes held by the buffer's arrays (allocated rows, used or not)."""
        return sum(getattr(self, f).nbytes for f in _FIELDS)

    def save(self, path: str | os.PathLike[str]) -> None:
        meta = {
            "kind": self.KIND,
            "version": 1,
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "capacity": self.capacity,
            "ptr": self.ptr,
            "size": self.size,
            "rng": rng_state_json(self.rng),
        }
        save_npz_atomic(path, meta, {f: getattr(self, f)[: self.size] for f in _FIELDS})

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> FIFOReplay:
        meta, arrays = load_npz(path, cls.KIND)
        try:
            mem = cls(meta["state_dim"], meta["action_dim"], meta["capacity"])
            size, ptr = int(meta["size"]), int(meta["ptr"])
            rng = rng_from_json(meta["rng"])
        except (KeyError, TypeError, ValueError) as exc:
            raise MemoryFileError(f"{str(path)!r} has an invalid FIFOReplay header ({exc})") from exc
        d, a = mem.state_dim, mem.action_dim
        require_arrays(
            path,
            arrays,
            {
                "states": (size, d),
                "actions": (size, a),
                "next_states": (size, d),
                "rewards": (size, 1),
                "dones": (size, 1),
            },
        )
        if not 0 <= ptr < max(mem.capacity, 1) or size > mem.capacity:
            raise MemoryFileError(
                f"{str(path)!r}: ptr {ptr} / size {size} do not fit capacity {mem.capacity}"
            )
        rows = min(mem.capacity, max(1024, 1 << max(size - 1, 0).bit_length()))
        mem._alloc(rows)
        for f in _FIELDS:
            getattr(mem, f)[:size] = arrays[f]
        mem.size, mem.ptr, mem.rng = size, ptr, rng
        return mem
