"""Batch diversity: how spread out the states of a replayed batch are (the paper's guess, in its
Sections 1 and 3, is that merging similar states makes batches more diverse; this measures it).

``batch_diversity(memory, batch_size)`` is the mean pairwise Euclidean distance between the
states of a batch drawn by the memory's own ``sample``, averaged over :data:`BATCHES` batches.
The memory's generator state is saved before and restored after, so measuring changes nothing
that the run computes: not the memory, not the batches it gives the agent afterwards.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

BATCHES = 16


def mean_pairwise_distance(states: np.ndarray) -> float:
    """The mean of ``||s_i - s_j||`` over all pairs ``i < j`` of the rows of ``states`` (float64);
    NaN for fewer than two rows."""
    x = np.asarray(states, dtype=np.float64)
    n = len(x)
    if n < 2:
        return math.nan
    dist = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(axis=-1))
    return float(dist[np.triu_indices(n, k=1)].mean())


def batch_diversity(memory: Any, batch_size: int, batches: int = BATCHES) -> float:
    """The mean over ``batches`` batches from ``memory.sample(batch_size)`` of their states' mean
    pairwise distance; NaN while the memory holds no transition to sample. ``memory.rng`` (every
    memory's own generator) is left as it was found."""
    if getattr(memory, "num_transitions", len(memory)) == 0:  # GWR-R: nodes, but no edge yet
        return math.nan
    rng: np.random.Generator = memory.rng
    saved = rng.bit_generator.state
    try:
        values = [mean_pairwise_distance(memory.sample(batch_size).states) for _ in range(batches)]
        return float(np.mean(values))
    finally:
        rng.bit_generator.state = saved
