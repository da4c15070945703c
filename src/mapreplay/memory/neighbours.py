"""Undirected neighbourhood edges of the map, with ages (GWR; Parisi et al. 2017).

One record per edge: its two endpoints ``ends[e]``, its ``age[e]``, and ``nxt[e]``, the next
record in each endpoint's list (``nxt[e, k]`` continues the list of ``ends[e, k]``). Each node
keeps only the head of its list. A node has a handful of neighbours, so walking its list costs
less than the numpy calls a slab would need, and a record costs 20 bytes with no slack: freed
records are reused (their free list runs through ``nxt[:, 0]``).
"""

from __future__ import annotations

import numpy as np

from mapreplay.memory.base import grown

_RECORD_NBYTES = 2 * 4 + 2 * 4 + 4  # ends, nxt, age


class NeighbourEdges:
    def __init__(self, node_capacity: int = 16, edge_capacity: int = 16):
        self.head = np.full(node_capacity, -1, np.int32)  # first record of each node's list
        self.ends = np.zeros((edge_capacity, 2), np.int32)
        self.nxt = np.full((edge_capacity, 2), -1, np.int32)
        self.age = np.zeros(edge_capacity, np.int32)
        self.used = 0  # records handed out so far (live or free)
        self.free = -1  # first free record
        self.n_free = 0
        self.count = 0  # live edges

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
        """The ids of ``i``'s neighbours (a new array)."""
        ends = self.ends
        return np.array([int(ends[e, 1 - k]) for e, k in self._records(i)], np.int64)

    def degree(self, i: int) -> int:
        return len(self._records(i))

    def _find(self, i: int, j: int) -> int:
        ends = self.ends
        for e, k in self._records(i):
            if ends[e, 1 - k] == j:
                return e
        return -1

    # -- updates -----------------------------------------------------------------------------
    def connect(self, i: int, j: int) -> None:
        """Create the edge ``i - j`` at age 0, or reset its age to 0 if it exists."""
        e = self._find(i, j)
        if e >= 0:
            self.age[e] = 0
            return
        e = self._new_record()
        self.ends[e] = i, j
        self.nxt[e] = self.head[i], self.head[j]
        self.head[i] = self.head[j] = e
        self.age[e] = 0
        self.count += 1

    def disconnect(self, i: int, j: int) -> bool:
        """Remove the edge ``i - j``; False if there was none."""
        e = self._find(i, j)
        if e < 0:
            return False
        self._unlink(e)
        return True

    def disconnect_all(self, i: int) -> int:
        """Remove every edge of ``i``; returns how many there were."""
        records = self._records(i)
        for e, _ in records:
            self._unlink(e)
        return len(records)

    def age_and_prune(self, i: int, max_age: int) -> list[int]:
        """Age every edge of ``i`` by one and remove those older than ``max_age``; returns the
        other endpoints of the removed edges."""
        partners = []
        age, ends = self.age, self.ends
        for e, k in self._records(i):
            age[e] += 1
            if age[e] > max_age:
                partners.append(int(ends[e, 1 - k]))
                self._unlink(e)
        return partners

    def move_node(self, old: int, new: int) -> None:
        """Node ``old`` becomes node ``new`` (which must have no edges)."""
        for e, k in self._records(old):
            self.ends[e, k] = new
        self.head[new] = self.head[old]
        self.head[old] = -1

    def _unlink(self, e: int) -> None:
        for k in (0, 1):  # take e out of both endpoints' lists
            node = int(self.ends[e, k])
            prev, cur = -1, int(self.head[node])
            while cur != e:
                prev, cur = cur, int(self.nxt[cur, 0 if self.ends[cur, 0] == node else 1])
            after = self.nxt[e, k]
            if prev < 0:
                self.head[node] = after
            else:
                self.nxt[prev, 0 if self.ends[prev, 0] == node else 1] = after
        self.nxt[e] = self.free, -1
        self.ends[e] = -1
        self.free = e
        self.n_free += 1
        self.count -= 1

    def _new_record(self) -> int:
        if self.free >= 0:
            e = self.free
            self.free = int(self.nxt[e, 0])
            self.n_free -= 1
            return e
        if self.used == len(self.age):
            cap = grown(len(self.age), self.used + 1)
            for name, fill in (("ends", 0), ("nxt", -1), ("age", 0)):
                old = getattr(self, name)
                new = np.full((cap, *old.shape[1:]), fill, old.dtype)
                new[: self.used] = old[: self.used]
                setattr(self, name, new)
        self.used += 1
        return self.used - 1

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
        self.used, self.free, self.n_free = used, free, n_free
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
        self.count = len(live)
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
