"""GWR-R: the map-based replay memory of Hafez et al. (2023), Sections 3-4, Algorithm 2.

A Gamma-GWR network grows over the states it is shown: similar states merge into nodes, and
the actions and rewards between consecutive states live on directed temporal edges. Replay
draws a node and one of its successors. Equation numbers refer to the paper; where the paper
is vague, ``docs/algorithm.md`` says what is done and why.

Storage is preallocated arrays that grow by :data:`~mapreplay.memory.base.GROWTH`: positions
``(N, d)`` float32, contexts ``(N, K, d)`` in ``context_dtype`` (float16 halves them; they only
steer the BMU search), a few float32/int32 scalars per node; temporal edges are slabs
(:mod:`~mapreplay.memory.edges`), neighbourhood edges linked records
(:mod:`~mapreplay.memory.neighbours`). ``memory_report()`` gives every byte by part. The
best-matching-unit search (:mod:`~mapreplay.memory.search`) is exact over the stored values and
rules out whole cells of nodes by the triangle inequality.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mapreplay.memory.base import (
    Batch,
    MemoryFile,
    MemoryFileError,
    capacity_bound,
    check_batch_size,
    check_chain,
    check_dim,
    check_done,
    check_format_version,
    check_reward,
    check_vector,
    grown,
    header_int,
    open_npz,
    require_values,
    rng_from_json,
    rng_state_json,
    save_npz_atomic,
)
from mapreplay.memory.edges import SlabGraph
from mapreplay.memory.neighbours import NeighbourEdges
from mapreplay.memory.params import (  # noqa: F401  (re-exported: older imports name them here)
    CONTEXT_DTYPES,
    SAMPLING_MODES,
    ContextDtype,
    Sampling,
    Variant,
)
from mapreplay.memory.params import check_params as _check_params
from mapreplay.memory.search import CellIndex, brute_force, distances, next_context

FORMAT_VERSION = 2  # 1: positions and contexts in one float32 table, slab neighbour edges
# float16 holds +-65504; a context is a convex combination of inputs (and of the first two
# nodes, in [0, 1)), so inputs within this bound keep every context finite
FLOAT16_STATE_LIMIT = 65000.0
F16_WHY = ", which float16 contexts cannot hold; scale the observations or use context_dtype='float32'"
# The map's updates take differences of two stored float32 values (x - w_b, C_k - c_b,k), which
# overflow float32 (+-3.4e38) beyond +-1.7e38. Within +-1e38 every update is a convex
# combination of stored values and inputs (steps eps * h are in [0, 1]: see _check_params), so
# no stored value leaves +-1e38 by more than rounding, and distances are float64 sums: every
# value add accepts is handled exactly as a small one is. Files may hold up to STORED_LIMIT.
MAP_VALUE_LIMIT = 1e38
STORED_LIMIT = 1.5e38  # a loaded map's stored values: any difference of two stays below 3.4e38
FLOAT16_MAX = 65504.0  # a float16 map's positions and chain contexts feed its float16 contexts
MAP_WHY = (", the largest value a map takes: its updates subtract two stored float32 values, which "
           "overflows float32 beyond +-1.7e38")  # fmt: skip

_FIRST_CAPACITY = 64
# every per-node array, one row per node (grown, copied and swap-removed together; the search
# cells keep two more, see mapreplay.memory.search)
_NODE_ARRAYS = ("_w", "_ctx", "_h", "_done", "_src_list")


@dataclass
class _Chain:
    """One temporal stream (an environment): its previous BMU, the last ``next_state`` it
    was given and its global context ``C_1..C_K``."""

    prev: int  # BMU of the previous input, -1 when the next input starts an episode
    last: np.ndarray | None  # previous call's next_state, for episode-boundary detection
    context: np.ndarray = field(repr=False)  # (K, d)


class GWRReplay:
    """Map-based replay memory (GWR-R).

    Every parameter of the paper's Table 1 is a keyword with its default. ``len()`` is the
    number of nodes (the paper's memory size), ``nbytes`` what the memory really holds.
    ``variant="authors-code"`` behaves as the authors' published code where it departs from the
    paper (:mod:`~mapreplay.memory.variant`); ``sampling`` left unset is then edge-count.
    """

    KIND = "mapreplay.GWRReplay"
    _brute_below = 0  # maps smaller than this are searched by brute force (tests set it)

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        *,
        activation_threshold: float = 0.95,
        habituation_threshold: float = 0.8,
        tau_b: float = 0.3,
        tau_n: float = 0.1,
        kappa: float = 1.05,
        phi: float = 0.7,
        context_depth: int = 4,
        beta: float = 0.7,
        max_edge_age: int = 10,
        eps_b: float = 0.1,
        eps_n: float = 0.001,
        remove_isolated_nodes: bool = False,
        sampling: Sampling | None = None,
        strict_habituation: bool = False,
        context_dtype: ContextDtype = "float32",
        variant: Variant = "paper",
        seed: int | None = 0,
    ):
        self.state_dim = check_dim("state_dim", state_dim)
        self.action_dim = check_dim("action_dim", action_dim)
        self.params = _check_params(
            activation_threshold=activation_threshold,
            habituation_threshold=habituation_threshold,
            tau_b=tau_b,
            tau_n=tau_n,
            kappa=kappa,
            phi=phi,
            context_depth=context_depth,
            beta=beta,
            max_edge_age=max_edge_age,
            eps_b=eps_b,
            eps_n=eps_n,
            remove_isolated_nodes=remove_isolated_nodes,
            sampling=sampling,
            strict_habituation=strict_habituation,
            context_dtype=context_dtype,
            variant=variant,
        )
        p = self.params
        self._ctx_dtype = np.dtype(p["context_dtype"])
        self.a_T, self.h_T = p["activation_threshold"], p["habituation_threshold"]
        self._authors = p["variant"] == "authors-code"
        # the authors' train.py's "reset row": (final state, action 0, reset state, reward 0, done 0)
        self._reset_row = (np.zeros(self.action_dim, np.float32), 0.0, 0.0)
        self.K: int = p["context_depth"]
        # Gamma-GWR context weights: alpha_k = e^{-k} / sum_{i=0..K} e^{-i}
        e = np.exp(-np.arange(self.K + 1, dtype=np.float64))
        self.alpha = e / e.sum()  # float64: distances are computed in float64 (memory/search.py)

        self.rng = np.random.default_rng(seed)
        self.n = 0
        self._alloc_nodes(_FIRST_CAPACITY)
        self.cells = CellIndex(self.K + 1, self.state_dim, _FIRST_CAPACITY)
        self.temporal = SlabGraph(
            {"count": (np.int32, ()), "action": (np.float32, (self.action_dim,)), "reward": (np.float32, ())},
            node_capacity=_FIRST_CAPACITY,
        )
        self.neighbours = NeighbourEdges(node_capacity=_FIRST_CAPACITY)
        self._n_src = 0  # _src_list[:_n_src]: the nodes with an outgoing temporal edge
        self._trans_src = np.zeros(_FIRST_CAPACITY if p["sampling"] == "edge-count" else 0, np.int32)
        self._n_trans = 0  # linked transitions (= sum of T^C)
        self._chains: dict[int, _Chain] = {}
        self._nearest = 0  # the cell nearest the last input (where a node inserted for it goes)
        self._nodes_cache: tuple | None = None
        # Algorithm 2 line 1: start with two random nodes (uniform [0, 1)^d, as the authors' code)
        for _ in range(2):
            self._new_node(
                self.rng.random(self.state_dim).astype(np.float32),
                np.zeros((self.K, self.state_dim), np.float32),
                0.0,
            )

    # =========================================================================================
    # public API

    def add(
        self, state: Any, action: Any, next_state: Any, reward: float, done: float, chain: int = 0
    ) -> None:
        """Learn one transition (same call as sfujim/TD3's ``ReplayBuffer.add``).

        ``done`` is *terminated*. When ``state`` is not this chain's previous ``next_state``,
        an episode has begun: ``state`` is input first with no temporal edge (Algorithm 1,
        line 17), so a truncated episode breaks the chain without a fake transition.
        ``chain`` names the temporal stream (one per parallel environment). With
        ``variant="authors-code"`` that state is learned from the authors' "reset row" instead
        (done 0; linked from the final state with action 0, reward 0 unless it terminated).
        """
        if self._ctx_dtype == np.float16:
            lim, why = FLOAT16_STATE_LIMIT, F16_WHY
        else:
            lim, why = MAP_VALUE_LIMIT, MAP_WHY
        s = check_vector("state", state, self.state_dim, lim, why)
        a = check_vector("action", action, self.action_dim, MAP_VALUE_LIMIT, MAP_WHY)
        s2 = check_vector("next_state", next_state, self.state_dim, lim, why)
        r = check_reward(reward, MAP_VALUE_LIMIT, MAP_WHY)
        d = check_done(done)
        ch = self._chain(chain)
        if ch.last is None or not np.array_equal(ch.last, s):
            # Algorithm 1 line 17: an episode's first state, unlinked. The authors' code learns it
            # from its reset row instead: Eq. 1 with done 0, and linked from the final state with
            # action 0, reward 0 unless that episode terminated (ch.prev is then -1)
            self._input(s, ch, self._reset_row if self._authors else None)
        self._input(s2, ch, (a, r, d))
        ch.last = None if d else s2
        if d and self._authors:
            ch.prev = -1  # their code: no temporal edge leaves a terminal state

    def end_chain(self, chain: int = 0) -> None:
        """End ``chain``'s episode (e.g. a time-limit truncation): its next input is unlinked
        (``variant="authors-code"``: linked by the reset row unless the episode terminated)."""
        ch = self._chain(chain)
        ch.last = None
        if not self._authors:  # the authors' code links the next input with its reset row
            ch.prev = -1

    def sample(self, batch_size: int) -> Batch:
        """Draw ``batch_size`` transitions ``(s, a, s', r, d)`` from the map (Section 4).

        ``uniform-node`` (paper): ``s`` uniform over nodes with an outgoing temporal edge,
        then ``s'`` with probability ``T^C[s,s'] / sum_i T^C[s,i]``. ``edge-count`` (the
        authors' code): an edge with probability ``T^C[s,s'] / sum T^C``. Then
        ``a = T^A[s,s']``, ``r = T^R[s,s']``, ``d = d_{s'}``; states are node positions.
        """
        batch_size = check_batch_size(batch_size)
        if self._n_trans == 0:
            raise ValueError(
                "cannot sample from a GWRReplay with no transition yet: "
                "add at least one (state, action, next_state, reward, done)"
            )
        rng, T = self.rng, self.temporal
        if self.params["sampling"] == "uniform-node":
            src = self._src_list[rng.integers(0, self._n_src, size=batch_size)]
        else:  # a node drawn in proportion to its outgoing count: a uniform linked transition
            src = self._trans_src[rng.integers(0, self._n_trans, size=batch_size)]
        starts, degs = T.start[src], T.deg[src]
        width = int(degs.max())
        if width == 1:
            slot = starts
        else:  # successor j of s with probability T^C[s,j] / sum_i T^C[s,i]
            offs = np.arange(width)
            idx = np.minimum(starts[:, None] + offs, T.used - 1)
            counts = np.where(offs < degs[:, None], T.data["count"][idx], 0).cumsum(axis=1)
            u = rng.integers(0, counts[:, -1])
            slot = starts + (counts <= u[:, None]).sum(axis=1)
        dst = T.nbr[slot]
        return Batch(
            self._w[src],
            T.data["action"][slot],
            self._w[dst],
            T.data["reward"][slot][:, None],
            self._done[dst][:, None],
        )

    def __len__(self) -> int:
        return self.n

    @property
    def num_edges(self) -> int:
        """Temporal edges (distinct ``i -> j`` pairs)."""
        return self.temporal.live

    @property
    def num_transitions(self) -> int:
        """Transitions linked into the map so far (the sum of ``T^C``)."""
        return self._n_trans

    @property
    def nbytes(self) -> int:
        """Bytes held: node arrays, both edge structures, sampling indexes, chain states
        (allocated capacity included; :meth:`memory_report` splits them by part)."""
        return (
            sum(getattr(self, k).nbytes for k in _NODE_ARRAYS)
            + self.cells.nbytes
            + self.temporal.nbytes
            + self.neighbours.nbytes
            + self._trans_src.nbytes
            + self._chain_nbytes()
        )

    def memory_report(self) -> dict[str, int]:
        """Bytes by part, summing exactly to :attr:`nbytes`: what the ``n`` nodes and the live
        edges hold, and the allocated capacity not (yet) holding anything."""
        n, K, d = self.n, self.K, self.state_dim
        ctx_item = self._ctx_dtype.itemsize
        f32 = 4
        report = {
            "positions": n * d * f32,
            "contexts": n * K * d * ctx_item,
            "node scalars": n * 2 * f32,  # habituation h, done estimate d
            "temporal edges": self.temporal.used_nbytes(n),
            "neighbourhood edges": self.neighbours.used_nbytes(n),
            # the search cells (two int32 per node, centres and radii per cell); the source list
            # and, for edge-count sampling, one entry per linked transition
            "search and sampling indexes": self.cells.used_nbytes(n) + self._n_src * 4 + self._n_trans * 4
            * (self.params["sampling"] == "edge-count"),
            "chains": self._chain_nbytes(),
        }
        T, nb = self.temporal, self.neighbours
        cap = len(self._h)
        per_node = d * f32 + K * d * ctx_item + 2 * f32
        report["unused capacity"] = (
            (cap - n) * per_node
            + self.cells.nbytes - self.cells.used_nbytes(n)
            + (cap - self._n_src) * 4  # source list
            + (len(T.start) - n) * 12
            + (len(T.nbr) - T.live) * T.slot_nbytes  # slack in slabs, dead slots, the free tail
            + (len(nb.head) - n) * 4
            + (len(nb.age) - nb.count) * 20  # free and not yet used edge records
            + (len(self._trans_src) - self._n_trans * (self.params["sampling"] == "edge-count")) * 4
        )
        return report

    def _chain_nbytes(self) -> int:
        return sum(
            c.context.nbytes + (c.last.nbytes if c.last is not None else 0) for c in self._chains.values()
        )

    @property
    def positions(self) -> np.ndarray:
        """Read-only view of the node positions ``w`` (N, d)."""
        v = self._w[: self.n]
        v.flags.writeable = False
        return v

    # =========================================================================================
    # one input state (Algorithm 2)

    def _input(self, x: np.ndarray, ch: _Chain, link: tuple[np.ndarray, float, float] | None) -> None:
        C = ch.context
        target = np.concatenate([x[None], C])  # (K+1, d): what w_j, c_{j,1..K} are measured against
        b, s, dist_b = self._bmus(target)  # line 5
        activation = math.exp(-dist_b)  # a_b = exp(-dist)
        h_b = float(self._h[b])
        habituated = h_b < self.h_T if self.params["strict_habituation"] else h_b <= self.h_T
        done = link[2] if link is not None else 0.0
        insert = activation < self.a_T and habituated  # line 6
        if insert:
            node = self._new_node(x, C, done, self._nearest)  # line 7: w_r = x, d_r = d_t (Eq. 2)
            if self._authors:  # their code: r gets no edge, and the edge b - s is made, not dropped
                self.neighbours.connect(b, s)
            else:
                self.neighbours.connect(node, b)  # line 8
                self.neighbours.connect(node, s)
                self.neighbours.disconnect(b, s)
        else:
            node = b
            if self._authors:  # their code: line 11 removes the edge b - s
                self.neighbours.disconnect(b, s)
            else:
                self.neighbours.connect(b, s)  # line 11: create or reset (age 0)
            self._adapt(b, target)  # lines 12 and 15
            if link is not None:  # line 13, Eq. 1: d_b <- phi * d_t + (1 - phi) * d_b
                phi = self.params["phi"]
                self._done[b] = phi * done + (1.0 - phi) * self._done[b]
        if link is not None and ch.prev >= 0:
            self._link(ch.prev, node, link[0], link[1])  # lines 9c / 13, Eqs. 3-5
        self._update_context(ch, node)  # line 17
        ch.prev = node
        if not insert and self._authors:  # their code: each neighbour update removed its edge
            self.neighbours.disconnect_all(b)
        elif not insert:  # line 14: age b's edges, drop old ones, then (optionally) lone nodes
            partners = self.neighbours.age_and_prune(b, self.params["max_edge_age"])
            if self.params["remove_isolated_nodes"] and partners:
                lone = {j for j in partners if self.neighbours.degree(j) == 0}
                for j in sorted(lone, reverse=True):  # descending: a swap never moves a pending one
                    self._remove_node(j)

    def _adapt(self, b: int, target: np.ndarray) -> None:
        """Move the BMU and its neighbours toward the input, then habituate them."""
        p = self.params
        nbrs = self.neighbours.neighbours(b)
        w, ctx, h = self._w, self._ctx, self._h
        x, C = target[0], target[1:]
        # w_b += eps_B * h_b * (x - w_b);  c_{b,k} += eps_B * h_b * (C_k - c_{b,k})
        # (float32 arithmetic; a float16 context is rounded once, when stored)
        step_b = np.float32(p["eps_b"]) * h[b]
        w[b] += step_b * (x - w[b])
        ctx[b] += step_b * (C - ctx[b])
        # every neighbour n: w_n += eps_N * h_n * (x - w_n), same for its contexts
        if len(nbrs):
            step_n = np.float32(p["eps_n"]) * h[nbrs]
            w[nbrs] += step_n[:, None] * (x - w[nbrs])
            ctx[nbrs] += step_n[:, None, None] * (C - ctx[nbrs])
        self.cells.moved(np.append(nbrs, b), self._nodes())  # the search's bounds cover them again
        # habituation: h <- h + tau * kappa * (1 - h) - tau  (tau_B for b, tau_N for neighbours)
        tb, tn, kappa = p["tau_b"], p["tau_n"], p["kappa"]
        h[b] += np.float32(tb * kappa) * (1 - h[b]) - np.float32(tb)
        if len(nbrs):
            h[nbrs] += np.float32(tn * kappa) * (1 - h[nbrs]) - np.float32(tn)

    def _link(self, p: int, j: int, action: np.ndarray, reward: float) -> None:
        """Temporal edge ``p -> j``: Eq. 3 ``T^C += 1``; Eqs. 4-5 average action and reward
        (the first time they are set to ``a_t``, ``r_t``)."""
        T = self.temporal
        first = T.deg[p] == 0  # p had no outgoing edge: it becomes a source
        slot = T.find(p, j)
        if slot < 0:
            T.append(p, j, count=1, action=action, reward=reward)  # T^A(1) = a_t, T^R(1) = r_t
        else:
            phi = np.float32(self.params["phi"])
            T.data["count"][slot] += 1  # Eq. 3
            acts = T.data["action"]
            acts[slot] = phi * action + (1 - phi) * acts[slot]  # Eq. 4
            T.data["reward"][slot] = phi * np.float32(reward) + (1 - phi) * T.data["reward"][slot]  # Eq. 5
        if first:
            self._push_source(p)
        if self.params["sampling"] == "edge-count":
            if self._n_trans == len(self._trans_src):
                self._trans_src = _grown(self._trans_src, grown(len(self._trans_src), self._n_trans + 1))
            self._trans_src[self._n_trans] = p
        self._n_trans += 1

    def _update_context(self, ch: _Chain, b: int) -> None:
        """Global context for the next input (Gamma-GWR), from b's values after this step:
        C_1 = beta * c_{b,1} + (1 - beta) * w_b;  C_k = beta * c_{b,k} + (1 - beta) * c_{b,k-1}."""
        if self.K == 0:
            return
        ch.context = np.empty((self.K, self.state_dim), np.float32)
        next_context(*self._nodes(), b, np.float32(self.params["beta"]), ch.context)

    # =========================================================================================
    # best-matching units

    def _nodes(self) -> tuple:
        """The node tables as the search kernels take them (kept while the tables are)."""
        cached = self._nodes_cache
        if cached is None or cached[0] is not self._w or cached[1] is not self._ctx:
            cached = self._nodes_cache = (self._w, self._ctx, self.cells.arrays(self._w, self._ctx))
        return cached[2]

    def _dist(self, target: np.ndarray, rows: np.ndarray | slice) -> np.ndarray:
        """Gamma-GWR distance of the nodes ``rows``, in float64:
        ``alpha_0 ||x - w_j|| + sum_k alpha_k ||C_k - c_{j,k}||`` (Euclidean, not squared)."""
        idx = np.arange(self.n)[rows] if isinstance(rows, slice) else np.asarray(rows, np.int64)
        return distances(target.astype(np.float64), *self._nodes(), self.alpha, idx)

    def _bmus(self, target: np.ndarray) -> tuple[int, int, float]:
        """Exact BMU and second BMU (ties to the lower index), and the BMU's distance; also
        notes the search cell whose position centre is nearest, where a node inserted for this
        input goes
        (:mod:`mapreplay.memory.search` says how, and why it is exact)."""
        T = target.astype(np.float64)
        b, s, dist, self._nearest = self.cells.search(T, self._nodes(), self.alpha)
        if self.n < self._brute_below:  # tests compare the two
            b, s, dist = brute_force(T, *self._nodes(), self.alpha, self.n)
        return b, s, dist

    # =========================================================================================
    # node storage

    def _alloc_nodes(self, cap: int) -> None:
        """Fresh node arrays of ``cap`` rows (see :data:`_NODE_ARRAYS`)."""
        d, K = self.state_dim, self.K
        self._w = np.zeros((cap, d), np.float32)  # positions w_j
        self._ctx = np.zeros((cap, K, d), self._ctx_dtype)  # contexts c_{j,1..K}
        self._h = np.ones(cap, np.float32)  # habituation
        self._done = np.zeros(cap, np.float32)  # done estimates d_j (Eqs. 1-2)
        self._src_list = np.zeros(cap, np.int32)  # nodes with an outgoing temporal edge

    def _grow_nodes(self, need: int) -> None:
        old, new = len(self._h), grown(len(self._h), need)
        keep = {k: getattr(self, k) for k in _NODE_ARRAYS}
        self._alloc_nodes(new)
        for k, arr in keep.items():
            getattr(self, k)[:old] = arr
        self.cells.grow_nodes(new)
        self.temporal.grow_nodes(new)
        self.neighbours.grow_nodes(new)

    def _new_node(self, x: np.ndarray, C: np.ndarray, done: float, cell: int = 0) -> int:
        if self.n == len(self._h):
            self._grow_nodes(self.n + 1)
        r = self.n
        self._w[r] = x
        self._ctx[r] = C  # c_{r,k} = C_k
        self._h[r] = 1.0
        self._done[r] = done  # Eq. 2
        self.n += 1
        self.cells.insert(r, cell, self._nodes(), self.alpha, self.n)
        return r

    def _build_cells(self, n: int) -> None:
        """Put nodes 0..n-1 into search cells as if they had been inserted in that order."""
        nodes = self._nodes()
        for j in range(n):
            T = np.concatenate([self._w[j][None], self._ctx[j].astype(np.float32)]).astype(np.float64)
            cell = int(self.cells.search(T, nodes, self.alpha)[3]) if j else 0
            self.cells.insert(j, cell, nodes, self.alpha, j + 1)

    def _out_count(self, j: int) -> int:
        """sum_i T^C[j, i]: the transitions linked out of ``j``."""
        return int(self.temporal.data["count"][self.temporal.slots(j)].sum())

    def _push_source(self, j: int) -> None:
        self._src_list[self._n_src] = j
        self._n_src += 1

    def _source_pos(self, j: int) -> int:
        # O(N); only node removal asks, and the map keeps no per-node position for it
        return int(np.flatnonzero(self._src_list[: self._n_src] == j)[0])

    def _drop_source(self, j: int) -> None:
        pos = self._source_pos(j)
        self._src_list[pos] = self._src_list[self._n_src - 1]  # the last source takes the hole
        self._n_src -= 1

    def _drop_transitions(self, src: int, count: int) -> None:
        """Forget ``count`` linked transitions that left ``src`` (edge-count sampling index)."""
        self._n_trans -= count
        if self.params["sampling"] != "edge-count":
            return
        live = self._trans_src[: self._n_trans + count]
        hits = np.flatnonzero(live == src)[:count]
        keep = np.ones(len(live), bool)
        keep[hits] = False
        kept = live[keep]
        self._trans_src[: len(kept)] = kept

    def _remove_node(self, r: int) -> None:
        """Remove node ``r`` and its temporal edges (Algorithm 2 line 14); the last node
        takes its index, and every structure that named it is renamed."""
        T = self.temporal
        # temporal edges into r
        slots, _ = T.live_slots()
        into = slots[T.nbr[slots] == r]
        srcs = T.sources()[T.nbr[slots] == r]
        for p, slot in zip(srcs.tolist(), into.tolist()):
            if p == r:
                continue  # a self-loop goes with r's own edges below
            c = int(T.data["count"][slot])
            T.remove(p, r)
            self._drop_transitions(p, c)
            if T.deg[p] == 0:
                self._drop_source(p)
        # temporal edges out of r
        if T.deg[r] > 0:
            self._drop_transitions(r, self._out_count(r))
            self._drop_source(r)
        T.clear(r)
        for ch in self._chains.values():
            if ch.prev == r:
                ch.prev = -1  # the chain's next input cannot link to a node that is gone
        last = self.n - 1
        self.cells.remove(r, last)
        if r != last:  # swap-remove: move the last node into the hole
            for k in _NODE_ARRAYS:
                if k != "_src_list":
                    arr = getattr(self, k)
                    arr[r] = arr[last]
            if T.deg[last] > 0:
                self._src_list[self._source_pos(last)] = r
            T.move_node(last, r)
            self.neighbours.move_node(last, r)
            if self.params["sampling"] == "edge-count":
                ts = self._trans_src[: self._n_trans]
                ts[ts == last] = r
            for ch in self._chains.values():
                if ch.prev == last:
                    ch.prev = r
        self.n -= 1

    def _chain(self, chain: Any) -> _Chain:
        chain = check_chain(chain)
        ch = self._chains.get(int(chain))
        if ch is None:
            ch = _Chain(-1, None, np.zeros((self.K, self.state_dim), np.float32))
            self._chains[int(chain)] = ch
        return ch

    # =========================================================================================
    # persistence: one .npz, no pickle

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the whole memory, its random state included, atomically to ``path`` (.npz)."""
        n = self.n
        ids = sorted(self._chains)
        chains = [self._chains[i] for i in ids]
        arrays: dict[str, np.ndarray] = {
            "w": self.positions,
            "ctx": self._ctx[:n],
            "h": self._h[:n],
            "done": self._done[:n],
            "src_list": self._src_list[: self._n_src],
            "trans_src": self._trans_src[: self._n_trans],
            "chain_id": np.array(ids, np.int64),
            "chain_prev": np.array([c.prev for c in chains], np.int64),
            "chain_has_last": np.array([c.last is not None for c in chains], bool),
            "chain_last": np.array(
                [c.last if c.last is not None else np.zeros(self.state_dim, np.float32) for c in chains],
                np.float32,
            ).reshape(len(ids), self.state_dim),
            "chain_context": np.array([c.context for c in chains], np.float32).reshape(
                len(ids), self.K, self.state_dim
            ),
        }
        arrays.update(self.temporal.state("t_", n))
        arrays.update(self.neighbours.state(n))
        arrays.update(self.cells.state(n))
        meta = {
            "kind": self.KIND,
            "version": FORMAT_VERSION,
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "params": self.params,
            "n": n,
            "n_transitions": self._n_trans,
            # capacities, so that a loaded memory grows (and reports nbytes) as this one would
            "node_capacity": len(self._h),
            "trans_capacity": len(self._trans_src),
            "rng": rng_state_json(self.rng),
        }
        save_npz_atomic(path, meta, arrays)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> GWRReplay:
        """Read a memory written by :meth:`save` (any format version this code knows: older
        ones are migrated and continue exactly as they would have); ``MemoryFileError`` (a
        ``ValueError``) if the file is not one, or is damaged. Every header field, every
        member's shape and dtype (from its .npy header, before it is read) and every capacity is
        checked before anything is allocated, and every value add would refuse is refused."""
        with open_npz(path, cls.KIND) as f:
            return cls._load(path, f)

    @classmethod
    def _load(cls, path: Any, f: MemoryFile) -> GWRReplay:
        meta = f.meta
        version = check_format_version(path, meta, "GWRReplay", FORMAT_VERSION)
        # -- the header ---------------------------------------------------------------------
        try:
            d = check_dim("state_dim", meta.get("state_dim"))
            A = check_dim("action_dim", meta.get("action_dim"))
            params = meta.get("params")
            if not isinstance(params, dict):
                raise ValueError(f"header field 'params' must be an object; got {params!r}")
            probe = cls(1, 1, **params)  # the keywords, judged as the constructor judges them
            n = header_int(meta, "n", 2)  # a map starts with 2 nodes and never has fewer
            n_trans = header_int(meta, "n_transitions", 0, 2**62)
            node_cap = header_int(meta, "node_capacity", 0)
            trans_cap = header_int(meta, "trans_capacity", 0)
            rng = rng_from_json(meta.get("rng"))
        except (KeyError, TypeError, ValueError) as exc:
            raise MemoryFileError(f"{str(path)!r} has an invalid GWRReplay header ({exc})") from exc
        K, p = probe.K, probe.params
        ctx_dtype = probe._ctx_dtype
        edge_count = p["sampling"] == "edge-count"
        removal = p["remove_isolated_nodes"]  # the only way a map's contents shrink
        # -- every member's declared shape and dtype, before any is read ---------------------
        f.require({"chain_id": (None,), "t_nbr": (None,), "nb_age": (None,)})
        n_chain, used, records = (f.declared[k].shape[0] for k in ("chain_id", "t_nbr", "nb_age"))
        i32, i64, f32 = np.int32, np.int64, np.float32
        spec: dict[str, tuple[tuple[int | None, ...], Any]] = {
            "w": ((n, d), f32), "ctx": ((n, K, d), ctx_dtype), "h": ((n,), f32), "done": ((n,), f32),
            "src_list": ((None,), i32), "trans_src": ((None,), i32),
            "chain_id": ((n_chain,), i64), "chain_prev": ((n_chain,), i64),
            "chain_has_last": ((n_chain,), bool),
            "chain_last": ((n_chain, d), f32), "chain_context": ((n_chain, K, d), f32),
            "t_start": ((n,), i32 if version >= 2 else i64), "t_deg": ((n,), i32), "t_cap": ((n,), i32),
            "t_nbr": ((used,), i32), "t_count": ((used,), i32), "t_action": ((used, A), f32),
            "t_reward": ((used,), f32), "t_arena": ((), i64),
        }  # fmt: skip
        if version == 1:
            f.require({"nb_nbr": (None,)})
            nb_used = f.declared["nb_nbr"].shape[0]
            spec.update({
                "out_total": ((n,), i64), "nb_start": ((n,), i64), "nb_deg": ((n,), i32),
                "nb_cap": ((n,), i32),
                "nb_nbr": ((nb_used,), i32), "nb_eid": ((nb_used,), i32), "nb_age": ((records,), i32),
                "nb_arena": ((), i64),
            })  # fmt: skip
        else:
            f.require({"cell_head": (None,)})
            k = f.declared["cell_head"].shape[0]
            spec.update({
                "nb_head": ((n,), i32), "nb_ends": ((records, 2), i32), "nb_next": ((records, 2), i32),
                "nb_age": ((records,), i32), "nb_meta": ((3,), i64),
                "cell_of": ((n,), i32), "cell_next": ((n,), i32), "cell_head": ((k,), i32),
                "cell_capacity": ((), i64), "cell_centres": ((k, K + 1, d), np.float64),
                "cell_radii": ((k, K + 1), np.float64), "cell_count": ((k,), i32), "cell_moves": ((k,), i32),
            })  # fmt: skip
        # read: each member's declared size matches its bytes in the file, so this reads at most
        # the file's size; the memory's own arrays are allocated only below, once bounded
        arrays = dict(f.read({k: v[0] for k, v in spec.items()}, {k: v[1] for k, v in spec.items()}))
        try:
            node_cap, trans_cap = _capacities(path, arrays, version, n, n_trans, node_cap, trans_cap,
                                              edge_count, removal)  # fmt: skip
            _check_values(path, arrays, p, ctx_dtype)
            mem = cls(d, A, **params)
            mem._alloc_nodes(node_cap)
            mem.n = n
            mem._w[:n], mem._ctx[:n] = arrays["w"], arrays["ctx"]
            mem._h[:n], mem._done[:n] = arrays["h"], arrays["done"]
            mem.temporal.restore("t_", arrays, n, node_cap)
            T = mem.temporal
            live, _ = T.live_slots()
            counts = T.data["count"][live]
            if len(counts) and counts.min() < 1:
                raise ValueError(f"array 't_count' must be at least 1 on every edge (it counts transitions); "
                                 f"it holds {int(counts.min())}")  # fmt: skip
            if version == 1:
                T.compact(tight=True)
                mem.neighbours = NeighbourEdges.from_pairs(_v1_neighbour_pairs(arrays, n), n, node_cap)
            else:
                mem.neighbours.restore(arrays, n, node_cap)
                live_age = mem.neighbours.age[mem.neighbours.live_records(n)]
                rule = f"must lie in [0, max_edge_age = {p['max_edge_age']}] on every live edge"
                require_values(path, "nb_age", live_age, 0, p["max_edge_age"], rule)
            src = arrays["src_list"].astype(np.int64)
            if len(src) and (src.min() < 0 or src.max() >= n):
                raise ValueError("array 'src_list' names nodes that do not exist")
            mem._src_list[: len(src)] = src
            mem._n_src = len(src)
            counts = T.data["count"][T.live_slots()[0]]  # (format 1: compacted, same order)
            out = np.bincount(T.sources(), counts, minlength=n)[:n].astype(np.int64)
            if sorted(src.tolist()) != np.flatnonzero(T.deg[:n] > 0).tolist():
                raise ValueError("array 'src_list' does not list exactly the nodes with temporal edges")
            if version == 1 and not np.array_equal(arrays["out_total"], out):
                raise ValueError("edge counts do not match the stored totals")
            if int(out.sum()) != n_trans:
                raise ValueError("edge counts do not add up to the number of transitions")
            ts = arrays["trans_src"]
            if edge_count:
                if len(ts) != n_trans:
                    raise ValueError("array 'trans_src' does not hold one entry per linked transition")
                if len(ts) and (ts.min() < 0 or ts.max() >= n):
                    raise ValueError("array 'trans_src' names nodes that do not exist")
                if not np.array_equal(np.bincount(ts, minlength=n)[:n], out):
                    raise ValueError("array 'trans_src' does not match the edge counts")
                mem._trans_src = np.zeros(trans_cap, np.int32)
                mem._trans_src[: len(ts)] = ts
            mem._n_trans = n_trans
            mem.cells = CellIndex(K + 1, d, node_cap)
            if version == 1:  # format 1 had no search cells: build them, node by node
                mem._build_cells(n)
            else:
                mem.cells.restore(arrays, n, node_cap)
                if not mem.cells.covers(mem._nodes(), n):
                    raise ValueError("the search cells' radii do not cover their members")
            mem._chains = {}
            ids = arrays["chain_id"]
            if len(ids) and (ids.min() < 0 or len(np.unique(ids)) != len(ids)):
                raise ValueError("array 'chain_id' must hold distinct non-negative chain ids")
            for i, cid in enumerate(ids.tolist()):
                prev = int(arrays["chain_prev"][i])
                if not -1 <= prev < n:
                    raise ValueError(f"chain {cid} points at node {prev}, which does not exist")
                last = arrays["chain_last"][i].copy() if arrays["chain_has_last"][i] else None
                mem._chains[int(cid)] = _Chain(prev, last, arrays["chain_context"][i].copy())
            mem.rng = rng
        except (ValueError, IndexError) as exc:
            if isinstance(exc, MemoryFileError):
                raise
            raise MemoryFileError(f"{str(path)!r} is not a consistent GWRReplay file ({exc})") from exc
        return mem

    def __repr__(self) -> str:
        return (
            f"GWRReplay(nodes={self.n}, edges={self.num_edges}, transitions={self._n_trans}, "
            f"a_T={self.a_T}, h_T={self.h_T}, K={self.K})"
        )


def _v1_neighbour_pairs(arrays: dict[str, np.ndarray], n: int) -> list[tuple[int, int, int]]:
    """Format 1's neighbourhood edges (a slab graph listing each edge at both ends, with an
    edge id into an age table) as ``(i, j, age)``, once each."""
    g = SlabGraph({"eid": (np.int32, ())})
    g.restore("nb_", arrays, n, n)
    slots, _ = g.live_slots()
    src, dst, eid = g.sources(), g.nbr[slots], g.data["eid"][slots]
    age = arrays["nb_age"]
    if len(eid) and (eid.min() < 0 or eid.max() >= len(age)):
        raise ValueError("neighbourhood edges refer to unknown edge ids")
    once = src < dst
    return [(int(i), int(j), int(age[e])) for i, j, e in zip(src[once], dst[once], eid[once])]


def _capacities(
    path: Any, arrays: dict[str, np.ndarray], version: int, n: int, n_trans: int, node_cap: int,
    trans_cap: int, edge_count: bool, removal: bool,
) -> tuple[int, int]:  # fmt: skip
    """The node and transition-index capacities to load with, after every capacity the file
    claims is checked against what the growth policy can have given its contents
    (:func:`~mapreplay.memory.base.capacity_bound`); ``arrays``' arena and record capacities are
    replaced by the ones to load with. A claim above the bound is refused, except where the map
    can have shrunk since it grew (``remove_isolated_nodes``: nodes and their transitions go),
    where it is lowered to the bound: a loaded map never holds more than its contents justify."""

    def bounded(name: str, claim: int, need: int, bound: int, shrinks: bool, what: str) -> int:
        if not need <= claim < 2**31:
            raise MemoryFileError(f"{str(path)!r}: {name} is {claim}, which does not fit {need} {what} "
                                  "(expected at least that, below 2**31)")  # fmt: skip
        if claim <= bound:
            return claim
        if shrinks:
            return bound
        raise MemoryFileError(
            f"{str(path)!r}: {name} is {claim}, more than the growth policy gives {need} {what} "
            f"(at most {bound}); the file is damaged"
        )

    used = len(arrays["t_nbr"])
    arena = int(arrays["t_arena"])
    if version == 1:  # format 1 doubled its arrays; migration packs them: load only what is held
        bounded("array 't_arena'", arena, used, 2**31 - 1, True, "edge slots")
        nb_arena = int(arrays["nb_arena"])
        bounded("array 'nb_arena'", nb_arena, len(arrays["nb_nbr"]), 2**31 - 1, True, "edge slots")
        arrays["t_arena"] = np.array(used, np.int64)
        arrays["nb_arena"] = np.array(len(arrays["nb_nbr"]), np.int64)
        return n, n_trans * edge_count
    # nodes: from _FIRST_CAPACITY, grown to hold n (never fewer, unless nodes were removed)
    node_cap = bounded("header field 'node_capacity'", node_cap, n, capacity_bound(_FIRST_CAPACITY, n),
                       removal, "nodes")  # fmt: skip
    # transition index (edge-count only): from _FIRST_CAPACITY, grown to hold n_trans
    if edge_count:
        trans_cap = bounded("header field 'trans_capacity'", trans_cap, n_trans,
                            capacity_bound(_FIRST_CAPACITY, n_trans), removal, "transitions")  # fmt: skip
    elif trans_cap != 0:
        raise MemoryFileError(f"{str(path)!r}: header field 'trans_capacity' is {trans_cap}; a map that "
                              "samples uniform-node keeps no transition index (0)")  # fmt: skip
    # temporal arena: from 16 slots. A grow needs the slots in use plus the moving slab's new
    # size; in use are the slabs (S = sum of t_cap) and dead slots that slab moves left
    # behind, at most 2 S (a slab grows by at least 1.5 at each move, so the slabs a node left
    # add up to at most twice the one it has); so need <= 3 S, and S never falls without removal
    S = int(arrays["t_cap"].astype(np.int64).sum())
    arena = bounded("array 't_arena'", arena, used, max(used, capacity_bound(16, 3 * S)), removal,
                    f"edge slots in slabs of {S}")  # fmt: skip
    arrays["t_arena"] = np.array(arena, np.int64)
    # neighbourhood records: from 16, grown to hold every record ever handed out (all saved)
    records = len(arrays["nb_age"])
    meta = arrays["nb_meta"].copy()
    meta[0] = bounded("array 'nb_meta' (its capacity)", int(meta[0]), records, capacity_bound(16, records),
                      False, "edge records")  # fmt: skip
    arrays["nb_meta"] = meta
    # search cells: from 4, grown to hold every cell ever made (cells are never dropped)
    k = len(arrays["cell_head"])
    cells = bounded("array 'cell_capacity'", int(arrays["cell_capacity"]), max(k, 1), capacity_bound(4, k),
                    False, "search cells")  # fmt: skip
    arrays["cell_capacity"] = np.array(cells, np.int64)
    return node_cap, trans_cap


def _check_values(path: Any, arrays: dict[str, np.ndarray], p: dict[str, Any], ctx_dtype: np.dtype) -> None:
    """Every stored value within what add accepts or what the map's updates make of it."""
    half = ctx_dtype == np.float16
    lim = FLOAT16_MAX if half else STORED_LIMIT  # positions and chain contexts feed the contexts
    rule = f"must be finite and within +-{lim:g}" + (" (float16 contexts)" if half else "")
    for name in ("w", "ctx", "chain_last", "chain_context"):
        require_values(path, name, arrays[name], -lim, lim, rule)
    for name in ("t_action", "t_reward"):
        require_values(path, name, arrays[name], -STORED_LIMIT, STORED_LIMIT,
                       f"must be finite and within +-{STORED_LIMIT:g}")  # fmt: skip
    # h stays in [0, 1] (_check_params; h reaches 0 when kappa = 1); done estimates average 0/1
    require_values(path, "h", arrays["h"], 0.0, 1.0, "(habituation) must lie in [0, 1]")
    require_values(path, "done", arrays["done"], 0.0, 1.0, "(done estimates) must lie in [0, 1]")


def _top2(dist: np.ndarray, idx: np.ndarray | None) -> tuple[int, int, float]:
    """Smallest and second-smallest entries (first occurrence wins a tie)."""
    b = int(dist.argmin())
    best = float(dist[b])
    dist[b] = np.inf
    s = int(dist.argmin())
    if idx is not None:
        return int(idx[b]), int(idx[s]), best
    return b, s, best


def _grown(arr: np.ndarray, size: int) -> np.ndarray:
    out = np.zeros(size, arr.dtype)
    out[: len(arr)] = arr
    return out
