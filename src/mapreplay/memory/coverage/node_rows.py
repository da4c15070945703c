"""Which rows each node of the coverage memory's map holds: one permutation of the rows in use,
grouped by node, the groups in node order.

``order[start[j] : start[j] + count[j]]`` are node ``j``'s rows. So a uniformly random row of a
node is one draw, and moving one row from node ``a`` to node ``b`` shifts each group between them
by one place (one member moved per group: O(|a - b|), compiled). Removing a node (its rows to
another, the last node taking its index, as the map does) rotates two stretches of ``order``
(O(rows), memmoves): it happens only when the map makes room for a new node. 4 bytes a row and 8 a
node.
"""

from __future__ import annotations

import numba
import numpy as np

from mapreplay.memory.rows import allocated_rows


@numba.njit(cache=True)
def _append(order, start, count, n_nodes, row, b):
    """Row ``row`` (a new one, at the end of ``order``) joins node ``b``: every group after
    ``b`` moves its first member to its end, which opens a place at the end of ``b``'s group."""
    for k in range(n_nodes - 1, b, -1):
        if count[k]:
            order[start[k] + count[k]] = order[start[k]]
        start[k] += 1
    order[start[b] + count[b]] = row
    count[b] += 1


@numba.njit(cache=True)
def _move(order, start, count, p, a, b):
    """The row at place ``p`` (in node ``a``'s group) joins node ``b``'s group."""
    if a == b:
        return
    row = order[p]
    if a < b:  # the hole moves up: each group between shifts down by one (its last member)
        hole = start[a] + count[a] - 1
        order[p] = order[hole]
        count[a] -= 1
        for k in range(a + 1, b):
            if count[k]:
                order[hole] = order[start[k] + count[k] - 1]
            start[k] -= 1
            hole = start[k] + count[k]
        start[b] -= 1
        order[start[b]] = row
    else:  # the hole moves down: each group between shifts up by one (its first member)
        hole = start[a]
        order[p] = order[hole]
        start[a] += 1
        count[a] -= 1
        for k in range(a - 1, b, -1):
            if count[k]:
                order[hole] = order[start[k]]
            start[k] += 1
            hole = start[k] - 1
        order[start[b] + count[b]] = row
    count[b] += 1


class NodeRows:
    """The rows of each node: ``order`` (a row per place, grown with the rows like their store),
    ``start`` and ``count`` (a node each, for up to ``node_capacity`` nodes)."""

    def __init__(self, capacity: int, node_capacity: int, size: int = 0):
        self.capacity = capacity
        index = np.dtype(np.int32 if capacity < 2**31 else np.int64)
        self.order: np.ndarray = np.zeros(allocated_rows(capacity, size), index)
        self.start: np.ndarray = np.zeros(node_capacity, index)
        self.count: np.ndarray = np.zeros(node_capacity, index)
        self.size = 0  # rows held
        self.n = 0  # nodes

    @staticmethod
    def full_nbytes(capacity: int, node_capacity: int) -> int:
        x = 4 if capacity < 2**31 else 8
        return x * (capacity + 2 * node_capacity)

    @property
    def nbytes(self) -> int:
        return self.order.nbytes + self.start.nbytes + self.count.nbytes

    def used_nbytes(self) -> int:
        x = self.order.itemsize
        return x * (self.size + 2 * self.n)

    def rows_of(self, j: int) -> np.ndarray:
        return self.order[self.start[j] : self.start[j] + self.count[j]]

    def node_of_rows(self) -> np.ndarray:
        """Each row's node (row ``i``'s at index ``i``)."""
        out = np.empty(self.size, np.int64)
        out[self.order[: self.size]] = np.repeat(np.arange(self.n), self.count[: self.n])
        return out

    def add_node(self) -> None:
        """A new node, the last, with no rows yet."""
        self.start[self.n] = self.size
        self.count[self.n] = 0
        self.n += 1

    def append(self, row: int, node: int) -> None:
        """Row ``row`` (``== size``: a new one) joins ``node``."""
        if self.size == len(self.order):
            new = np.zeros(min(self.capacity, allocated_rows(self.capacity, self.size + 1)), self.order.dtype)
            new[: self.size] = self.order[: self.size]
            self.order = new
        _append(self.order, self.start, self.count, self.n, row, node)
        self.size += 1

    def move(self, place: int, a: int, b: int) -> int:
        """The row at ``place`` (of node ``a``) joins node ``b``; returns the row."""
        row = int(self.order[place])
        _move(self.order, self.start, self.count, place, a, b)
        return row

    def remove(self, victim: int, keep: int, last: int) -> None:
        """Node ``victim`` goes: its rows join node ``keep`` (``keep < 0``: it holds none), then
        node ``last`` (the map's last) takes index ``victim``, as the map's swap-removal does.
        Each step rotates one stretch of ``order`` (O(rows), a memmove): groups stay in node order."""
        o, st, ct = self.order, self.start, self.count
        c = int(ct[victim])
        if c:
            if keep < 0:
                raise ValueError(f"node {victim} holds {c} rows: they need a node to go to")
            sv = int(st[victim])
            if keep < victim:  # [end of keep, end of victim): the groups between, then victim's
                lo, hi = int(st[keep] + ct[keep]), sv + c
                o[lo:hi] = np.concatenate([o[hi - c : hi], o[lo : hi - c]])
                st[keep + 1 : victim + 1] += c
            else:  # [start of victim, end of keep): victim's, then the groups up to keep
                lo, hi = sv, int(st[keep] + ct[keep])
                o[lo:hi] = np.concatenate([o[lo + c : hi], o[lo : lo + c]])
                st[victim + 1 : keep + 1] -= c
            ct[keep] += c
            ct[victim] = 0
        if victim != last:  # last's rows (the end of order) move to victim's place
            cl, lo, hi = int(ct[last]), int(st[victim]), self.size
            if cl:
                o[lo:hi] = np.concatenate([o[hi - cl : hi], o[lo : hi - cl]])
                st[victim + 1 : last] += cl
            ct[victim], ct[last] = cl, 0
        self.n -= 1

    def check(self) -> None:
        """Every row in use is in exactly one group; the groups tile ``[0, size)`` in node order."""
        n, size = self.n, self.size
        if (self.count[:n] < 0).any() or int(self.count[:n].sum()) != size:
            raise ValueError(f"the nodes' row counts do not add up to the {size} rows held")
        if n and (self.start[0] != 0 or (np.diff(self.start[:n]) != self.count[: n - 1]).any()):
            raise ValueError("the nodes' row groups are not laid end to end")
        if not np.array_equal(np.sort(self.order[:size]), np.arange(size)):
            raise ValueError(f"the row index does not hold each of the {size} rows exactly once")
