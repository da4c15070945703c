"""CoverageReplay: real transitions, chosen by a map (class-balanced reservoir sampling with the
map's nodes as the classes).

Rows of real transitions ``(s, a, r, s', done)``, stored exactly as the FIFO stores them
(:mod:`~mapreplay.memory.rows`), indexed by a map over their states: the project's own GWR
(:class:`~mapreplay.memory.gwr.GWRReplay` with ``context_depth=0`` and no temporal edges),
which puts each stored state in a node (:mod:`~mapreplay.memory.node_rows`).

- Until the memory is full every transition goes in. Once full, every new transition still goes
  in, and the row it overwrites is a uniformly random row of the node holding the most rows (ties:
  the lowest node): Chrysakis & Moens' class-balancing reservoir (ICML 2020), the classes being the
  map's nodes. So the memory tends to hold each region of the states it has seen in equal shares,
  whatever the stream's proportions, and always holds what is new.
- The map holds at most ``max_nodes`` nodes (``capacity // 16`` by default) in a fixed number of
  bytes (:meth:`GWRReplay.reserve`). A state far from every node still gets a node of its own at
  that limit: the map first makes room, by removing a node that holds no rows or else merging the
  two closest nodes the map has joined by a neighbourhood edge (their rows go to the one holding
  more). The merged pair's distance then becomes the least distance at which a new node is made
  (the insertion threshold ``a_T`` falls to ``exp(-distance)``), so a node is inserted only for a
  state farther from the map than its two closest nodes are from each other: the map's resolution
  coarsens evenly as the states it must cover spread, and new regions always get nodes.
- ``sampling="row"`` (default): uniform over the rows; ``"node"``: a node uniformly (of those
  holding rows), then one of its rows uniformly.

``docs/algorithm.md`` (section "CoverageReplay") says why each choice was made, and what was
measured."""

from __future__ import annotations

import math
import os
from typing import Any, Literal

import numba
import numpy as np

from mapreplay.memory.base import Batch, MemoryFile, MemoryFileError, check_batch_size, header_int
from mapreplay.memory.checks import is_integer
from mapreplay.memory.gwr import GWRReplay
from mapreplay.memory.map import gwr_file
from mapreplay.memory.node_rows import NodeRows
from mapreplay.memory.row_memory import RowMemory, header_ints
from mapreplay.memory.rows import Rows

FORMAT_VERSION = 1
COVERAGE_SAMPLING = ("row", "node")
CoverageSampling = Literal["row", "node"]
ROWS_PER_NODE = 16  # max_nodes = capacity // 16 by default
EDGES_PER_NODE = 2  # neighbourhood edge records reserved a node; past them the oldest edge goes
NODES_PER_CELL = 8  # search cells reserved: one per 8 nodes
NEAREST_NBYTES = 4 + 8  # a node's nearest other node (int32) and its distance (float64)


def default_max_nodes(capacity: int) -> int:
    return max(2, capacity // ROWS_PER_NODE)


def reserved_sizes(max_nodes: int) -> tuple[int, int, int]:
    """The map's fixed capacities for ``max_nodes``: nodes (one more, for the one inserted before
    room is made), neighbourhood edge records, search cells."""
    nodes = max_nodes + 1
    return nodes, max(16, EDGES_PER_NODE * nodes), max(4, nodes // NODES_PER_CELL)


_MAP_BYTES: dict[int, tuple[int, int, int, int]] = {}


def map_nbytes(state_dim: int, max_nodes: int) -> int:
    """The bytes of the map of a coverage memory with ``max_nodes`` (fixed from the start): a
    reserved map's ``nbytes`` is affine in its node, edge-record and cell capacities, so it is
    read off three small maps once per ``state_dim``, exactly."""
    if state_dim not in _MAP_BYTES:

        def measure(nodes: int, edges: int, cells: int) -> int:
            m = _new_map(state_dim)
            m.reserve(nodes, edges, cells)
            return m.nbytes

        base = measure(128, 512, 16)
        _MAP_BYTES[state_dim] = (base - 128 * (per_node := measure(129, 512, 16) - base)
                                 - 512 * (per_edge := measure(128, 513, 16) - base)
                                 - 16 * (per_cell := measure(128, 512, 17) - base),
                                 per_node, per_edge, per_cell)  # fmt: skip
    fixed, per_node, per_edge, per_cell = _MAP_BYTES[state_dim]
    nodes, edges, cells = reserved_sizes(max_nodes)
    return fixed + max(nodes, 64) * per_node + edges * per_edge + cells * per_cell


def _new_map(state_dim: int, seed: Any = 0, activation_threshold: float = 1.0,
             habituation_threshold: float = 0.8) -> GWRReplay:  # fmt: skip
    # plain GWR (no contexts): a state's region is where it lies, not how the agent got there
    return GWRReplay(state_dim, 1, activation_threshold=activation_threshold,
                     habituation_threshold=habituation_threshold, context_depth=0, seed=seed)  # fmt: skip


@numba.njit(cache=True)
def _closest_pair(w, n, skip):
    """The two nodes closest to each other (squared Euclidean; ties: the first pair in order),
    ``skip`` left out: the fallback when the map has no neighbourhood edge to merge along."""
    best, bi, bj = np.inf, -1, -1
    for i in range(n):
        if i == skip:
            continue
        for j in range(i + 1, n):
            if j == skip:
                continue
            s = 0.0
            for k in range(w.shape[1]):
                t = np.float64(w[i, k]) - np.float64(w[j, k])
                s += t * t
            if s < best:
                best, bi, bj = s, i, j
    return bi, bj, best


class CoverageReplay(RowMemory):
    """Real transitions, the row to overwrite chosen to keep the map's regions balanced."""

    KIND = "mapreplay.CoverageReplay"
    FORMAT_VERSION = FORMAT_VERSION
    DTYPE_SINCE = 1
    rows: Rows

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        capacity: int | None = None,
        *,
        capacity_bytes: int | str | None = None,
        seed: int | None = 0,
        storage_dtype: str = "float32",
        sampling: CoverageSampling = "row",
        max_nodes: int | None = None,
        activation_threshold: float = 1.0,
        habituation_threshold: float = 0.8,
    ):
        if sampling not in COVERAGE_SAMPLING:
            raise ValueError(f"sampling must be one of {', '.join(COVERAGE_SAMPLING)}; got {sampling!r}")
        if max_nodes is not None and (not is_integer(max_nodes) or not 2 <= max_nodes < 2**30):
            raise ValueError(f"max_nodes must be an integer from 2 to 2**30 - 1 (or None: capacity // "
                             f"{ROWS_PER_NODE}); got {max_nodes!r}")  # fmt: skip
        self.sampling: CoverageSampling = sampling
        self._max_nodes_arg = None if max_nodes is None else int(max_nodes)
        self._setup(state_dim, action_dim, capacity, capacity_bytes, seed, storage_dtype, None,
                    max_nodes=self._max_nodes_arg)  # fmt: skip
        self.max_nodes = self._max_nodes_arg or default_max_nodes(self.capacity)
        if self.max_nodes > self.capacity:
            raise ValueError(
                f"max_nodes ({self.max_nodes}) must not exceed the capacity ({self.capacity} rows)"
            )
        self.seen = 0  # transitions added so far
        self.merges = 0  # times the map made room for a node by merging two
        self.rows = Rows(self.state_dim, self.action_dim, self.capacity, dtype=self.dtype)
        # the map (its own checks judge the thresholds), at its fixed size from the start
        self.map = _new_map(self.state_dim, seed, activation_threshold, habituation_threshold)
        self.map.reserve(*reserved_sizes(self.max_nodes))
        self.index = NodeRows(self.capacity, self.map.nodes.capacity)
        for _ in range(self.map.n):  # the map's two first nodes (random; they hold no rows)
            self.index.add_node()
        # each node's nearest other node and its distance, as of its insertion or last look
        # (which pair to merge: _closest)
        self.nn = np.zeros(self.map.nodes.capacity, np.int32)
        self.nnd = np.full(self.map.nodes.capacity, np.inf)
        for j in range(self.map.n):
            self.nn[j], self.nnd[j] = self.map.nearest(j)

    # -- sizes -----------------------------------------------------------------------------------
    @classmethod
    def full_nbytes(cls, state_dim: int, action_dim: int, capacity: int, storage_dtype: str = "float32",
                    max_nodes: int | None = None, **layout: Any) -> int:  # fmt: skip
        """The most the memory holds: the rows, full; their index; the map (fixed from the start)."""
        L = max_nodes or default_max_nodes(capacity)
        nodes = max(reserved_sizes(L)[0], 64)
        return (Rows.full_nbytes(state_dim, action_dim, capacity, np.dtype(storage_dtype))
                + NodeRows.full_nbytes(capacity, nodes) + NEAREST_NBYTES * nodes
                + map_nbytes(state_dim, L))  # fmt: skip

    def full_nbytes_now(self) -> int:
        return self.full_nbytes(self.state_dim, self.action_dim, self.capacity, self.storage_dtype,
                                self._max_nodes_arg)  # fmt: skip

    @property
    def nbytes(self) -> int:
        """Bytes held: the rows (allocated, used or not), the row index and the map."""
        return self.rows.nbytes + self.index.nbytes + self.nn.nbytes + self.nnd.nbytes + self.map.nbytes

    def memory_report(self) -> dict[str, int]:
        """``nbytes`` by part: the rows in use by field, ``"map"`` (its fixed allocation),
        ``"index"`` (which rows each node holds) and ``"unused capacity"`` (rows and index places
        allocated, not yet holding data)."""
        report = self.rows.report(len(self))
        unused = report.pop("unused capacity")
        n = self.map.n
        used_index = self.index.used_nbytes() + NEAREST_NBYTES * n
        report["map"] = self.map.nbytes
        report["index"] = used_index
        report["unused capacity"] = unused + self.index.nbytes + self.nn.nbytes + self.nnd.nbytes - used_index
        return report

    def __len__(self) -> int:
        return self.index.size

    @property
    def num_nodes(self) -> int:
        return self.map.n

    @property
    def node_counts(self) -> np.ndarray:
        """The rows each node holds (a copy)."""
        return self.index.count[: self.map.n].copy()

    def node_of_rows(self) -> np.ndarray:
        """The node of each stored row (row ``i``'s at ``i``)."""
        return self.index.node_of_rows()

    @property
    def activation_threshold(self) -> float:
        """The map's insertion threshold now (it falls as the map merges nodes)."""
        return float(self.map.a_T)

    # -- adding ----------------------------------------------------------------------------------
    def add(self, state: Any, action: Any, next_state: Any, reward: float, done: float) -> None:
        """Store one transition; ``done`` is ``terminated`` (bootstrapping stops)."""
        s, a, s2, r, d = self._transition(state, action, next_state, reward, done)
        index = self.index
        n_before = self.map.n
        node = self.map.learn(s)  # the node of s: its BMU, or the node inserted for it
        if self.map.n > n_before:
            index.add_node()
            self._inserted(node)
            if self.map.n > self.max_nodes:
                node = self._make_room(node)
        if index.size < self.capacity:
            i = index.size
            index.append(i, node)
        else:  # full: a random row of the fullest node makes way (class-balanced reservoir)
            f = int(np.argmax(index.count[: self.map.n]))
            place = int(index.start[f]) + int(self.rng.integers(0, index.count[f]))
            i = index.move(place, f, node)
        self.rows.put(i, s, a, s2, r, d, index.size)
        self.seen += 1

    def _make_room(self, new: int) -> int:
        """The map holds one node too many (``new``, just inserted): remove one that holds no row,
        else merge the two closest nodes (``new`` left out). Returns ``new``'s index after the
        map renamed its nodes."""
        m, count = self.map, self.index.count
        n = m.n
        empty = np.flatnonzero(count[:n] == 0)
        empty = empty[empty != new]
        if len(empty):
            victim, keep = int(empty[-1]), -1
        else:
            i, j, dist = self._closest(new)
            # the one holding more rows stays (ties: the lower index) and takes the other's rows
            keep, victim = (i, j) if count[i] >= count[j] else (j, i)
            m.a_T = min(m.a_T, math.exp(-dist))  # the map's resolution is now that pair's distance
            self.merges += 1
        last = m.remove_node(victim)
        self.index.remove(victim, keep, last)  # its rows go to keep; the last node takes its index
        # the nearest-node cache follows the renaming; nodes whose nearest is gone look again
        nn, nnd = self.nn, self.nnd
        nn[victim], nnd[victim] = nn[last], nnd[last]
        lost = np.flatnonzero(nn[: n - 1] == victim)
        nn[: n - 1][nn[: n - 1] == last] = victim
        for k in lost.tolist():
            nn[k], nnd[k] = self.map.nearest(k)
        return victim if new == last else new

    def _inserted(self, new: int) -> None:
        """``new`` was inserted for the last input: its nearest node is that input's BMU."""
        b, _, dist = self.map.last_bmus
        self.nn[new], self.nnd[new] = b, dist
        if dist < self.nnd[b]:
            self.nn[b], self.nnd[b] = new, dist

    def _closest(self, skip: int) -> tuple[int, int, float]:
        """Two nodes closest to each other, ``skip`` left out: the node of least cached nearest
        distance (each node's nearest as of its insertion or its last look, see ``_inserted``),
        its nearest looked up again; accepted once its true distance is no more than the next
        cached one (at most 8 looks; then the least true distance found)."""
        n, nn, nnd = self.map.n, self.nn, self.nnd
        cached = nnd[:n].copy()
        cached[skip] = np.inf
        best: tuple[float, int, int] = (np.inf, -1, -1)
        for _ in range(8):
            j = int(np.argmin(cached))
            if not np.isfinite(cached[j]):
                break
            k, dist = self.map.nearest(j)
            nn[j], nnd[j] = k, dist
            cached[j] = np.inf
            if k == skip:
                continue
            if dist < best[0]:
                best = (dist, j, k)
            if best[0] <= cached.min():
                break
        if best[1] < 0:  # every node's nearest is skip: the closest pair of the others, by brute force
            i, j, d2 = _closest_pair(self.map.nodes.w, n, skip)
            return int(i), int(j), math.sqrt(float(d2))
        return best[1], best[2], best[0]

    # -- sampling --------------------------------------------------------------------------------
    def sample(self, batch_size: int) -> Batch:
        """``batch_size`` transitions with replacement, float32: rows uniformly (``"row"``), or a
        node uniformly of those holding rows and then one of its rows (``"node"``)."""
        if self.sampling == "row":
            return super().sample(batch_size)
        batch_size = check_batch_size(batch_size)
        if len(self) == 0:
            raise ValueError("cannot sample from an empty CoverageReplay: add at least one transition first")
        index = self.index
        held = np.flatnonzero(index.count[: self.map.n])
        nodes = held[self.rng.integers(0, len(held), size=batch_size)]
        places = index.start[nodes] + self.rng.integers(0, index.count[nodes])
        return self.rows.gather(index.order[places])

    # -- the file --------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the rows in use, the row index, the map and the generator state to ``path``."""
        map_meta, map_arrays = gwr_file.state(self.map)
        meta = {"seen": self.seen, "size": len(self), "sampling": self.sampling,
                "max_nodes": self._max_nodes_arg, "merges": self.merges, "a_T": self.map.a_T,
                "map": map_meta}  # fmt: skip
        arrays = self.rows.to_arrays(len(self))
        arrays["cov_order"] = self.index.order[: len(self)].astype(np.int64)
        arrays["cov_count"] = self.index.count[: self.map.n].astype(np.int64)
        arrays["cov_nearest"] = self.nn[: self.map.n].astype(np.int64)
        arrays["cov_nearest_dist"] = self.nnd[: self.map.n].copy()
        self._save(path, meta, arrays | map_arrays)

    @classmethod
    def _load(cls, path: Any, f: MemoryFile) -> CoverageReplay:
        meta = f.meta
        map_meta = meta.get("map")
        try:
            sampling, max_nodes = meta.get("sampling"), meta.get("max_nodes")
            if not isinstance(map_meta, dict):
                raise ValueError(f"header field 'map' must be an object; got {map_meta!r}")
            params = map_meta.get("params")
            if not isinstance(params, dict):
                raise ValueError("header field 'map' has no 'params' object")
            thresholds = {k: params.get(k) for k in ("activation_threshold", "habituation_threshold")}
            mem, _ = cls._header(path, meta, sampling=sampling, max_nodes=max_nodes, **thresholds)
            seen, size, merges = header_ints(meta, "seen", "size", "merges")
            a_T = meta.get("a_T")
            if not isinstance(a_T, float) or not 0.0 <= a_T <= params["activation_threshold"]:
                raise ValueError(f"a_T must be a number in [0, activation_threshold]; got {a_T!r}")
            n = header_int(map_meta, "n", 2, mem.max_nodes)
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, MemoryFileError):
                raise
            raise MemoryFileError(f"{str(path)!r} has an invalid CoverageReplay header ({exc})") from exc
        if (
            not 0 <= size <= mem.capacity
            or size > seen
            or (seen < 2**62) is False
            or (seen <= mem.capacity and size != seen)
            or (seen > mem.capacity and size != mem.capacity)
        ):
            raise MemoryFileError(f"{str(path)!r}: size {size} does not fit {seen} transitions seen and "
                                  f"capacity {mem.capacity} (expected size = min(seen, capacity))")  # fmt: skip
        if map_meta.get("reserved") != list(mem.map.reserved or ()):
            raise MemoryFileError(f"{str(path)!r}: the map's reserved sizes {map_meta.get('reserved')!r} are not "
                                  f"those of max_nodes {mem.max_nodes} ({list(mem.map.reserved or ())})")  # fmt: skip
        index_arrays = f.read({"cov_order": (size,), "cov_count": (n,), "cov_nearest": (n,),
                               "cov_nearest_dist": (n,)},
                              {"cov_order": np.int64, "cov_count": np.int64, "cov_nearest": np.int64,
                               "cov_nearest_dist": np.float64})  # fmt: skip
        mem.rows = Rows.from_file(f, mem.state_dim, mem.action_dim, mem.capacity, size, mem.dtype)
        mem.map = gwr_file.read_map(GWRReplay, path, f, map_meta, mem.map.reserved)
        mem.map.a_T = a_T
        index = NodeRows(mem.capacity, mem.map.nodes.capacity, size)
        order, count = index_arrays["cov_order"], index_arrays["cov_count"]
        index.size, index.n = size, n
        if (count < 0).any() or int(count.sum()) != size:
            raise MemoryFileError(f"{str(path)!r}: array 'cov_count' must hold each node's rows, adding up "
                                  f"to the {size} rows held")  # fmt: skip
        index.count[:n] = count
        index.start[:n] = np.concatenate([[0], np.cumsum(count)[:-1]]) if n else []
        if len(order) and (order.min() < 0 or order.max() >= size):
            raise MemoryFileError(f"{str(path)!r}: array 'cov_order' must hold row numbers in [0, {size})")
        index.order[:size] = order
        try:
            index.check()
        except ValueError as exc:
            raise MemoryFileError(f"{str(path)!r}: inconsistent row index ({exc})") from exc
        nn, nnd = index_arrays["cov_nearest"], index_arrays["cov_nearest_dist"]
        if n and (nn.min() < 0 or nn.max() >= n or (nn == np.arange(n)).any() or not (nnd >= 0).all()):
            raise MemoryFileError(f"{str(path)!r}: arrays 'cov_nearest' and 'cov_nearest_dist' must name another "
                                  f"node for each of the {n} nodes, at a distance of 0 or more")  # fmt: skip
        mem.nn[:n], mem.nnd[:n] = nn, nnd
        mem.index, mem.seen, mem.merges = index, seen, merges
        return mem
