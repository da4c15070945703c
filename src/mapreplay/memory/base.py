"""What every replay memory shares: the batch type, the protocol the agent sees and the growth
policy. The input checks (:mod:`mapreplay.memory.checks`) and the file format
(:mod:`mapreplay.memory.npz`) are re-exported here, where older imports name them."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from mapreplay.memory.checks import (  # noqa: F401  (re-exported: older imports name them here)
    FLOAT16_MAX,
    FLOAT32_MAX,
    MAX_BATCH,
    MAX_CHAIN,
    MAX_DIM,
    check_batch_size,
    check_capacity,
    check_chain,
    check_dim,
    check_done,
    check_reward,
    check_scalar,
    check_vector,
    is_integer,
)
from mapreplay.memory.npz import (  # noqa: F401  (re-exported: older imports name them here)
    BIT_GENERATORS,
    MAX_HEADER_CHARS,
    Declared,
    MemoryFile,
    MemoryFileError,
    header_int,
    load_npz_header,
    open_npz,
    require_arrays,
    require_dtypes,
    require_values,
    rng_from_json,
    rng_state_json,
    save_npz_atomic,
)

if TYPE_CHECKING:  # torch is only needed by callers of Batch.to_torch
    import torch


class Batch(NamedTuple):
    """A sampled mini-batch, all ``float32``: states ``(B, d)``, actions ``(B, A)``,
    next_states ``(B, d)``, rewards ``(B, 1)``, dones ``(B, 1)``."""

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray

    def to_torch(self, device: str | torch.device = "cpu") -> tuple[torch.Tensor, ...]:
        """The same five arrays as torch tensors on ``device`` (zero-copy on the CPU)."""
        import torch

        return tuple(torch.as_tensor(a, device=device) for a in self)


@runtime_checkable
class ReplayMemory(Protocol):
    """All an agent or a training loop needs from a memory."""

    state_dim: int
    action_dim: int

    def add(self, state: Any, action: Any, next_state: Any, reward: float, done: float) -> None: ...

    def end_chain(self, chain: int = 0) -> None:
        """The episode of ``chain`` ended (a truncation, say): its next state starts a new one."""

    def sample(self, batch_size: int) -> Batch: ...

    def __len__(self) -> int: ...

    @property
    def nbytes(self) -> int: ...

    def save(self, path: str | os.PathLike[str]) -> None: ...


# ---------------------------------------------------------------------------------------------
# growth: every array that grows (node tables, edge arenas, FIFO rows) grows by this factor

GROWTH = 1.25  # right after a grow 1/5 of the array is unused, about 1/10 on average (doubling: 1/4)


def grown(capacity: int, need: int) -> int:
    """The capacity to grow an array of ``capacity`` items to so that it holds ``need``:
    ``capacity`` times :data:`GROWTH` (at least one more) until it is enough. Appends stay
    amortised O(1): each grow copies the array, and the next one is a fixed fraction away."""
    new = max(int(capacity), 1)
    while new < need:
        new = max(new + 1, int(new * GROWTH))
    return new


# the most bytes an array allocates before its contents call for more: a new store's first rows,
# a new map's first nodes and cells. So a memory of large vectors (d = 65,536: 256 KiB a state)
# starts with one row or two nodes, not 1,024 rows (805 MB), and a file of few rows loads in
# about the bytes it holds (a load stays within 3x the file plus 256 KiB). Every memory of the
# project's tasks (rows below 192 bytes, nodes below 3 KiB) starts as it always did.
FIRST_BYTES = 192 * 1024


def first_capacity(default: int, item_nbytes: int, least: int = 1) -> int:
    """The items an array first allocates: ``default``, or fewer where that many would take more
    than :data:`FIRST_BYTES` (``item_nbytes`` each), but at least ``least``."""
    return max(least, min(default, FIRST_BYTES // max(int(item_nbytes), 1)))


def capacity_bound(first: int, need: int) -> int:
    """The largest capacity that :func:`grown` can have given an array that started with
    ``first`` items and has had to hold at most ``need``: an array that never grew keeps
    ``first``; a grow stops at the first value >= the need of that moment, and the value before
    it was below that need, so it is at most ``max(need, int(need * GROWTH))``. ``load`` refuses
    (or, where a memory can shrink, lowers) capacities above this."""
    return max(first, need, int(need * GROWTH))


def check_format_version(path: Any, meta: dict[str, Any], kind: str, current: int) -> int:
    """The file's format version, if this code reads it (1 to ``current``); else
    ``MemoryFileError`` naming both versions."""
    version = meta.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= current:
        raise MemoryFileError(
            f"{str(path)!r} is a {kind} file of format version {version!r}; this version of "
            f"mapreplay reads format versions 1 to {current} (a newer mapreplay wrote it?)"
        )
    return version
