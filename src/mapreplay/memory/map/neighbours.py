"""Undirected neighbourhood edges of the map, with ages (GWR; Parisi et al. 2017).

One record per edge: its two endpoints ``ends[e]``, its ``age[e]``, and ``nxt[e]``, the next
record in each endpoint's list (``nxt[e, k]`` continues the list of ``ends[e, k]``). Each node
keeps only the head of its list. A node has a handful of neighbours, so walking its list costs
less than the numpy calls a slab would need, and a record costs 20 bytes with no slack: freed
records are reused (their free list runs through ``nxt[:, 0]``).

The updates on the hot path (connect, disconnect, ageing) are compiled (numba): each touches a
few scalars, which numpy indexing makes cost a microsecond apiece from Python. The counters
``used, free, n_free, count`` live in one int64 array, ``meta``, so the kernels update them.
"""

from __future__ import annotations

import numba
import numpy as np

from mapreplay.memory.base import grown

_RECORD_NBYTES = 2 * 4 + 2 * 4 + 4  # ends, nxt, age
_USED, _FREE, _N_FREE, _COUNT = 0, 1, 2, 3  # meta's entries


@numba.njit(cache=True)
def find_edge(head, ends, nxt, i, j):
    """The record of the edge ``i - j``, or -1."""
    e = head[i]
    while e >= 0:
        k = 0 if ends[e, 0] == i else 1
        if ends[e, 1 - k] == j:
            return e
        e = nxt[e, k]
    return -1


@numba.njit(cache=True)
def unlink_edge(head, ends, nxt, meta, e):
    for k in range(2):  # take e out of both endpoints' lists
        node = ends[e, k]
        prev, cur = -1, head[node]
        while cur != e:
            prev, cur = cur, nxt[cur, 0 if ends[cur, 0] == node else 1]
        after = nxt[e, k]
        if prev < 0:
            head[node] = after
        else:
            nxt[prev, 0 if ends[prev, 0] == node else 1] = after
    nxt[e, 0], nxt[e, 1] = meta[_FREE], -1
    ends[e, 0], ends[e, 1] = -1, -1
    meta[_FREE] = e
    meta[_N_FREE] += 1
    meta[_COUNT] -= 1


@numba.njit(cache=True)
def connect_edge(head, ends, nxt, age, meta, i, j):
    """Create ``i - j`` at age 0 or reset its age; the caller made room for one record."""
    e = find_edge(head, ends, nxt, i, j)
    if e >= 0:
        age[e] = 0
        return
    if meta[_FREE] >= 0:
        e = meta[_FREE]
        meta[_FREE] = nxt[e, 0]
        meta[_N_FREE] -= 1
    else:
        e = meta[_USED]
        meta[_USED] += 1
    ends[e, 0], ends[e, 1] = i, j
    nxt[e, 0], nxt[e, 1] = head[i], head[j]
    head[i] = e
    head[j] = e
    age[e] = 0
    meta[_COUNT] += 1


@numba.njit(cache=True)
def age_and_prune_edges(head, ends, nxt, age, meta, i, max_age, out):
    """Age ``i``'s edges by one, unlink those older than ``max_age`` (in list order); their other
    endpoints go to ``out`` (as long as ``i``'s degree); returns how many."""
    m = 0
    e = head[i]
    while e >= 0:
        k = 0 if ends[e, 0] == i else 1
        after = nxt[e, k]
        age[e] += 1
        if age[e] > max_age:
            out[m] = ends[e, 1 - k]
            m += 1
            unlink_edge(head, ends, nxt, meta, e)
        e = after
    return m


@numba.njit(cache=True)
def list_neighbours(head, ends, nxt, i, out):
    m = 0
    e = head[i]
    while e >= 0:
        k = 0 if ends[e, 0] == i else 1
        if m == len(out):
            return -1  # out too short: the caller asks again with more room
        out[m] = ends[e, 1 - k]
        m += 1
        e = nxt[e, k]
    return m


@numba.njit(cache=True)
def drop_oldest_edge(head, ends, nxt, age, meta):
    """Unlink the live edge of the greatest age (of those, the lowest record)."""
    e, oldest = 0, -1
    for r in range(meta[_USED]):
        a = age[r] if ends[r, 0] >= 0 else -1
        if a > oldest:
            e, oldest = r, a
    unlink_edge(head, ends, nxt, meta, e)


@numba.njit(cache=True)
def room_for_edge(head, ends, nxt, age, meta, max_records, i, j, dry):
    """What :meth:`NeighbourEdges.connect` does before it connects ``i - j``: False where the
    records must grow (the caller grows them), else True, having dropped the oldest edge where a
    map of ``max_records`` (-1: none) needs room (unless ``dry``: then nothing changes)."""
    if meta[_FREE] >= 0 or meta[_USED] < len(age):
        return True
    if max_records < 0 or len(age) < max_records:
        return False
    if not dry and find_edge(head, ends, nxt, i, j) < 0:
        drop_oldest_edge(head, ends, nxt, age, meta)
    return True


@numba.njit(cache=True)
def unlink_all(head, ends, nxt, meta, i):
    """Remove every edge of ``i`` (in list order); returns how many there were."""
    m = 0
    while head[i] >= 0:  # the first record of i's list is always the next one in its order
        unlink_edge(head, ends, nxt, meta, head[i])
        m += 1
    return m


class NeighbourEdges:
    def __init__(self, node_capacity: int = 16, edge_capacity: int = 16):
        self.head = np.full(node_capacity, -1, np.int32)  # first record of each node's list
        self.ends = np.zeros((edge_capacity, 2), np.int32)
        self.nxt = np.full((edge_capacity, 2), -1, np.int32)
        self.age = np.zeros(edge_capacity, np.int32)
        # used: records handed out so far (live or free); free: the first free record;
        # n_free: free records; count: live edges
        self.meta = np.array([0, -1, 0, 0], np.int64)
        self._buf = np.empty(16, np.int64)  # neighbour ids handed back by the kernels
        # None: the records grow as needed; a number: they never grow past it, and a new edge
        # when all are live first drops the oldest (a map with a fixed byte budget: reserve())
        self.max_records: int | None = None

    used = property(lambda self: int(self.meta[_USED]))
    free = property(lambda self: int(self.meta[_FREE]))
    n_free = property(lambda self: int(self.meta[_N_FREE]))
    count = property(lambda self: int(self.meta[_COUNT]))

    # -- sizes -------------------------------------------------------------------------------
    @property
    def nbytes(self) -> int:
        return self.head.nbytes + self.ends.nbytes + self.nxt.nbytes + self.age.nbytes

    def used_nbytes(self, n: int) -> int:
        """Bytes that hold something: ``n`` list heads and the live records."""
        return n * self.head.itemsize + self.count * _RECORD_NBYTES

    def grow_nodes(self, capacity: int) -> None:
        old = len(self.head)
        if capacity > old:
            head = np.full(capacity, -1, np.int32)
            head[:old] = self.head
            self.head = head

    # -- queries -----------------------------------------------------------------------------
    def _records(self, i: int) -> list[tuple[int, int]]:
        """``(record, which end is i)`` for every edge of ``i``, in list order."""
        out = []
        e = int(self.head[i])
        ends, nxt = self.ends, self.nxt
        while e >= 0:
            k = 0 if ends[e, 0] == i else 1
            out.append((e, k))
            e = int(nxt[e, k])
        return out

    def neighbours(self, i: int) -> np.ndarray:
        """The ids of ``i``'s neighbours, in list order (a new array)."""
        while (m := list_neighbours(self.head, self.ends, self.nxt, i, self._buf)) < 0:
            self._buf = np.empty(2 * len(self._buf), np.int64)
        return self._buf[:m].copy()

    def degree(self, i: int) -> int:
        return len(self._records(i))

    def _find(self, i: int, j: int) -> int:
        return int(find_edge(self.head, self.ends, self.nxt, i, j))

    # -- updates -----------------------------------------------------------------------------
    def connect(self, i: int, j: int) -> None:
        """Create the edge ``i - j`` at age 0, or reset its age to 0 if it exists. At
        :attr:`max_records` live edges, a new one first takes the place of the oldest."""
        if self.meta[_FREE] < 0 and self.meta[_USED] == len(self.age):
            if self.max_records is None or len(self.age) < self.max_records:
                self._grow_records()
            elif self._find(i, j) < 0:
                self._drop_oldest()
        connect_edge(self.head, self.ends, self.nxt, self.age, self.meta, i, j)

    def _drop_oldest(self) -> None:
        """Unlink the live edge of the greatest age (of those, the lowest record)."""
        drop_oldest_edge(self.head, self.ends, self.nxt, self.age, self.meta)

    def reserve_records(self, capacity: int) -> None:
        """Allocate exactly ``capacity`` records (at least those handed out) and never grow past."""
        if capacity < self.used:
            raise ValueError(f"cannot reserve {capacity} edge records: {self.used} are in use")
        if capacity != len(self.age):
            self._grow_records(capacity)
        self.max_records = capacity

    def disconnect(self, i: int, j: int) -> bool:
        """Remove the edge ``i - j``; False if there was none."""
        e = find_edge(self.head, self.ends, self.nxt, i, j)
        if e < 0:
            return False
        unlink_edge(self.head, self.ends, self.nxt, self.meta, e)
        return True

    def disconnect_all(self, i: int) -> int:
        """Remove every edge of ``i``; returns how many there were."""
        return int(unlink_all(self.head, self.ends, self.nxt, self.meta, i))

    def age_and_prune(self, i: int, max_age: int) -> list[int]:
        """Age every edge of ``i`` by one and remove those older than ``max_age``; returns the
        other endpoints of the removed edges."""
        out = self._buf
        while True:  # out must hold i's degree; ask again with more room if it might not
            m = list_neighbours(self.head, self.ends, self.nxt, i, out)
            if m >= 0:
                break
            out = self._buf = np.empty(2 * len(out), np.int64)
        m = age_and_prune_edges(self.head, self.ends, self.nxt, self.age, self.meta, i, max_age, out)
        return out[:m].tolist()

    def move_node(self, old: int, new: int) -> None:
        """Node ``old`` becomes node ``new`` (which must have no edges)."""
        for e, k in self._records(old):
            self.ends[e, k] = new
        self.head[new] = self.head[old]
        self.head[old] = -1

    def _grow_records(self, cap: int | None = None) -> None:
        cap = grown(len(self.age), self.used + 1) if cap is None else cap
        for name, fill in (("ends", 0), ("nxt", -1), ("age", 0)):
            old = getattr(self, name)
            new = np.full((cap, *old.shape[1:]), fill, old.dtype)
            new[: self.used] = old[: self.used]
            setattr(self, name, new)

    # -- persistence -------------------------------------------------------------------------
    def state(self, n: int) -> dict[str, np.ndarray]:
        return {
            "nb_head": self.head[:n].copy(),
            "nb_ends": self.ends[: self.used].copy(),
            "nb_next": self.nxt[: self.used].copy(),
            "nb_age": self.age[: self.used].copy(),
            "nb_meta": np.array([len(self.age), self.free, self.n_free], np.int64),
        }

    def restore(self, arrays: dict[str, np.ndarray], n: int, node_capacity: int) -> None:
        """Inverse of :meth:`state`; ``ValueError`` unless every list is well formed."""
        head, ends, nxt, age = (arrays[k] for k in ("nb_head", "nb_ends", "nb_next", "nb_age"))
        cap, free, n_free = (int(v) for v in arrays["nb_meta"])
        used = len(age)
        if head.shape != (n,) or ends.shape != (used, 2) or nxt.shape != (used, 2):
            raise ValueError("neighbourhood edge tables have inconsistent shapes")
        for name, arr in (("nb_head", head), ("nb_ends", ends), ("nb_next", nxt), ("nb_age", age)):
            if arr.dtype != np.int32:
                raise ValueError(f"array {name!r} has dtype {arr.dtype}, expected int32")
        if not used <= cap < 2**31 or not -1 <= free < used or not 0 <= n_free <= used:
            raise ValueError("neighbourhood edge capacities do not fit their contents")
        self.head = np.full(node_capacity, -1, np.int32)
        self.head[:n] = head
        self.ends = np.zeros((cap, 2), np.int32)
        self.nxt = np.full((cap, 2), -1, np.int32)
        self.age = np.zeros(cap, np.int32)
        self.ends[:used], self.nxt[:used], self.age[:used] = ends, nxt, age
        self.meta[:] = used, free, n_free, 0  # count: by _check
        self._check(n)

    def live_records(self, n: int) -> np.ndarray:
        """The records of live edges (those in the first ``n`` nodes' lists), ascending."""
        return self._check(n)

    def _check(self, n: int) -> np.ndarray:
        """Every list ends, visits only records naming its node, and every live record sits in
        both of its endpoints' lists exactly once; the free list holds the rest. Returns the
        live records."""
        seen = np.zeros(self.used, np.int64)
        steps = 0
        for i in range(n):
            e = int(self.head[i])
            while e >= 0:
                steps += 1
                if e >= self.used or steps > 2 * self.used or i not in self.ends[e]:
                    raise ValueError(f"the neighbour list of node {i} is broken")
                seen[e] += 1
                e = int(self.nxt[e, 0 if self.ends[e, 0] == i else 1])
        live = np.flatnonzero(seen)
        ends = self.ends[live]
        if (seen[live] != 2).any() or (ends >= n).any() or (ends[:, 0] == ends[:, 1]).any():
            raise ValueError("neighbourhood edges do not join two distinct existing nodes")
        e, free = self.free, 0
        while e >= 0:
            if e >= self.used or seen[e] or free > self.used:
                raise ValueError("the free list of neighbourhood edges is broken")
            seen[e] = -1
            free += 1
            e = int(self.nxt[e, 0])
        if free != self.n_free or len(live) + free != self.used:
            raise ValueError("neighbourhood edge records are neither live nor free")
        self.meta[_COUNT] = len(live)
        return live

    @classmethod
    def from_pairs(cls, pairs: list[tuple[int, int, int]], n: int, node_capacity: int) -> NeighbourEdges:
        """Edges ``(i, j, age)``, as a format-1 file lists them (its migration)."""
        nb = cls(node_capacity, max(16, len(pairs)))
        for i, j, a in pairs:
            if not (0 <= i < n and 0 <= j < n and i != j):
                raise ValueError(f"a neighbourhood edge {i} - {j} joins nodes that do not exist")
            nb.connect(i, j)
            nb.age[nb._find(i, j)] = a
        return nb
