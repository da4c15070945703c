"""The baseline: the standard DDPG replay buffer (sfujim/TD3 ``utils.ReplayBuffer``), first in,
first out past ``capacity`` rows. Storage grows by :data:`base.GROWTH` up to ``capacity``, so
``nbytes`` is what the buffer really holds rather than a 1M-row allocation on the first step.

``compact=True`` stores each state once (:class:`rows.ChainedRows`), like Stable-Baselines3's
``optimize_memory_usage`` but exact at episode ends: it samples the same batches, bit for bit."""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from mapreplay.memory.base import (
    Batch,
    MemoryFileError,
    check_batch_size,
    check_capacity,
    check_chain,
    check_dim,
    check_done,
    check_format_version,
    check_reward,
    check_vector,
    open_npz,
    rng_from_json,
    rng_state_json,
    save_npz_atomic,
)
from mapreplay.memory.rows import ChainedRows, Rows

FORMAT_VERSION = 2  # 2: the "compact" layout; version 1 (plain rows only) still loads


class FIFOReplay:
    """Uniform replay over the last ``capacity`` transitions."""

    KIND = "mapreplay.FIFOReplay"

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        capacity: int = 1_000_000,
        seed: int | None = 0,
        *,
        compact: bool = False,
    ):
        self.state_dim = check_dim("state_dim", state_dim)
        self.action_dim = check_dim("action_dim", action_dim)
        self.capacity = check_capacity(capacity)
        if not isinstance(compact, bool):
            raise ValueError(f"compact must be True or False; got {compact!r}")
        self.compact = compact
        self.rng = np.random.default_rng(seed)
        self.ptr = 0  # next row to write
        self.size = 0  # rows in use
        store = ChainedRows if compact else Rows
        self.rows: Rows | ChainedRows = store(self.state_dim, self.action_dim, self.capacity)

    # the plain layout's arrays (allocated rows, used or not), as before the row stores
    @property
    def states(self) -> np.ndarray:
        return self.rows.states

    @property
    def actions(self) -> np.ndarray:
        return self.rows.actions

    @property
    def rewards(self) -> np.ndarray:
        return self.rows.rewards

    @property
    def next_states(self) -> np.ndarray:
        if isinstance(self.rows, ChainedRows):
            raise AttributeError("a compact FIFOReplay keeps no next_states array; sample() gives them")
        return self.rows.next_states

    @property
    def dones(self) -> np.ndarray:
        if isinstance(self.rows, ChainedRows):
            raise AttributeError("a compact FIFOReplay keeps no dones array; sample() gives them")
        return self.rows.dones

    def add(self, state: Any, action: Any, next_state: Any, reward: float, done: float) -> None:
        """Store one transition; ``done`` is ``terminated`` (bootstrapping stops)."""
        s = check_vector("state", state, self.state_dim)
        a = check_vector("action", action, self.action_dim)
        s2 = check_vector("next_state", next_state, self.state_dim)
        r = check_reward(reward)
        d = 1.0 if check_done(done) else 0.0  # -0.0 too becomes 0.0: both layouts give the same bits
        self.rows.put(self.ptr, s, a, s2, r, d, self.size)
        self.ptr = (self.ptr + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def end_chain(self, chain: int = 0) -> None:
        """An episode ended (the loop says so to every memory): rows keep no chain, so nothing
        changes; ``chain`` is checked as the map checks it."""
        check_chain(chain)

    def sample(self, batch_size: int) -> Batch:
        """``batch_size`` rows drawn uniformly with replacement."""
        batch_size = check_batch_size(batch_size)
        if self.size == 0:
            raise ValueError("cannot sample from an empty FIFOReplay: add at least one transition first")
        return self.rows.gather(self.rng.integers(0, self.size, size=batch_size))

    def __len__(self) -> int:
        return self.size

    @classmethod
    def rows_for_bytes(cls, state_dim: int, action_dim: int, nbytes: int) -> int:
        """The capacity whose buffer, holding that many rows, has an ``nbytes`` as close as
        possible to ``nbytes`` without exceeding it (``capacity = "match-bytes:..."`` in a
        sweep). The compact layout's side table grows with the episode ends it meets, so
        no byte count gives its rows exactly: this is the plain layout's (``compact=False``)."""
        return Rows.rows_for_bytes(check_dim("state_dim", state_dim), check_dim("action_dim", action_dim),
                                   nbytes)  # fmt: skip

    @property
    def nbytes(self) -> int:
        """Bytes held by the buffer's arrays (allocated rows, used or not)."""
        return self.rows.nbytes

    def memory_report(self) -> dict[str, int]:
        """``nbytes`` by part: each field of the rows in use, then ``"unused capacity"``
        (allocated, not yet holding data); compact adds ``"next-state index"`` (the side
        table's row numbers), and its "next states" and "dones" are the side table's."""
        return self.rows.report(self.size)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the rows in use, the ring position and the generator state to ``path``."""
        meta: dict[str, Any] = {
            "kind": self.KIND,
            "version": FORMAT_VERSION,
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "capacity": self.capacity,
            "compact": self.compact,
            "ptr": self.ptr,
            "size": self.size,
            "rng": rng_state_json(self.rng),
        }
        if isinstance(self.rows, ChainedRows):
            meta["side_slots"] = self.rows.slots  # allocated entries, so nbytes survives a load
        save_npz_atomic(path, meta, self.rows.to_arrays(self.size))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> FIFOReplay:
        """A buffer saved by :meth:`save` (format 2) or by mapreplay before the compact layout
        (format 1, plain rows), continuing exactly where it was."""
        with open_npz(path, cls.KIND) as f:
            return cls._load(path, f)

    @classmethod
    def _load(cls, path: Any, f: Any) -> FIFOReplay:
        meta = f.meta
        version = check_format_version(path, meta, cls.KIND, FORMAT_VERSION)
        try:
            compact = meta.get("compact", False) if version >= 2 else False
            if not isinstance(compact, bool):
                raise ValueError(f"compact must be true or false, not {compact!r}")
            mem = cls(meta.get("state_dim"), meta.get("action_dim"), meta.get("capacity"), compact=compact)
            size, ptr = meta.get("size"), meta.get("ptr")
            if not all(isinstance(x, int) and not isinstance(x, bool) for x in (size, ptr)):
                raise ValueError(f"size and ptr must be integers, not {size!r} and {ptr!r}")
            rng = rng_from_json(meta.get("rng"))
        except (KeyError, TypeError, ValueError) as exc:
            raise MemoryFileError(f"{str(path)!r} has an invalid FIFOReplay header ({exc})") from exc
        cap = mem.capacity
        if not 0 <= size <= cap or not 0 <= ptr < cap or (size < cap and ptr != size):
            raise MemoryFileError(
                f"{str(path)!r}: ptr {ptr} / size {size} do not fit capacity {cap} "
                "(expected 0 <= size <= capacity, and ptr = size until the buffer is full)"
            )
        d, a = mem.state_dim, mem.action_dim
        if compact:
            mem.rows = ChainedRows.from_file(f, d, a, cap, size, ptr, meta.get("side_slots"))
        else:
            mem.rows = Rows.from_file(f, d, a, cap, size)
        mem.size, mem.ptr, mem.rng = size, ptr, rng
        return mem
