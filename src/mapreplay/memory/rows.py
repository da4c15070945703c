"""Where FIFOReplay and ReservoirReplay keep their transitions: row stores that grow by
:data:`base.GROWTH` up to ``capacity``, gather sampled rows into a :class:`Batch`, count their
bytes by part, and turn into (and back from) the arrays of a memory file.

- :class:`Rows`: one row per transition, all five fields (the standard buffer).
- :class:`ChainedRows`: a FIFO ring that stores each state once (``FIFOReplay(compact=True)``).

Both store states, next states and actions in a ``dtype`` (``storage_dtype``: float32, or
float16 for half their bytes); rewards stay float32 and dones as they were. A batch is float32
whatever the storage.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mapreplay.memory.base import (
    FLOAT16_MAX,
    FLOAT32_MAX,
    Batch,
    MemoryFile,
    MemoryFileError,
    capacity_bound,
    first_capacity,
    grown,
    require_values,
)

# rows a store allocates at its first add (fewer if capacity is smaller, or if 1,024 rows would
# take more than base.FIRST_BYTES); an empty store allocates none
INITIAL_ROWS = 1024


def allocated_rows(capacity: int, size: int, row_nbytes: int = 0) -> int:
    """The rows a store of rows of ``row_nbytes`` bytes that has been filled to ``size`` has
    allocated (none while it is empty); a loaded store allocates the same, so ``nbytes`` does
    not change across a save and load, and a file of few rows loads into few rows."""
    if size <= 0:
        return 0
    return min(capacity, grown(min(capacity, first_capacity(INITIAL_ROWS, row_nbytes)), size))


def _grow(arr: np.ndarray, rows: int) -> np.ndarray:
    new = np.zeros((rows, *arr.shape[1:]), arr.dtype)
    new[: len(arr)] = arr
    return new


class Rows:
    """One row per transition: ``states (n, d)``, ``actions (n, A)``, ``next_states (n, d)`` in
    ``dtype``, ``rewards (n, 1)``, ``dones (n, 1)`` float32 (the layout of sfujim/TD3's buffer)."""

    FIELDS = ("states", "actions", "next_states", "rewards", "dones")

    def __init__(
        self, state_dim: int, action_dim: int, capacity: int, size: int = 0, dtype: Any = np.float32
    ):
        self.state_dim, self.action_dim, self.capacity = state_dim, action_dim, capacity
        self.dtype = np.dtype(dtype)
        n = allocated_rows(capacity, size, self.row_nbytes)
        self.states = np.zeros((n, state_dim), self.dtype)
        self.actions = np.zeros((n, action_dim), self.dtype)
        self.next_states = np.zeros((n, state_dim), self.dtype)
        self.rewards = np.zeros((n, 1), np.float32)
        self.dones = np.zeros((n, 1), np.float32)

    def __len__(self) -> int:
        """Allocated rows."""
        return len(self.states)

    def put(
        self, i: int, s: np.ndarray, a: np.ndarray, s2: np.ndarray, r: float, d: float, size: int
    ) -> None:
        """Write row ``i`` (``size``: the rows in use before this write; unused here)."""
        if i >= len(self):
            rows = _more_rows(self.capacity, len(self), i + 1, self.row_nbytes)
            for f in self.FIELDS:
                setattr(self, f, _grow(getattr(self, f), rows))
        self.states[i], self.actions[i], self.next_states[i] = s, a, s2
        self.rewards[i, 0], self.dones[i, 0] = r, d

    def gather(self, idx: np.ndarray) -> Batch:
        f32 = np.float32  # (a no-op for float32 storage: fancy indexing has copied already)
        states, actions = self.states[idx].astype(f32, copy=False), self.actions[idx].astype(f32, copy=False)
        next_states = self.next_states[idx].astype(f32, copy=False)
        return Batch(states, actions, next_states, self.rewards[idx], self.dones[idx])

    @property
    def row_nbytes(self) -> int:
        """Bytes of one row, every field."""
        return (2 * self.state_dim + self.action_dim) * self.dtype.itemsize + 2 * 4

    @classmethod
    def nbytes_at(
        cls, state_dim: int, action_dim: int, capacity: int, size: int, dtype: Any = np.float32
    ) -> int:
        """What :attr:`nbytes` is for a store of ``capacity`` filled to ``size`` rows, read off
        the real allocation: a one-row store's bytes (every field of one row, in its dtype)
        times the rows :func:`allocated_rows` gives (the growth by ``base.GROWTH``)."""
        row = cls(state_dim, action_dim, 1, 1, dtype).nbytes
        return allocated_rows(capacity, size, row) * row

    @classmethod
    def full_nbytes(cls, state_dim: int, action_dim: int, capacity: int, dtype: Any = np.float32) -> int:
        """The bytes of a full store of ``capacity`` rows: the most it ever holds."""
        return cls.nbytes_at(state_dim, action_dim, capacity, capacity, dtype)

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, f).nbytes for f in self.FIELDS)

    def report(self, size: int) -> dict[str, int]:
        """Bytes by part: the ``size`` rows in use, then the allocated rows not in use."""
        d, a, x = self.state_dim, self.action_dim, self.dtype.itemsize
        return {
            "states": size * d * x,
            "actions": size * a * x,
            "next states": size * d * x,
            "rewards": size * 4,
            "dones": size * 4,
            "unused capacity": (len(self) - size) * self.row_nbytes,
        }

    def to_arrays(self, size: int) -> dict[str, np.ndarray]:
        """The rows in use, for a memory file."""
        return {f: getattr(self, f)[:size] for f in self.FIELDS}

    @classmethod
    def from_file(
        cls, f: MemoryFile, state_dim: int, action_dim: int, capacity: int, size: int, dtype: Any = np.float32
    ) -> Rows:
        """The store :meth:`to_arrays` wrote; ``MemoryFileError`` for a wrong shape or dtype
        (checked before anything is read), values add refuses, or dones other than 0 and 1."""
        d, a, dt = state_dim, action_dim, np.dtype(dtype)
        shapes = {"states": (size, d), "actions": (size, a), "next_states": (size, d),
                  "rewards": (size, 1), "dones": (size, 1)}  # fmt: skip
        dtypes = {"states": dt, "actions": dt, "next_states": dt, "rewards": np.float32, "dones": np.float32}
        arrays = f.read(shapes, dtypes)
        for name in ("states", "actions", "next_states", "rewards"):
            require_finite(f.path, name, arrays[name])
        if not np.isin(arrays["dones"], (0.0, 1.0)).all():
            raise MemoryFileError(f"{f.path!r}: array 'dones' must hold 0 or 1 (terminated) in every row")
        rows = cls(d, a, capacity, size, dt)
        for name in cls.FIELDS:
            getattr(rows, name)[:size] = arrays[name]
        return rows


def _more_rows(capacity: int, allocated: int, need: int, row_nbytes: int) -> int:
    """The rows to grow a store of ``allocated`` rows to, to hold ``need``: the first allocation
    for an empty store, else by the growth factor (at most ``capacity``)."""
    if allocated == 0:
        return allocated_rows(capacity, need, row_nbytes)
    return min(capacity, grown(allocated, need))


def require_finite(path: Any, name: str, arr: np.ndarray) -> None:
    """Finite values (float32's or float16's range: every finite one), as add stores them."""
    lim = FLOAT16_MAX if arr.dtype == np.float16 else FLOAT32_MAX
    require_values(path, name, arr, -lim, lim, "must be finite (as add requires)")


class ChainedRows:
    """A FIFO ring that stores each state once: row ``i``'s next state is the state of row
    ``(i + 1) % capacity``, the transition added after it, unless row ``i`` ends a chain.

    A chain ends where the next add does not start from this row's next state (a new episode,
    after a termination or a truncation) or where no next add has come yet (the newest row).
    Those rows, usually one in an episode's length, keep their next state and done flag in a side
    table: ``side_rows`` (the row numbers), ``side_next (m, d)``, ``side_dones`` (uint8). A
    done row always ends a chain (the next add starts a new episode), so the per-row arrays
    are only ``states``, ``actions`` and ``rewards``: no done flag or next-state field per row.

    The side table is sorted by row number, as a gap buffer: ``[0, nf)`` holds the rows of the
    ring's current pass (row numbers up to the newest row), ``[m - nb, m)`` the older rows of the
    previous pass, still alive above the newest. An add pushes the new row at the end of the
    first part and drops the overwritten row from the start of the second, so both are O(1);
    when the write position wraps to row 0 the first part moves to the end (once a pass).
    A sample finds its rows in both parts by binary search.
    """

    INITIAL_SLOTS = 16

    def __init__(
        self, state_dim: int, action_dim: int, capacity: int, size: int = 0, slots: int | None = None,
        dtype: Any = np.float32,
    ):  # fmt: skip
        self.state_dim, self.action_dim, self.capacity = state_dim, action_dim, capacity
        self.dtype = np.dtype(dtype)
        self.index_dtype = np.dtype(np.int32 if capacity <= np.iinfo(np.int32).max else np.int64)
        n = allocated_rows(capacity, size, self.row_nbytes)
        self.states = np.zeros((n, state_dim), self.dtype)
        self.actions = np.zeros((n, action_dim), self.dtype)
        self.rewards = np.zeros((n, 1), np.float32)
        # side entries: none while the ring is empty; then min(capacity, 16), or fewer where 16
        # states would take more than base.FIRST_BYTES
        self.first_slots = min(capacity, first_capacity(self.INITIAL_SLOTS, self._slot_bytes()))
        m = (self.first_slots if size else 0) if slots is None else slots
        self.side_rows = np.zeros(m, self.index_dtype)
        self.side_next = np.zeros((m, state_dim), self.dtype)
        self.side_dones = np.zeros(m, np.uint8)
        self.nf = 0  # side entries of the current pass, at the front
        self.nb = 0  # side entries of the previous pass, at the back

    def __len__(self) -> int:
        """Allocated rows."""
        return len(self.states)

    @property
    def row_nbytes(self) -> int:
        """Bytes of one row of the ring (state, action, reward; no side entry)."""
        return (self.state_dim + self.action_dim) * self.dtype.itemsize + 4

    @property
    def slots(self) -> int:
        """Allocated side-table entries."""
        return len(self.side_rows)

    @property
    def chain_ends(self) -> int:
        """Side-table entries in use."""
        return self.nf + self.nb

    def put(
        self, i: int, s: np.ndarray, a: np.ndarray, s2: np.ndarray, r: float, d: float, size: int
    ) -> None:
        """Write row ``i``, the ring's write position, when ``size`` rows are in use."""
        cap, m = self.capacity, self.slots
        if size and cap > 1:  # the newest row, (i - 1) % cap, is pending at the front's end
            j = self.nf - 1
            # bit for bit: a chained next state is read back from this row's state (both as stored)
            if (
                not self.side_dones[j]
                and self.side_next[j].tobytes() == s.astype(self.dtype, copy=False).tobytes()
            ):
                self.nf -= 1
        if i == 0 and size:  # a new pass: every entry so far is of the previous one
            assert self.nb == 0
            self.side_rows[m - self.nf :] = self.side_rows[: self.nf]
            self.side_next[m - self.nf :] = self.side_next[: self.nf]
            self.side_dones[m - self.nf :] = self.side_dones[: self.nf]
            self.nf, self.nb = 0, self.nf
        if size == cap and self.nb and self.side_rows[m - self.nb] == i:
            self.nb -= 1  # row i, the oldest, is overwritten: its entry goes with it
        if i >= len(self):
            rows = _more_rows(cap, len(self), i + 1, self.row_nbytes)
            self.states, self.actions = _grow(self.states, rows), _grow(self.actions, rows)
            self.rewards = _grow(self.rewards, rows)
        if self.chain_ends == m:
            self._grow_side(self.first_slots if m == 0 else min(cap, grown(m, m + 1)))
        self.states[i], self.actions[i], self.rewards[i, 0] = s, a, r
        j = self.nf
        self.side_rows[j], self.side_next[j], self.side_dones[j] = i, s2, d
        self.nf += 1

    def _grow_side(self, m: int) -> None:
        nf, nb, old = self.nf, self.nb, self.slots
        for name in ("side_rows", "side_next", "side_dones"):
            arr = getattr(self, name)
            new = np.zeros((m, *arr.shape[1:]), arr.dtype)
            new[:nf] = arr[:nf]
            new[m - nb :] = arr[old - nb :]
            setattr(self, name, new)

    def _find(self, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For each row in ``idx``: whether it ends a chain, and its side-table entry."""
        hit = np.zeros(len(idx), bool)
        slot = np.zeros(len(idx), np.intp)
        m = self.slots
        for lo, n in ((0, self.nf), (m - self.nb, self.nb)):
            if n == 0:
                continue
            part = self.side_rows[lo : lo + n]
            pos = np.minimum(np.searchsorted(part, idx), n - 1)
            found = part[pos] == idx
            hit |= found
            slot[found] = lo + pos[found]
        return hit, slot

    def gather(self, idx: np.ndarray) -> Batch:
        hit, slot = self._find(idx)
        succ = np.where(hit, 0, (idx + 1) % self.capacity)  # row 0 is a stand-in for chain ends
        next_states = self.states[succ].astype(np.float32, copy=False)
        next_states[hit] = self.side_next[slot[hit]]
        dones = np.zeros((len(idx), 1), np.float32)
        dones[hit, 0] = self.side_dones[slot[hit]]
        f32 = np.float32
        return Batch(self.states[idx].astype(f32, copy=False), self.actions[idx].astype(f32, copy=False),
                     next_states, self.rewards[idx], dones)  # fmt: skip

    @classmethod
    def full_nbytes(cls, state_dim: int, action_dim: int, capacity: int, dtype: Any = np.float32) -> int:
        """The most a ring of ``capacity`` rows ever holds: every row allocated, and a side table
        of one entry a row (every row a chain end: episodes of one step). A byte budget counts
        it at that size, so that ``nbytes`` stays within it whatever the episodes."""
        one = cls(state_dim, action_dim, 1, 1, 1, dtype)
        row = one.states.nbytes + one.actions.nbytes + one.rewards.nbytes
        return allocated_rows(capacity, capacity) * row + capacity * one._slot_bytes()

    @property
    def nbytes(self) -> int:
        arrays = (self.states, self.actions, self.rewards, self.side_rows, self.side_next, self.side_dones)
        return sum(x.nbytes for x in arrays)

    def _slot_bytes(self) -> int:
        return self.state_dim * self.dtype.itemsize + self.index_dtype.itemsize + 1

    def report(self, size: int) -> dict[str, int]:
        """Bytes by part: per-row fields of the ``size`` rows in use, side-table entries in use,
        then the rows and side-table entries allocated but not in use."""
        d, a, k, x = self.state_dim, self.action_dim, self.chain_ends, self.dtype.itemsize
        return {
            "states": size * d * x,
            "actions": size * a * x,
            "next states": k * d * x,
            "rewards": size * 4,
            "dones": k * 1,
            "next-state index": k * self.index_dtype.itemsize,
            "unused capacity": (len(self) - size) * ((d + a) * x + 4) + (self.slots - k) * self._slot_bytes(),
        }

    def to_arrays(self, size: int) -> dict[str, np.ndarray]:
        """The rows in use and the side table in row order (front, then back), for a file."""
        m, nf, nb = self.slots, self.nf, self.nb
        return {
            "states": self.states[:size],
            "actions": self.actions[:size],
            "rewards": self.rewards[:size],
            "side_rows": np.concatenate([self.side_rows[:nf], self.side_rows[m - nb :]]).astype(np.int64),
            "side_next_states": np.concatenate([self.side_next[:nf], self.side_next[m - nb :]]),
            "side_dones": np.concatenate([self.side_dones[:nf], self.side_dones[m - nb :]]),
        }

    @classmethod
    def from_file(
        cls, f: MemoryFile, state_dim: int, action_dim: int, capacity: int, size: int, ptr: int, slots: Any,
        dtype: Any = np.float32,
    ) -> ChainedRows:  # fmt: skip
        """The store :meth:`to_arrays` wrote, with ``slots`` side entries allocated;
        ``MemoryFileError`` for a wrong shape or dtype (checked before anything is read), values
        add refuses, or a side table that does not fit."""
        d, a, path = state_dim, action_dim, f.path
        f.require({"side_rows": (None,)})
        k = f.declared["side_rows"].shape[0]
        shapes = {"states": (size, d), "actions": (size, a), "rewards": (size, 1), "side_rows": (k,),
                  "side_next_states": (k, d), "side_dones": (k,)}  # fmt: skip
        dt = np.dtype(dtype)
        dtypes = {"states": dt, "actions": dt, "rewards": np.float32,
                  "side_rows": np.int64, "side_next_states": dt, "side_dones": np.uint8}  # fmt: skip
        # side entries: none while empty, then from the first allocation, grown (up to capacity)
        # when every entry is in use, and in use are at most the rows in use: at most
        # capacity_bound(first, size). Versions before 0.2 began with min(capacity, 16) whatever
        # the states' size, and allocated them empty too: such a claim loads, lowered to this bound
        first = cls(d, a, capacity, 0, 0, dtype).first_slots
        bound = min(capacity, capacity_bound(first, size)) if size else 0
        older = min(capacity, capacity_bound(min(capacity, cls.INITIAL_SLOTS), size))
        low, high = (max(k, 1) if size else 0), max(bound, older)
        if isinstance(slots, bool) or not isinstance(slots, int) or not low <= slots <= high:
            raise MemoryFileError(f"{path!r}: inconsistent index arrays of a compact FIFO: side_slots "
                                  f"{slots!r} is not between {low} (side_rows' length) and {high} "
                                  f"(what the growth policy gives {size} rows)")  # fmt: skip
        slots = min(slots, bound)
        f.require(shapes, dtypes)
        arrays = f.read(shapes, dtypes)
        for name in ("states", "actions", "rewards", "side_next_states"):
            require_finite(path, name, arrays[name])
        rows_at, dones = arrays["side_rows"], arrays["side_dones"]
        newest = (ptr - 1) % capacity
        problem = None
        if k and ((rows_at < 0).any() or (rows_at >= size).any() or (np.diff(rows_at) <= 0).any()):
            problem = f"side_rows must be distinct rows in [0, {size}) in increasing order"
        elif size and newest not in rows_at:
            problem = f"the newest row {newest} has no entry in side_rows (its next state is lost)"
        elif not np.isin(dones, (0, 1)).all():
            problem = "side_dones must be 0 or 1"
        if problem:
            raise MemoryFileError(f"{path!r}: inconsistent index arrays of a compact FIFO: {problem}")
        rows = cls(d, a, capacity, size, slots, dt)
        rows.states[:size], rows.actions[:size], rows.rewards[:size] = (
            arrays["states"], arrays["actions"], arrays["rewards"])  # fmt: skip
        nf = int(np.searchsorted(rows_at, newest, side="right")) if size else 0
        nb = k - nf
        for name, src in (("side_rows", rows_at), ("side_next", arrays["side_next_states"]),
                          ("side_dones", dones)):  # fmt: skip
            dst = getattr(rows, name)
            dst[:nf] = src[:nf]
            dst[slots - nb :] = src[nf:]
        rows.nf, rows.nb = nf, nb
        return rows
