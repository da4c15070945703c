"""compile_kernels: the map's kernels compiled ahead of a run, in the one specialisation every map
then uses (any state size, float32 or float16 contexts), so a run's timed ``add`` compiles nothing."""

from __future__ import annotations

import numpy as np

from mapreplay import GWRReplay
from mapreplay.memory.map.search import nodetree
from mapreplay.memory.map.search.treeops import build, kept_keys
from mapreplay.memory.map.step import step
from mapreplay.memory.warm import compile_kernels


def test_compile_kernels_leaves_nothing_for_a_later_map_to_compile(monkeypatch):
    seconds = compile_kernels()
    assert seconds > 0
    assert len(step.signatures) >= 1 and len(build.signatures) >= 1  # the input, the tree's build
    assert len(kept_keys.signatures) == 1  # a projected tree's rebuild
    compiled = (list(step.signatures), list(build.signatures), list(kept_keys.signatures))
    rebuilds = []  # a projected tree rebuilt from the keys it keeps (between two doublings of the map)
    monkeypatch.setattr(nodetree, "kept_keys", lambda *a: rebuilds.append(a[0]) or kept_keys(*a))
    states = np.random.default_rng(1).normal(scale=0.3, size=(2200, 17)).astype(np.float32)
    for kw in ({}, {"context_dtype": "float16"}):
        m = GWRReplay(17, 6, activation_threshold=0.5, seed=0, **kw)
        m.cells.tree_from = 64
        for t in range(len(states) - 1):
            m.add(states[t], np.zeros(6), states[t + 1], 0.0, t % 400 == 399)
        assert m.cells.tree.active and len(m) > 500
        compiled_now = (list(step.signatures), list(build.signatures), list(kept_keys.signatures))
        assert compiled_now == compiled  # nothing new compiled
    assert len(rebuilds) >= 2
