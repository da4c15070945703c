"""Reservoir replay: a uniform random subset of every transition seen, kept by Vitter's
Algorithm R, the "distribution matching" memory of Isele & Cosgun (AAAI 2018).

The first ``capacity`` transitions are kept; transition ``t >= capacity`` (counting from 0) draws
``j`` uniformly from ``[0, t]`` and replaces row ``j`` if ``j < capacity``, else is dropped. So
after ``n`` transitions each of them is in the memory with probability ``capacity / n``."""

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
from mapreplay.memory.rows import Rows

FORMAT_VERSION = 2  # the FIFO's version when the reservoir came; there is no version 1


class ReservoirReplay:
    """Uniform replay over a uniform random ``capacity``-subset of all transitions seen."""

    KIND = "mapreplay.ReservoirReplay"

    def __init__(self, state_dim: int, action_dim: int, capacity: int, seed: int | None = 0):
        self.state_dim = check_dim("state_dim", state_dim)
        self.action_dim = check_dim("action_dim", action_dim)
        self.capacity = check_capacity(capacity)
        self.rng = np.random.default_rng(seed)  # the replacement draws and the sampling
        self.seen = 0  # transitions added so far, kept or not
        self.rows = Rows(self.state_dim, self.action_dim, self.capacity)

    def add(self, state: Any, action: Any, next_state: Any, reward: float, done: float) -> None:
        """Offer one transition; ``done`` is ``terminated`` (bootstrapping stops)."""
        s = check_vector("state", state, self.state_dim)
        a = check_vector("action", action, self.action_dim)
        s2 = check_vector("next_state", next_state, self.state_dim)
        r = check_reward(reward)
        d = 1.0 if check_done(done) else 0.0
        t = self.seen
        if t < self.capacity:
            i = t
        else:
            i = int(self.rng.integers(0, t + 1))  # Algorithm R: keep with probability capacity/(t+1)
        if i < self.capacity:
            self.rows.put(i, s, a, s2, r, d, len(self))
        self.seen = t + 1

    def end_chain(self, chain: int = 0) -> None:
        """An episode ended (the loop says so to every memory): rows keep no chain, so nothing
        changes; ``chain`` is checked as the map checks it."""
        check_chain(chain)

    def sample(self, batch_size: int) -> Batch:
        """``batch_size`` rows drawn uniformly with replacement."""
        batch_size = check_batch_size(batch_size)
        if len(self) == 0:
            raise ValueError("cannot sample from an empty ReservoirReplay: add at least one transition first")
        return self.rows.gather(self.rng.integers(0, len(self), size=batch_size))

    def __len__(self) -> int:
        return min(self.seen, self.capacity)

    @classmethod
    def rows_for_bytes(cls, state_dim: int, action_dim: int, nbytes: int) -> int:
        """The capacity whose buffer, holding that many rows, has an ``nbytes`` as close as
        possible to ``nbytes`` without exceeding it (``capacity = "match-bytes:..."`` in a
        sweep)."""
        return Rows.rows_for_bytes(check_dim("state_dim", state_dim), check_dim("action_dim", action_dim),
                                   nbytes)  # fmt: skip

    @property
    def nbytes(self) -> int:
        """Bytes held by the memory's arrays (allocated rows, used or not)."""
        return self.rows.nbytes

    def memory_report(self) -> dict[str, int]:
        """``nbytes`` by part: each field of the rows in use, then ``"unused capacity"``."""
        return self.rows.report(len(self))

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the rows in use, the count of transitions seen and the generator state."""
        meta = {
            "kind": self.KIND,
            "version": FORMAT_VERSION,
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "capacity": self.capacity,
            "seen": self.seen,
            "size": len(self),
            "rng": rng_state_json(self.rng),
        }
        save_npz_atomic(path, meta, self.rows.to_arrays(len(self)))

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> ReservoirReplay:
        """A memory saved by :meth:`save`, continuing exactly where it was."""
        with open_npz(path, cls.KIND) as f:
            return cls._load(path, f)

    @classmethod
    def _load(cls, path: Any, f: Any) -> ReservoirReplay:
        meta = f.meta
        version = check_format_version(path, meta, cls.KIND, FORMAT_VERSION)
        if version != FORMAT_VERSION:
            raise MemoryFileError(
                f"{str(path)!r} claims ReservoirReplay format version {version}; only version "
                f"{FORMAT_VERSION} exists"
            )
        try:
            mem = cls(meta.get("state_dim"), meta.get("action_dim"), meta.get("capacity"))
            seen, size = meta.get("seen"), meta.get("size")
            if not all(isinstance(x, int) and not isinstance(x, bool) for x in (seen, size)):
                raise ValueError(f"seen and size must be integers, not {seen!r} and {size!r}")
            rng = rng_from_json(meta.get("rng"))
        except (KeyError, TypeError, ValueError) as exc:
            raise MemoryFileError(f"{str(path)!r} has an invalid ReservoirReplay header ({exc})") from exc
        if not 0 <= seen < 2**62 or size != min(seen, mem.capacity):
            raise MemoryFileError(
                f"{str(path)!r}: size {size} does not fit {seen} transitions seen and capacity "
                f"{mem.capacity} (expected size = min(seen, capacity), seen below 2**62)"
            )
        mem.rows = Rows.from_file(f, mem.state_dim, mem.action_dim, mem.capacity, size)
        mem.seen, mem.rng = seen, rng
        return mem
