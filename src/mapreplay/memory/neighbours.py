"""Undirected neighbourhood edges of the map, with ages (GWR; Parisi et al. 2017).

Each edge has an id; both endpoints list ``(neighbour, id)`` in their slab of a
:class:`~mapreplay.memory.edges.SlabGraph`, and the age lives once, in ``age[id]``, so ageing
all of a node's edges is one vectorised add.
"""

from __future__ import annotations

import numpy as np

from mapreplay.memory.edges import SlabGraph


class NeighbourEdges:
    def __init__(self, node_capacity: int = 16):
        self.graph = SlabGraph({"eid": (np.int32, ())}, node_capacity)
        self.age = np.zeros(64, np.int32)
        self._free = np.zeros(64, np.int32)  # stack of released ids
        self._n_free = 0
        self._next_id = 0  # ids below this have been handed out
        self.count = 0  # live edges

    @property
    def nbytes(self) -> int:
        return self.graph.nbytes + self.age.nbytes + self._free.nbytes

    def grow_nodes(self, capacity: int) -> None:
        self.graph.grow_nodes(capacity)

    def neighbours(self, i: int) -> np.ndarray:
        """Copy of the ids of ``i``'s neighbours."""
        return self.graph.targets(i).copy()

    def degree(self, i: int) -> int:
        return int(self.graph.deg[i])

    def connect(self, i: int, j: int) -> None:
        """Create the edge ``i - j`` at age 0, or reset its age to 0 if it exists."""
        slot = self.graph.find(i, j)
        if slot >= 0:
            self.age[self.graph.data["eid"][slot]] = 0
            return
        eid = self._new_id()
        self.age[eid] = 0
        self.graph.append(i, j, eid=eid)
        self.graph.append(j, i, eid=eid)
        self.count += 1

    def disconnect(self, i: int, j: int) -> bool:
        """Remove the edge ``i - j``; False if there was none."""
        slot = self.graph.find(i, j)
        if slot < 0:
            return False
        eid = int(self.graph.data["eid"][slot])
        self.graph.remove(i, j)
        self.graph.remove(j, i)
        self._release(eid)
        self.count -= 1
        return True

    def age_and_prune(self, i: int, max_age: int) -> list[int]:
        """Age every edge of ``i`` by one and remove those older than ``max_age``; returns the
        other endpoints of the removed edges."""
        sl = self.graph.slots(i)
        eids = self.graph.data["eid"][sl]
        self.age[eids] += 1
        old = self.age[eids] > max_age
        if not old.any():
            return []
        partners = [int(j) for j in self.graph.nbr[sl][old]]
        for j in partners:
            self.disconnect(i, j)
        return partners

    def move_node(self, old: int, new: int) -> None:
        self.graph.move_node(old, new)

    def _new_id(self) -> int:
        if self._n_free:
            self._n_free -= 1
            return int(self._free[self._n_free])
        if self._next_id == len(self.age):
            age = np.zeros(2 * len(self.age), np.int32)
            age[: len(self.age)] = self.age
            self.age = age
        self._next_id += 1
        return self._next_id - 1

    def _release(self, eid: int) -> None:
        if self._n_free == len(self._free):
            free = np.zeros(2 * len(self._free), np.int32)
            free[: self._n_free] = self._free[: self._n_free]
            self._free = free
        self._free[self._n_free] = eid
        self._n_free += 1

    # -- persistence -------------------------------------------------------------------------
    def state(self, n: int) -> dict[str, np.ndarray]:
        out = self.graph.state("nb_", n)
        out["nb_age"] = self.age[: self._next_id].copy()
        out["nb_free"] = self._free[: self._n_free].copy()
        out["nb_capacity"] = np.array([len(self.age), len(self._free)], np.int64)
        return out

    def restore(self, arrays: dict[str, np.ndarray], n: int) -> None:
        self.graph.restore("nb_", arrays, n)
        age, free = arrays["nb_age"].astype(np.int32), arrays["nb_free"].astype(np.int32)
        eids = self.graph.data["eid"][self.graph.live_slots()[0]]
        if len(eids) and (eids.min() < 0 or eids.max() >= len(age)):
            raise ValueError("neighbourhood edges refer to unknown edge ids")
        age_cap, free_cap = (int(c) for c in arrays["nb_capacity"])
        if age_cap < len(age) or free_cap < len(free):
            raise ValueError("neighbourhood edge capacities are smaller than their contents")
        self._next_id = len(age)
        self.age = np.zeros(age_cap, np.int32)
        self.age[: len(age)] = age
        self._n_free = len(free)
        self._free = np.zeros(free_cap, np.int32)
        self._free[: len(free)] = free
        self.count = self.graph.live // 2
