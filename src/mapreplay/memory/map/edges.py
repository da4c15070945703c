"""Sparse per-node edge lists for the map's temporal edges: each node owns a slab (a short
contiguous run) of an arena of edge slots, CSR with slack. Memory grows with the number of
edges, never N x N.

A slab that fills up moves to the end of the arena at 1.5 times its size (a first slab holds one
edge: on most maps most nodes have one successor); the arena is compacted when the dead slots
that moves leave behind reach an eighth of the live ones, and otherwise grows by
:data:`~mapreplay.memory.base.GROWTH`, so it stays close to the number of edges. Edges leaving
node ``i`` are ``nbr[start[i] : start[i] + deg[i]]``, in the order they were added (a removal
moves the slab's last edge into the hole): that order is what vectorised successor sampling
reads (see ``GWRReplay.sample``), so moves and compactions keep it.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from mapreplay.memory.base import grown

_MIN_SLAB = 1
_DEAD_FRACTION = 8  # compact when dead slots >= live / 8 (each compaction copies the arena once)
USED, LIVE = 0, 1  # SlabGraph.meta's entries


@numba.njit(cache=True)
def next_slab(cap):
    return max(_MIN_SLAB, cap + 1, (3 * cap + 1) // 2)


class SlabGraph:
    """Directed adjacency lists with per-edge payload arrays.

    ``payload`` maps a name to ``(dtype, trailing_shape)``; ``self.data[name][slot]`` is that
    field of the edge stored in arena ``slot``. Slots move on compaction and on removal, so
    callers hold node ids, never slots, across calls that can insert or remove.
    """

    def __init__(
        self,
        payload: dict[str, tuple[Any, tuple[int, ...]]],
        node_capacity: int = 16,
        arena_capacity: int = 16,
    ):
        self._spec = payload
        self.start = np.zeros(node_capacity, np.int32)  # int32: an arena holds < 2**31 slots
        self.deg = np.zeros(node_capacity, np.int32)
        self.cap = np.zeros(node_capacity, np.int32)
        self.nbr = np.full(arena_capacity, -1, np.int32)
        self.data = {k: np.zeros((arena_capacity, *shape), dt) for k, (dt, shape) in payload.items()}
        self.meta = np.zeros(2, np.int64)  # used: the arena's high-water mark; live: edges (sum of deg)

    used = property(lambda self: int(self.meta[USED]), lambda self, v: self.meta.__setitem__(USED, v))
    live = property(lambda self: int(self.meta[LIVE]), lambda self, v: self.meta.__setitem__(LIVE, v))

    # -- sizes -------------------------------------------------------------------------------
    @property
    def slot_nbytes(self) -> int:
        """Bytes of one arena slot (target id and payload)."""
        return self.nbr.itemsize + sum(a.itemsize * int(np.prod(a.shape[1:])) for a in self.data.values())

    @property
    def nbytes(self) -> int:
        return (
            self.start.nbytes
            + self.deg.nbytes
            + self.cap.nbytes
            + self.nbr.nbytes
            + sum(a.nbytes for a in self.data.values())
        )

    def used_nbytes(self, n: int) -> int:
        """Bytes that hold something: the first ``n`` nodes' slab entries and the live edges.
        The rest of :attr:`nbytes` is unused capacity (spare node entries, slack in slabs,
        dead slots and the arena's free tail)."""
        per_node = self.start.itemsize + self.deg.itemsize + self.cap.itemsize
        return n * per_node + self.live * self.slot_nbytes

    def grow_nodes(self, capacity: int) -> None:
        """Make room for node ids below ``capacity``."""
        old = len(self.start)
        if capacity <= old:
            return
        for name in ("start", "deg", "cap"):
            arr = getattr(self, name)
            new = np.zeros(capacity, arr.dtype)
            new[:old] = arr
            setattr(self, name, new)

    def _grow_arena(self, capacity: int) -> None:
        nbr = np.full(capacity, -1, np.int32)
        nbr[: self.used] = self.nbr[: self.used]
        self.nbr = nbr
        for k, arr in self.data.items():
            new = np.zeros((capacity, *arr.shape[1:]), arr.dtype)
            new[: self.used] = arr[: self.used]
            self.data[k] = new

    def compact(self, tight: bool = False) -> None:
        """Pack every slab at the front of the arena, keeping each slab's order (and its slack,
        unless ``tight``: then each slab is cut to its edges and the arena to the slabs)."""
        if tight:
            self.cap[:] = self.deg
        caps = self.cap.astype(np.int64)
        new_start = np.concatenate(([0], np.cumsum(caps)[:-1]))
        src, offset = self.live_slots()
        dst = np.repeat(new_start, self.deg.astype(np.int64)) + offset
        need = int(caps.sum())
        size = need if tight else max(len(self.nbr), need)
        nbr = np.full(size, -1, np.int32)
        nbr[dst] = self.nbr[src]
        self.nbr = nbr
        for k, arr in self.data.items():
            new = np.zeros((size, *arr.shape[1:]), arr.dtype)
            new[dst] = arr[src]
            self.data[k] = new
        self.start = new_start.astype(np.int32)
        self.used = need

    # -- queries -----------------------------------------------------------------------------
    def live_slots(self) -> tuple[np.ndarray, np.ndarray]:
        """Arena slots of every stored edge, node by node in slab order, and each one's
        offset inside its slab."""
        degs = self.deg.astype(np.int64)
        offset = np.arange(int(degs.sum())) - np.repeat(np.cumsum(degs) - degs, degs)
        return np.repeat(self.start.astype(np.int64), degs) + offset, offset

    def sources(self) -> np.ndarray:
        """The source node of every edge, aligned with :meth:`live_slots`."""
        return np.repeat(np.arange(len(self.deg)), self.deg.astype(np.int64))

    def targets(self, i: int) -> np.ndarray:
        """View of the node ids that ``i`` points to, in slab order."""
        s = int(self.start[i])
        return self.nbr[s : s + int(self.deg[i])]

    def slots(self, i: int) -> slice:
        s = int(self.start[i])
        return slice(s, s + int(self.deg[i]))

    def find(self, i: int, j: int) -> int:
        """Arena slot of the edge ``i -> j``, or -1."""
        s, deg = int(self.start[i]), int(self.deg[i])
        try:  # slabs are short: a Python scan beats a numpy call here
            return s + self.nbr[s : s + deg].tolist().index(j)
        except ValueError:
            return -1

    # -- updates -----------------------------------------------------------------------------
    def append(self, i: int, j: int, **payload: Any) -> int:
        """Add the edge ``i -> j`` (the caller has checked it is absent) with the given payload
        (fields not given are zero) and return its slot. The arena may grow, so index
        ``self.data`` only after this call."""
        deg, cap = int(self.deg[i]), int(self.cap[i])
        if deg == cap:
            self._move_slab(i, next_slab(cap))
        slot = int(self.start[i]) + deg
        self.nbr[slot] = j
        for name, arr in self.data.items():
            arr[slot] = payload.get(name, 0)
        self.deg[i] = deg + 1
        self.live += 1
        return slot

    def _move_slab(self, i: int, new_cap: int) -> None:
        old, deg, cap = int(self.start[i]), int(self.deg[i]), int(self.cap[i])
        last = cap > 0 and old + cap == self.used  # the arena's last slab grows in place
        need = self.used + (new_cap - cap if last else new_cap)
        if need > len(self.nbr):
            if not last and _DEAD_FRACTION * (self.used - self.live) >= self.live:  # pack first
                self.compact()
                old = int(self.start[i])
                last = cap > 0 and old + cap == self.used
                need = self.used + (new_cap - cap if last else new_cap)
            if need > len(self.nbr):
                self._grow_arena(grown(len(self.nbr), need))
        if last:
            self.cap[i] = new_cap
            self.used = need
            return
        new = self.used
        if deg:
            self.nbr[new : new + deg] = self.nbr[old : old + deg]
            for arr in self.data.values():
                arr[new : new + deg] = arr[old : old + deg]
        self.nbr[old : old + cap] = -1
        self.start[i], self.cap[i] = new, new_cap
        self.used = need

    def remove(self, i: int, j: int) -> None:
        """Drop the edge ``i -> j`` (the last edge of the slab takes its place)."""
        slot = self.find(i, j)
        if slot < 0:
            raise KeyError(f"no edge {i} -> {j}")
        last = int(self.start[i]) + int(self.deg[i]) - 1
        if slot != last:
            self.nbr[slot] = self.nbr[last]
            for arr in self.data.values():
                arr[slot] = arr[last]
        self.nbr[last] = -1
        self.deg[i] -= 1
        self.live -= 1

    def clear(self, i: int) -> None:
        """Drop every edge leaving ``i`` (its slab stays allocated, empty)."""
        self.nbr[self.slots(i)] = -1
        self.live -= int(self.deg[i])
        self.deg[i] = 0

    def move_node(self, old: int, new: int) -> None:
        """Node ``old`` becomes node ``new`` (whose slab must be empty): its slab and every edge
        pointing at it are renamed. Used by swap-remove; O(arena), removal is rare."""
        self.nbr[: self.used][self.nbr[: self.used] == old] = new
        # `new`'s own (empty) slab becomes dead space until the next compaction
        self.start[new], self.deg[new], self.cap[new] = self.start[old], self.deg[old], self.cap[old]
        self.start[old], self.deg[old], self.cap[old] = 0, 0, 0

    # -- persistence -------------------------------------------------------------------------
    def state(self, prefix: str, n: int) -> dict[str, np.ndarray]:
        """The arrays of the first ``n`` nodes' slabs, exactly as they lie (dead slots and
        capacity included, so a restored graph grows and compacts as this one would)."""
        out: dict[str, np.ndarray] = {
            f"{prefix}start": self.start[:n].copy(),
            f"{prefix}deg": self.deg[:n].copy(),
            f"{prefix}cap": self.cap[:n].copy(),
            f"{prefix}nbr": self.nbr[: self.used].copy(),
            f"{prefix}arena": np.array(len(self.nbr), np.int64),
        }
        for k, arr in self.data.items():
            out[f"{prefix}{k}"] = arr[: self.used].copy()
        return out

    def restore(self, prefix: str, arrays: dict[str, np.ndarray], n: int, node_capacity: int) -> None:
        """Inverse of :meth:`state`; raises ``ValueError`` on inconsistent arrays: slabs outside
        the arena or overlapping, edges to nodes that do not exist, an edge listed twice."""
        start = arrays[f"{prefix}start"]
        deg = arrays[f"{prefix}deg"].astype(np.int64)
        cap = arrays[f"{prefix}cap"].astype(np.int64)
        nbr = arrays[f"{prefix}nbr"]
        used = len(nbr)
        arena = int(arrays[f"{prefix}arena"])
        if not (start.shape == deg.shape == cap.shape == (n,)):
            raise ValueError(f"edge tables {prefix!r} do not match {n} nodes")
        start = start.astype(np.int64)  # int64 in format 1: checked before it is cast to int32
        if (
            arena < used
            or arena >= 2**31
            or (deg < 0).any()
            or (deg > cap).any()
            or (start < 0).any()
            or (start + cap > used).any()
        ):
            raise ValueError(f"edge tables {prefix!r} have slabs outside the arena")
        order = np.flatnonzero(cap > 0)
        order = order[np.argsort(start[order], kind="stable")]
        if (start[order][1:] < (start + cap)[order][:-1]).any():
            raise ValueError(f"edge tables {prefix!r} have slabs that overlap")
        for k, (dtype, shape) in self._spec.items():
            got = arrays[f"{prefix}{k}"]
            if got.shape != (used, *shape) or got.dtype != np.dtype(dtype):
                raise ValueError(f"edge payload {prefix}{k} has the wrong shape or dtype")
        self.start = np.zeros(node_capacity, np.int32)
        self.deg = np.zeros(node_capacity, np.int32)
        self.cap = np.zeros(node_capacity, np.int32)
        self.start[:n], self.deg[:n], self.cap[:n] = start, deg, cap
        self.used = 0
        self._grow_arena(arena)
        self.nbr[:used] = nbr
        for k in self._spec:
            self.data[k][:used] = arrays[f"{prefix}{k}"]
        self.used = used
        self.live = int(deg.sum())
        live_targets = self.nbr[self.live_slots()[0]].astype(np.int64)
        if len(live_targets) and (live_targets.min() < 0 or live_targets.max() >= n):
            raise ValueError(f"edge tables {prefix!r} point at nodes that do not exist")
        pairs = self.sources()[: len(live_targets)] * n + live_targets
        if len(np.unique(pairs)) != len(pairs):
            raise ValueError(f"edge tables {prefix!r} list an edge twice")


# -- the temporal edge of one transition, compiled (the map's hot path: memory/map/step.py) -----


@numba.njit(cache=True)
def find_slot(start, deg, nbr, i, j):
    """Arena slot of the edge ``i -> j``, or -1."""
    for q in range(start[i], start[i] + deg[i]):
        if nbr[q] == j:
            return q
    return -1


@numba.njit(cache=True)
def slab_room(start, deg, cap, nbr, meta, i):
    """Whether one more edge fits i's slab without the arena growing or being compacted (which
    :meth:`SlabGraph.append` does in Python)."""
    d, c = deg[i], cap[i]
    if d < c:
        return True
    grow = next_slab(c) - c if c > 0 and start[i] + c == meta[USED] else next_slab(c)
    return meta[USED] + grow <= len(nbr)


@numba.njit(cache=True)
def append_edge(start, deg, cap, nbr, meta, count, action, reward, i, j, a, r):
    """:meth:`SlabGraph.append` of ``i -> j`` with count 1, action ``a`` and reward ``r``
    (float32), where :func:`slab_room` said it fits: a full slab moves to the arena's end at
    :func:`next_slab` of its size (the arena's last slab grows in place). Returns the slot."""
    d, c = deg[i], cap[i]
    if d == c:
        new_cap = next_slab(c)
        old = start[i]
        if c > 0 and old + c == meta[USED]:
            meta[USED] += new_cap - c
        else:
            new = meta[USED]
            for q in range(d):
                nbr[new + q], count[new + q], reward[new + q] = nbr[old + q], count[old + q], reward[old + q]
                action[new + q] = action[old + q]
            nbr[old : old + c] = -1
            start[i] = new
            meta[USED] = new + new_cap
        cap[i] = new_cap
    slot = start[i] + d
    nbr[slot], count[slot], reward[slot] = j, 1, np.float32(r)
    action[slot] = a
    deg[i] = d + 1
    meta[LIVE] += 1
    return slot
