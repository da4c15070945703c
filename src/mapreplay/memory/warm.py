"""Compile the map's numba kernels ahead of a run (:func:`compile_kernels`).

The map's kernels (one compiled input, the cells, the node tree, the samplers, the coverage
memory's brute-force pass) are compiled on their first call and cached beside their source (or in
numba's user cache where that is not writable), so only the first run after an install pays for
it: 40 to 55 s in a fresh clone's ``make setup`` with nothing else running, 74 to 76 s beside another
install, 90 to 109 s beside two training runs (measured on this project's 2-core machines; about a
second once cached). Inside a run that time would be counted as the memory's ``add``, and a first
``mapreplay compare`` would report GWR-R's memory time several times what it is from then on.
``make setup`` and ``mapreplay compare`` call this first, so what they time is the memory."""

from __future__ import annotations

import time

import numpy as np


def compile_kernels() -> float:
    """Run a small map and a small coverage memory through every compiled path a training run
    takes (inputs that insert and update nodes, the node tree's builds and searches, sampling,
    the end of a chain, a coverage memory that fills and overwrites); returns the seconds taken
    (about a second once the kernels are cached)."""
    from mapreplay.memory.coverage import CoverageReplay
    from mapreplay.memory.gwr import GWRReplay
    from mapreplay.memory.map.search.treeops import kept_keys

    t0 = time.perf_counter()
    # states that fill their 4 dimensions, as an agent's do (its cells then prune little, so the
    # map builds its node tree, and builds it again as new nodes fill the tree's dirty list)
    states = np.random.default_rng(0).normal(scale=0.3, size=(3000, 4)).astype(np.float32)
    gwr = GWRReplay(4, 1, activation_threshold=0.9, seed=0)
    gwr.cells.tree_from = 64  # the node tree from a small map, as a long run's map comes to it
    for t in range(len(states) - 1):
        gwr.add(states[t], [0.0], states[t + 1], 0.0, t % 500 == 499)
        if t % 100 == 99:
            gwr.sample(8)
    gwr.end_chain()
    cov = CoverageReplay(4, 1, capacity=256, seed=0)
    for t in range(600):
        cov.add(states[t], [0.0], states[t + 1], 0.0, False)
    cov.sample(8)
    # the rebuild of a tree of projected keys (d > 8) from the keys it keeps, which a 4-d map never takes
    keys, rows = np.zeros((2, 1, 8), np.float32), np.zeros((1, 16), np.float32)
    kept_keys(1, np.zeros(1, np.int32), keys, rows, rows.copy())
    return time.perf_counter() - t0
