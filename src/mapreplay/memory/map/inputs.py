"""One input of Algorithm 2 (:class:`Inputs`, a base of :class:`~mapreplay.memory.gwr.GWRReplay`):
one compiled call (:func:`~mapreplay.memory.map.step.step`) where no structure has to grow, and
the same steps in Python, from that call's search, where one does (a growth of the node table, the
search cells, the edge records, the temporal arena or the transition index; a reserved map
emptying a search cell; a BMU with more neighbours than the kernel's scratch holds). Both make
the same map, bit for bit."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mapreplay.memory.map.adapt import adapt
from mapreplay.memory.map.chains import Chain
from mapreplay.memory.map.search.cells import nearest_cell
from mapreplay.memory.map.search.distance import next_context
from mapreplay.memory.map.step import A_T, AUTHORS, BRUTE, H_T, MAX_AGE, PHI, STRICT, step
from mapreplay.memory.map.storage import NodeStorage

_NO_TRANSITIONS = np.zeros(0, np.int32)  # uniform-node keeps no transition index
SCRATCH = 256  # the kernel's scratch: a BMU's neighbours, and the other ends of its pruned edges
# calls through numba's dispatcher, after the tables were replaced, before the entry point is looked
# up: the look-up types every argument in Python (0.8-1.7 ms here, beside training runs), the
# dispatcher costs about 4 us a call more than the entry point, and a map that merges or removes
# nodes often (the coverage memory's, one input in nine) replaces its tables every few inputs
ENTRY_AFTER = 64


def entry_point(call: tuple) -> Any:
    """:func:`step` compiled for the types of ``call``, called without the dispatcher's typing of
    every argument (5 of the 10 microseconds a call costs with ~50 arrays); the dispatcher itself
    where numba offers no such entry. Every later call passes the same tables (``_args``, typed
    again whenever one is replaced) and the same kinds of the rest (float32 C-contiguous vectors,
    Python floats and ints), so their types are the same."""
    try:
        return step.overloads[tuple(step.typeof_pyval(a) for a in call)].entry_point
    except (AttributeError, KeyError, TypeError):
        return step


class Inputs(NodeStorage):
    """The map's input path; the map sets ``params``, ``K``, ``_authors`` and the tables."""

    params: dict[str, Any]
    K: int
    state_dim: int
    _authors: bool
    _brute_below: int
    last_bmus: tuple[int, int, float]

    def _setup_inputs(self) -> None:
        p, f32 = self.params, np.float32
        self._consts = np.zeros(7)
        self._consts[[STRICT, AUTHORS, PHI, MAX_AGE]] = (
            p["strict_habituation"], self._authors, p["phi"], p["max_edge_age"],
        )  # fmt: skip
        hab_b, hab_n = p["tau_b"] * p["kappa"], p["tau_n"] * p["kappa"]
        self._consts32 = np.array(
            [p["eps_b"], p["eps_n"], hab_b, p["tau_b"], hab_n, p["tau_n"], p["phi"], p["beta"]], f32
        )
        self._scratch = np.zeros(SCRATCH, np.int64)
        self._no_action = np.zeros(self.action_dim, np.float32)
        self._args: tuple | None = None
        self._step: Any = None  # step's compiled entry point for the tables' types (see _input)
        self._remove_isolated = bool(p["remove_isolated_nodes"])

    action_dim: int

    def __getstate__(self) -> dict[str, Any]:
        """A pickled map (SB3 pickles its replay buffer) leaves out what is derived from its
        tables: the compiled entry point (a closure pickle cannot take) and the tuple of table
        views, which would come back as copies no longer shared with the tables."""
        state = self.__dict__.copy()
        state["_args"] = state["_step"] = None
        if "_nodes_cache" in state:
            state["_nodes_cache"] = None
        return state

    # the thresholds, as the kernel reads them (the coverage memory lowers a_T as it merges)
    a_T = property(lambda self: float(self._consts[A_T]), lambda self, v: self._consts.__setitem__(A_T, v))
    h_T = property(lambda self: float(self._consts[H_T]), lambda self, v: self._consts.__setitem__(H_T, v))

    def _kernel_args(self) -> tuple:
        """Every table as :func:`step` takes it, kept until a table is replaced (a growth, a
        removal, a build of the node tree: each sets ``_args`` to None)."""
        if self._args is not None:
            return self._args
        nodes, c, t, nb, T, S = (
            self.nodes,
            self.cells,
            self.cells.tree,
            self.neighbours,
            self.temporal,
            self.sampler,
        )
        w, ctx32, ctx16, half = self._nodes()
        self._args = (
            (w, ctx32, ctx16, half, nodes.h, nodes.done),
            self._counts,
            self.alpha,
            (c.centres, c.radii, c.head, c.nxt, c.count, c.moves, c.cell_of, c.meta),
            t.args(),
            (nb.head, nb.ends, nb.nxt, nb.age, nb.meta, -1 if nb.max_records is None else nb.max_records),
            (T.start, T.deg, T.cap, T.nbr, T.meta, T.data["count"], T.data["action"], T.data["reward"]),
            (S.src_list, S.trans_src if S.per_transition else _NO_TRANSITIONS, S.meta),
            self._scratch,
        )
        self._step, self._dispatched = None, 0
        return self._args

    _python_only = False  # every input the Python way (tests compare the two)
    _dispatched = 0  # calls through the dispatcher since the tables were last replaced

    def _input(self, x: np.ndarray, ch: Chain, link: tuple[np.ndarray, float, float] | None) -> None:
        if self._python_only:
            b, s, dist = self._bmus(np.concatenate([x[None], ch.context]))
            self.last_bmus = (b, s, dist)
            self._input_python(x, ch, link, b, s, dist)
            self._args = None
            self.cells.keep_tree(self._nodes(), self.alpha)
            return
        args = self._args or self._kernel_args()
        if self._brute_below:
            self._consts[BRUTE] = self._counts[0] < self._brute_below
        if link is None:
            call = (
                x,
                ch.context,
                False,
                self._no_action,
                0.0,
                0.0,
                ch.prev,
                self._consts,
                self._consts32,
                *args,
            )
        else:
            call = (
                x,
                ch.context,
                True,
                link[0],
                link[1],
                link[2],
                ch.prev,
                self._consts,
                self._consts32,
                *args,
            )
        if self._step is None:  # new tables: numba's dispatcher picks (or compiles) the kernel
            status, b, s, dist, node, due = step(*call)
            self._dispatched += 1
            if self._dispatched >= ENTRY_AFTER:
                self._step = entry_point(call)
        else:  # later ones skip the dispatcher's typing of ~50 arguments: the types are the same
            status, b, s, dist, node, due = self._step(*call)
        self.last_bmus = (b, s, dist)  # (what learn() callers read)
        if status:
            self._input_python(x, ch, link, b, s, dist)
            self._args = None
            due = True
        else:
            ch.prev = node
            if self._remove_isolated and self._scratch[0]:
                self._remove_lone(self._scratch[1 : 1 + self._scratch[0]].tolist())
        if due and self.cells.keep_tree(self._nodes(), self.alpha):
            self._args = None

    def _remove_lone(self, partners: list[int]) -> None:
        """Line 14's last part: the nodes left without neighbourhood edges go (descending: a
        swap never moves one still to remove)."""
        lone = {j for j in partners if self.neighbours.degree(j) == 0}
        for j in sorted(lone, reverse=True):
            self._remove_node(j)

    def _input_python(self, x: np.ndarray, ch: Chain, link: tuple[np.ndarray, float, float] | None,
                      b: int, s: int, dist_b: float) -> None:  # fmt: skip
        """Algorithm 2 after line 5 (the search gave b, s and b's distance), in Python."""
        C = ch.context
        target = np.concatenate([x[None], C])  # (K+1, d): what w_j, c_{j,1..K} are measured against
        activation = math.exp(-dist_b)  # a_b = exp(-dist)
        h_b = float(self.nodes.h[b])
        habituated = h_b < self.h_T if self.params["strict_habituation"] else h_b <= self.h_T
        done = link[2] if link is not None else 0.0
        insert = activation < self.a_T and habituated  # line 6
        if insert:
            cell = int(nearest_cell(target.astype(np.float64), self.cells.centres, self.cells.n_cells))
            node = self._new_node(x, C, done, cell)  # line 7: w_r = x, d_r = d_t (Eq. 2)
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
                self.nodes.done[b] = phi * done + (1.0 - phi) * self.nodes.done[b]
        if link is not None and ch.prev >= 0:
            self._link(ch.prev, node, link[0], link[1])  # lines 9c / 13, Eqs. 3-5
        self._update_context(ch, node)  # line 17
        ch.prev = node
        if not insert and self._authors:  # their code: each neighbour update removed its edge
            self.neighbours.disconnect_all(b)
        elif not insert:  # line 14: age b's edges, drop old ones, then (optionally) lone nodes
            partners = self.neighbours.age_and_prune(b, self.params["max_edge_age"])
            if self.params["remove_isolated_nodes"] and partners:
                self._remove_lone(partners)

    def _adapt(self, b: int, target: np.ndarray) -> None:
        """Move the BMU and its neighbours toward the input, then habituate them (lines 12, 15:
        :mod:`~mapreplay.memory.map.adapt`, float32 as numpy computes it)."""
        nbrs = self.neighbours.neighbours(b)
        nodes = self._nodes()
        adapt(b, nbrs, target, *nodes, self.nodes.h, *self._consts32[:6])
        self.cells.moved(np.append(nbrs, b), nodes)  # the search's bounds cover them again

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
        self.sampler.linked(p, first)
        self._n_trans += 1

    def _update_context(self, ch: Chain, b: int) -> None:
        """Global context for the next input (Gamma-GWR), from b's values after this step:
        C_1 = beta * c_{b,1} + (1 - beta) * w_b;  C_k = beta * c_{b,k} + (1 - beta) * c_{b,k-1}."""
        if self.K == 0:
            return
        ch.context = np.empty((self.K, self.state_dim), np.float32)
        next_context(*self._nodes(), b, self._consts32[7], ch.context)
