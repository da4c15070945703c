"""The two best-matching units by brute force: what the map's search must give."""

from __future__ import annotations

import numpy as np


def top2(dist: np.ndarray, idx: np.ndarray | None) -> tuple[int, int, float]:
    """Smallest and second-smallest entries (first occurrence wins a tie)."""
    b = int(dist.argmin())
    best = float(dist[b])
    dist[b] = np.inf
    s = int(dist.argmin())
    if idx is not None:
        return int(idx[b]), int(idx[s]), best
    return b, s, best
