"""GWR-R: the map-based replay memory of Hafez et al. (2023), Sections 3-4, Algorithm 2.

A Gamma-GWR network grows over the states it is shown: similar states merge into nodes, and
the actions and rewards between consecutive states live on directed temporal edges. Replay
draws a node and one of its successors. Equation numbers refer to the paper; where the paper
is vague, ``docs/algorithm.md`` says what is done and why.

This module is Algorithm 2 and the public API; each structure it drives has its own owner:
the per-node arrays (positions ``w``, contexts in ``context_dtype``, habituation, done
estimates: :mod:`~mapreplay.memory.map.nodes`), temporal edges (slabs,
:mod:`~mapreplay.memory.map.edges`), neighbourhood edges (:mod:`~mapreplay.memory.map.neighbours`), the
exact best-matching-unit search over cells of nodes (:mod:`~mapreplay.memory.map.search`), the
sampling index (:mod:`~mapreplay.memory.map.samplers`), the chains
(:mod:`~mapreplay.memory.map.chains`), the file (:mod:`~mapreplay.memory.map.gwr_file`), and
keeping them in step as nodes come and go (:mod:`~mapreplay.memory.map.storage`). Arrays grow
by :data:`~mapreplay.memory.base.GROWTH`; ``memory_report()`` gives every byte by part.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from mapreplay.memory.base import Batch
from mapreplay.memory.checks import (
    check_batch_size,
    check_dim,
    check_done,
    check_reward,
    check_vector,
    same_vector,
)
from mapreplay.memory.map import gwr_file
from mapreplay.memory.map.chains import Chains
from mapreplay.memory.map.edges import SlabGraph
from mapreplay.memory.map.gwr_file import FLOAT16_MAX, FORMAT_VERSION, STORED_LIMIT  # noqa: F401  (re-exported)
from mapreplay.memory.map.inputs import Inputs
from mapreplay.memory.map.neighbours import NeighbourEdges
from mapreplay.memory.map.nodes import NodeTable, node_columns
from mapreplay.memory.map.params import (  # noqa: F401  (re-exported: older imports name them here)
    CONTEXT_DTYPES,
    F16_WHY,
    FLOAT16_STATE_LIMIT,
    GWR_KEYS,
    MAP_VALUE_LIMIT,
    MAP_WHY,
    SAMPLING_MODES,
    ContextDtype,
    GWRParams,
    Sampling,
    Variant,
    check_params,
)
from mapreplay.memory.map.samplers import Sampler, gather_batch, make_sampler
from mapreplay.memory.map.search import CellIndex
from mapreplay.memory.map.search.distance import brute_force, distances
from mapreplay.memory.map.storage import first_capacities


class GWRReplay(Inputs):
    """Map-based replay memory (GWR-R).

    Every parameter of the paper's Table 1 is a keyword with its default. ``len()`` is the
    number of nodes (the paper's memory size), ``nbytes`` what the memory really holds.
    ``variant="authors-code"`` behaves as the authors' published code where it departs from the
    paper (:mod:`~mapreplay.memory.map.variant`); ``sampling`` left unset is then edge-count.
    """

    KIND = "mapreplay.GWRReplay"
    _brute_below = 0  # maps smaller than this are searched by brute force (tests; the coverage map)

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
        keywords = locals()  # the GWR-R keywords above, named as GWRParams names them
        self.state_dim = check_dim("state_dim", state_dim)
        self.action_dim = check_dim("action_dim", action_dim)
        self.params = check_params(**{k: keywords[k] for k in GWR_KEYS})  # a plain dict, as saved
        self.gwr_params = GWRParams(**self.params)  # the same values, checked once above
        p = self.params
        self._ctx_dtype = np.dtype(p["context_dtype"])
        half = self._ctx_dtype == np.float16
        self._state_limit = (FLOAT16_STATE_LIMIT, F16_WHY) if half else (MAP_VALUE_LIMIT, MAP_WHY)
        self._authors = p["variant"] == "authors-code"
        self._setup_inputs()  # the compiled input's constants (memory/map/inputs.py)
        self.a_T, self.h_T = p["activation_threshold"], p["habituation_threshold"]
        # the authors' train.py's "reset row": (final state, action 0, reset state, reward 0, done 0)
        self._reset_row = (np.zeros(self.action_dim, np.float32), 0.0, 0.0)
        self.K: int = p["context_depth"]
        # Gamma-GWR context weights: alpha_k = e^{-k} / sum_{i=0..K} e^{-i}
        e = np.exp(-np.arange(self.K + 1, dtype=np.float64))
        self.alpha = e / e.sum()  # float64: distances are computed in float64 (memory/search.py)

        self.rng = np.random.default_rng(seed)
        self._counts = np.zeros(2, np.int64)  # nodes, linked transitions (memory/map/storage.py)
        # w_j, c_{j,1..K}, h_j, d_j: one spec (memory/nodes.py) for every per-node array; 64
        # nodes and 4 search cells first, fewer for large states (storage.first_capacities)
        cap, cells = first_capacities(self.state_dim, self.K, self._ctx_dtype)
        self.nodes = NodeTable(node_columns(self.state_dim, self.K, self._ctx_dtype), cap)
        self.cells = CellIndex(self.K + 1, self.state_dim, cap, cells)
        self.temporal = SlabGraph(
            {"count": (np.int32, ()), "action": (np.float32, (self.action_dim,)), "reward": (np.float32, ())},
            node_capacity=cap,
        )
        self.neighbours = NeighbourEdges(node_capacity=cap)
        # which node a replayed transition starts from (memory/samplers.py), chosen once here
        self.sampler: Sampler = make_sampler(p["sampling"], cap)
        self._chains = Chains(self.K, self.state_dim)  # the temporal streams, by chain id
        self._nodes_cache: tuple | None = None
        self.reserved: tuple[int, int, int] | None = None  # (nodes, edge records, cells): reserve()
        self.last_bmus: tuple[int, int, float] = (-1, -1, math.inf)  # the last input's b, s, dist_b
        # Algorithm 2 line 1: start with two random nodes (uniform [0, 1)^d, as the authors' code)
        for _ in range(2):
            self._new_node(
                self.rng.random(self.state_dim).astype(np.float32),
                np.zeros((self.K, self.state_dim), np.float32),
                0.0,
            )

    @classmethod
    def from_params(
        cls, state_dim: int, action_dim: int, params: GWRParams | dict[str, Any], *, seed: int | None = 0
    ) -> GWRReplay:
        """A map with the keywords of ``params`` (a :class:`GWRParams` or a dict of them)."""
        kw = params.to_dict() if isinstance(params, GWRParams) else dict(params)
        return cls(state_dim, action_dim, **kw, seed=seed)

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
        lim, why = self._state_limit
        s = check_vector("state", state, self.state_dim, lim, why)
        a = check_vector("action", action, self.action_dim, MAP_VALUE_LIMIT, MAP_WHY)
        s2 = check_vector("next_state", next_state, self.state_dim, lim, why)
        r = check_reward(reward, MAP_VALUE_LIMIT, MAP_WHY)
        d = check_done(done)
        ch = self._chains.stream(chain)
        if ch.last is None or not same_vector(ch.last, s):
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
        ch = self._chains.stream(chain)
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
        T = self.temporal
        src, slot = self.sampler.draw_edges(self.rng, T, batch_size)  # s, and the edge s -> s'
        return Batch(*gather_batch(src, slot, T.nbr, self.nodes.w, T.data["action"], T.data["reward"],
                                   self.nodes.done))  # fmt: skip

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
            self.nodes.nbytes
            + self.cells.nbytes
            + self.temporal.nbytes
            + self.neighbours.nbytes
            + self.sampler.nbytes
            + self._chains.nbytes
        )

    def memory_report(self) -> dict[str, int]:
        """Bytes by part, summing exactly to :attr:`nbytes`: what the ``n`` nodes and the live
        edges hold, and the allocated capacity not (yet) holding anything."""
        n = self.n
        # positions, contexts, node scalars (habituation h, done estimate d): memory/nodes.py
        report = self.nodes.report(n)
        report.update({
            "temporal edges": self.temporal.used_nbytes(n),
            "neighbourhood edges": self.neighbours.used_nbytes(n),
            # the search cells (two int32 per node, centres and radii per cell); the sampler's
            # source list and, for edge-count sampling, one entry per linked transition
            "search and sampling indexes": self.cells.used_nbytes(n) + self.sampler.used_nbytes(),
            "chains": self._chains.nbytes,
        })  # fmt: skip
        T, nb, S = self.temporal, self.neighbours, self.sampler
        report["unused capacity"] = (
            (self.nodes.capacity - n) * self.nodes.row_nbytes
            + self.cells.nbytes - self.cells.used_nbytes(n)
            + S.nbytes - S.used_nbytes()  # source list, transition index
            + (len(T.start) - n) * 12
            + (len(T.nbr) - T.live) * T.slot_nbytes  # slack in slabs, dead slots, the free tail
            + (len(nb.head) - n) * 4
            + (len(nb.age) - nb.count) * 20  # free and not yet used edge records
        )  # fmt: skip
        return report

    @property
    def positions(self) -> np.ndarray:
        """Read-only view of the node positions ``w`` (N, d)."""
        v = self.nodes.w[: self.n]
        v.flags.writeable = False
        return v

    # =========================================================================================
    # best-matching units (mypy types numba kernels as Dispatcher, whose stub takes no arguments)

    def _nodes(self) -> tuple:
        """The node tables as the search kernels take them (kept while the tables are)."""
        cached = self._nodes_cache
        w, ctx = self.nodes.w, self.nodes.ctx
        if cached is None or cached[0] is not w or cached[1] is not ctx:
            cached = self._nodes_cache = (w, ctx, self.cells.arrays(w, ctx))
        return cached[2]

    def _dist(self, target: np.ndarray, rows: np.ndarray | slice) -> np.ndarray:
        """Gamma-GWR distance of the nodes ``rows``, in float64:
        ``alpha_0 ||x - w_j|| + sum_k alpha_k ||C_k - c_{j,k}||`` (Euclidean, not squared)."""
        idx = np.arange(self.n)[rows] if isinstance(rows, slice) else np.asarray(rows, np.int64)
        return distances(target.astype(np.float64), *self._nodes(), self.alpha, idx)

    def _bmus(self, target: np.ndarray) -> tuple[int, int, float]:
        """Exact BMU and second BMU (ties to the lower index), and the BMU's distance
        (:mod:`mapreplay.memory.map.search` says how, and why it is exact; ``add`` searches in
        :func:`~mapreplay.memory.map.step.step`, the same way)."""
        T = target.astype(np.float64)
        if self.n < self._brute_below:  # as add's kernel: brute force below this many nodes
            return brute_force(T, *self._nodes(), self.alpha, self.n)
        b, s, dist, _ = self.cells.search(T, self._nodes(), self.alpha)
        return b, s, dist

    # =========================================================================================
    # persistence: one .npz, no pickle

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the whole memory, its random state included, atomically to ``path`` (.npz;
        the layout is :mod:`~mapreplay.memory.map.gwr_file`'s)."""
        gwr_file.save(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> GWRReplay:
        """Read a memory written by :meth:`save` (any format version this code knows: older
        ones are migrated and continue exactly as they would have); ``MemoryFileError`` (a
        ``ValueError``) if the file is not one, or is damaged. Every header field, every
        member's shape and dtype (from its .npy header, before it is read) and every capacity is
        checked before anything is allocated, and every value add would refuse is refused."""
        return gwr_file.load(cls, path)

    def __repr__(self) -> str:
        return (
            f"GWRReplay(nodes={self.n}, edges={self.num_edges}, transitions={self._n_trans}, "
            f"a_T={self.a_T}, h_T={self.h_T}, K={self.K})"
        )
