"""The map's temporal streams (chains): one per environment feeding it.

A chain remembers its previous BMU (where the next transition's temporal edge leaves from), the
last ``next_state`` it was given (to see an episode begin) and its global context ``C_1..C_K``
(Gamma-GWR). :class:`Chains` maps chain ids to them, renames nodes in them when the map
removes one, and reads and writes their part of the file (``chain_*``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mapreplay.memory.checks import check_chain


@dataclass
class Chain:
    """One temporal stream: its previous BMU, the last ``next_state`` it was given and its
    global context ``C_1..C_K``."""

    prev: int  # BMU of the previous input, -1 when the next input starts an episode
    last: np.ndarray | None  # previous call's next_state, for episode-boundary detection
    context: np.ndarray = field(repr=False)  # (K, d)


class Chains(dict[int, Chain]):
    """Chains by id (a dict), for a map of ``d``-vectors with ``K`` contexts."""

    def __init__(self, K: int, d: int):
        super().__init__()
        self.K, self.d = K, d

    def stream(self, chain: Any) -> Chain:
        """Chain ``chain`` (checked), started afresh if it is new."""
        cid = check_chain(chain)
        ch = self.get(cid)
        if ch is None:
            ch = self[cid] = Chain(-1, None, np.zeros((self.K, self.d), np.float32))
        return ch

    @property
    def nbytes(self) -> int:
        return sum(c.context.nbytes + (c.last.nbytes if c.last is not None else 0) for c in self.values())

    def node_removed(self, r: int, last: int) -> None:
        """Node ``r`` is gone and node ``last`` takes its index (swap-removal)."""
        for ch in self.values():
            if ch.prev == r:
                ch.prev = -1  # the chain's next input cannot link to a node that is gone
            elif ch.prev == last:
                ch.prev = r

    def state(self) -> dict[str, np.ndarray]:
        ids = sorted(self)
        chains = [self[i] for i in ids]
        d, K = self.d, self.K
        return {
            "chain_id": np.array(ids, np.int64),
            "chain_prev": np.array([c.prev for c in chains], np.int64),
            "chain_has_last": np.array([c.last is not None for c in chains], bool),
            "chain_last": np.array(
                [c.last if c.last is not None else np.zeros(d, np.float32) for c in chains], np.float32
            ).reshape(len(ids), d),
            "chain_context": np.array([c.context for c in chains], np.float32).reshape(len(ids), K, d),
        }

    def restore(self, arrays: dict[str, np.ndarray], n: int) -> None:
        """The chains of a loaded map of ``n`` nodes; ``ValueError`` if they are not valid."""
        self.clear()
        ids = arrays["chain_id"]
        if len(ids) and (ids.min() < 0 or len(np.unique(ids)) != len(ids)):
            raise ValueError("array 'chain_id' must hold distinct non-negative chain ids")
        for i, cid in enumerate(ids.tolist()):
            prev = int(arrays["chain_prev"][i])
            if not -1 <= prev < n:
                raise ValueError(f"chain {cid} points at node {prev}, which does not exist")
            last = arrays["chain_last"][i].copy() if arrays["chain_has_last"][i] else None
            self[int(cid)] = Chain(prev, last, arrays["chain_context"][i].copy())
