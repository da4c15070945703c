"""Which row a new transition goes to in the coverage memory: the map over the stored states, the
index of each node's rows, and the rule (:class:`CoverageChoice`).

Until the memory is full a new transition takes the next row. Once full, it overwrites a uniformly
random row of the node holding the most rows (ties: the lowest node): Chrysakis & Moens'
class-balancing reservoir (ICML 2020), the classes being the map's nodes. The map (the project's
GWR, :class:`~mapreplay.memory.gwr.GWRReplay` with ``context_depth=0`` and no temporal edges) holds
at most ``max_nodes`` nodes in a fixed number of bytes; a state far from every node still gets a
node of its own at that limit: the map first removes a node that holds no rows, or else merges the
two closest nodes (their rows go to the one holding more), and the insertion threshold ``a_T``
falls to ``exp(-distance)`` of the merged pair (``docs/algorithm.md``, "CoverageReplay").

:class:`~mapreplay.memory.coverage.CoverageReplay` is this choice with rows of its own; the TorchRL
plug-in's ``CoverageWriter`` drives the same choice over a TorchRL storage (:func:`save_choice`,
:func:`load_choice`: its own file, without rows). One code for both: the same seed and the same
stream of states give the same rows."""

from __future__ import annotations

import math
import os
from typing import Any

import numba
import numpy as np

from mapreplay.memory.base import (
    MemoryFile,
    MemoryFileError,
    check_format_version,
    header_int,
    open_npz,
    rng_from_json,
    rng_state_json,
    save_npz_atomic,
)
from mapreplay.memory.checks import check_capacity, check_dim
from mapreplay.memory.coverage.node_rows import NodeRows
from mapreplay.memory.coverage.sizes import (
    brute_search,
    check_max_nodes,
    default_max_nodes,
    new_map,
    reserved_sizes,
)
from mapreplay.memory.gwr import GWRReplay
from mapreplay.memory.map import gwr_file

KIND = "mapreplay.CoverageChoice"  # the file of the choice alone (save_choice)
FORMAT_VERSION = 1


@numba.njit(cache=True)
def _closest_pair(w, n, skip):
    """The two nodes closest to each other (squared Euclidean; ties: the first pair in order),
    ``skip`` left out: the fallback when every node's nearest is ``skip``."""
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


class CoverageChoice:
    """The row each new state's transition goes to, for ``capacity`` rows (:meth:`place`), with
    its own random generator ``rng`` (``seed``). ``len()`` is the number of rows held."""

    state_dim: int
    capacity: int
    rng: np.random.Generator

    def __init__(
        self,
        state_dim: int,
        capacity: int,
        *,
        seed: int | None = 0,
        max_nodes: int | None = None,
        activation_threshold: float = 1.0,
        habituation_threshold: float = 0.8,
    ):
        self.state_dim = check_dim("state_dim", state_dim)
        self.capacity = check_capacity(capacity)
        self.rng = np.random.default_rng(seed)
        self._setup_choice(seed, check_max_nodes(max_nodes), activation_threshold, habituation_threshold)

    def _setup_choice(
        self, seed: Any, max_nodes: int | None, activation_threshold: float, habituation_threshold: float
    ) -> None:
        """The map (its own checks judge the thresholds) at its fixed size, an empty index."""
        self._max_nodes_arg = max_nodes
        self.max_nodes = max_nodes or default_max_nodes(self.capacity)
        if self.max_nodes > self.capacity:
            raise ValueError(
                f"max_nodes ({self.max_nodes}) must not exceed the capacity ({self.capacity} rows)"
            )
        self.seen = 0  # transitions placed so far
        self.merges = 0  # times the map made room for a node by merging two
        self.map = new_map(self.state_dim, seed, activation_threshold, habituation_threshold)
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

    # -- what it holds ---------------------------------------------------------------------------
    def __len__(self) -> int:
        return self.index.size

    @property
    def choice_nbytes(self) -> int:
        """Bytes of the row index, the nearest-node cache and the map."""
        return self.index.nbytes + self.nn.nbytes + self.nnd.nbytes + self.map.nbytes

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

    # -- the choice ------------------------------------------------------------------------------
    def place(self, s: np.ndarray) -> int:
        """The row the transition from state ``s`` (a float32 vector, checked by the caller)
        goes to; the map and the index take it in."""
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
        self.seen += 1
        return i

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

    # -- its part of a file ----------------------------------------------------------------------
    def choice_state(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The header fields and arrays of the choice (the map's included)."""
        map_meta, map_arrays = gwr_file.state(self.map)
        meta = {
            "seen": self.seen,
            "size": len(self),
            "max_nodes": self._max_nodes_arg,
            "merges": self.merges,
            "a_T": self.map.a_T,
            "map": map_meta,
        }
        n = self.map.n
        arrays = {
            "cov_order": self.index.order[: len(self)].astype(np.int64),
            "cov_count": self.index.count[:n].astype(np.int64),
            "cov_nearest": self.nn[:n].astype(np.int64),
            "cov_nearest_dist": self.nnd[:n].copy(),
        }
        return meta, arrays | map_arrays

    @staticmethod
    def choice_keywords(meta: dict[str, Any]) -> dict[str, Any]:
        """The keywords that built the choice saved in ``meta`` (``ValueError`` if it has none)."""
        map_meta = meta.get("map")
        if not isinstance(map_meta, dict):
            raise ValueError(f"header field 'map' must be an object; got {map_meta!r}")
        params = map_meta.get("params")
        if not isinstance(params, dict):
            raise ValueError("header field 'map' has no 'params' object")
        thresholds = {k: params.get(k) for k in ("activation_threshold", "habituation_threshold")}
        return {"max_nodes": meta.get("max_nodes"), **thresholds}

    def restore_choice(self, path: Any, f: MemoryFile, meta: dict[str, Any]) -> None:
        """The saved choice in ``f`` (header ``meta``), into this one (built with its keywords);
        ``MemoryFileError`` naming what is wrong, every part checked."""
        name = type(self).__name__
        map_meta = meta["map"]
        try:
            seen, size, merges = (header_int(meta, k, 0, 2**62) for k in ("seen", "size", "merges"))
            a_T = meta.get("a_T")
            if not isinstance(a_T, float) or not 0.0 <= a_T <= map_meta["params"]["activation_threshold"]:
                raise ValueError(f"a_T must be a number in [0, activation_threshold]; got {a_T!r}")
            n = header_int(map_meta, "n", 2, self.max_nodes)
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, MemoryFileError):
                raise
            raise MemoryFileError(f"{str(path)!r} has an invalid {name} header ({exc})") from exc
        if size != min(seen, self.capacity):
            raise MemoryFileError(
                f"{str(path)!r}: size {size} does not fit {seen} transitions seen and capacity "
                f"{self.capacity} (expected size = min(seen, capacity))"
            )
        if map_meta.get("reserved") != list(self.map.reserved or ()):
            raise MemoryFileError(
                f"{str(path)!r}: the map's reserved sizes {map_meta.get('reserved')!r} are not "
                f"those of max_nodes {self.max_nodes} ({list(self.map.reserved or ())})"
            )
        i64 = np.int64
        arrays = f.read(
            {"cov_order": (size,), "cov_count": (n,), "cov_nearest": (n,), "cov_nearest_dist": (n,)},
            {"cov_order": i64, "cov_count": i64, "cov_nearest": i64, "cov_nearest_dist": np.float64},
        )
        self.map = brute_search(gwr_file.read(GWRReplay, path, f, map_meta, self.map.reserved))
        self.map.a_T = a_T
        index = NodeRows(self.capacity, self.map.nodes.capacity, size)
        order, count = arrays["cov_order"], arrays["cov_count"]
        index.size, index.n = size, n
        if (count < 0).any() or int(count.sum()) != size:
            raise MemoryFileError(
                f"{str(path)!r}: array 'cov_count' must hold each node's rows, adding up "
                f"to the {size} rows held"
            )
        index.count[:n] = count
        index.start[:n] = np.concatenate([[0], np.cumsum(count)[:-1]]) if n else np.zeros(0, i64)
        if len(order) and (order.min() < 0 or order.max() >= size):
            raise MemoryFileError(f"{str(path)!r}: array 'cov_order' must hold row numbers in [0, {size})")
        index.order[:size] = order
        try:
            index.check()
        except ValueError as exc:
            raise MemoryFileError(f"{str(path)!r}: inconsistent row index ({exc})") from exc
        nn, nnd = arrays["cov_nearest"], arrays["cov_nearest_dist"]
        if n and (nn.min() < 0 or nn.max() >= n or (nn == np.arange(n)).any() or not (nnd >= 0).all()):
            raise MemoryFileError(
                f"{str(path)!r}: arrays 'cov_nearest' and 'cov_nearest_dist' must name another "
                f"node for each of the {n} nodes, at a distance of 0 or more"
            )
        self.nn[:n], self.nnd[:n] = nn, nnd
        self.index, self.seen, self.merges = index, seen, merges


def save_choice(choice: CoverageChoice, path: str | os.PathLike[str]) -> None:
    """Write the choice alone (no rows: a TorchRL storage holds them) to ``path`` (.npz)."""
    meta, arrays = choice.choice_state()
    head = {
        "kind": KIND,
        "version": FORMAT_VERSION,
        "state_dim": choice.state_dim,
        "capacity": choice.capacity,
        "rng": rng_state_json(choice.rng),
    }
    save_npz_atomic(path, head | meta, arrays)


def load_choice(path: str | os.PathLike[str]) -> CoverageChoice:
    """The choice :func:`save_choice` wrote, continuing exactly where it was."""
    with open_npz(path, KIND) as f:
        meta = f.meta
        check_format_version(path, meta, KIND, FORMAT_VERSION)
        try:
            dims: list[Any] = [meta.get("state_dim"), meta.get("capacity")]  # checked by the constructor
            choice = CoverageChoice(*dims, **CoverageChoice.choice_keywords(meta))
            choice.rng = rng_from_json(meta.get("rng"))
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, MemoryFileError):
                raise
            raise MemoryFileError(f"{str(path)!r} has an invalid CoverageChoice header ({exc})") from exc
        choice.restore_choice(path, f, meta)
        f.check_members()
    return choice
