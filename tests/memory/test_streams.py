"""The map on the states agents visit: streams recorded from the four tasks' trained agents
(``tests/memory/data/stream_<task>.npz``, made by ``data/make_stream_fixtures.py``). The search
equals brute force there, and the maps, their files and batches are the ones the code before the
node tree and the compiled input made (the hashes in ``data/stream_hashes.json``), whichever way
the search goes and whichever way an input is done."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mapreplay import GWRReplay
from mapreplay.memory.map.search.distance import brute_force
from mapreplay.memory.map.step import bmus

DATA = Path(__file__).resolve().parent / "data"
TASKS = ["InvertedPendulum", "Reacher", "HalfCheetah", "Walker2d"]
THRESHOLDS = {"InvertedPendulum": 0.96, "Reacher": 0.55, "HalfCheetah": 0.55, "Walker2d": 0.55}


def _fixtures():
    import importlib.util

    spec = importlib.util.spec_from_file_location("make_stream_fixtures", DATA / "make_stream_fixtures.py")
    mod = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    spec.loader.exec_module(mod)  # type: ignore[union-attr]
    return mod


FIX = _fixtures()
EXPECTED = json.loads((DATA / "stream_hashes.json").read_text())


@pytest.mark.parametrize("task", TASKS)
def test_the_search_is_brute_force_on_recorded_streams(task):
    """Every input of the stream (those that continue their episode: their context is known
    before the add) searched through the node tree and by brute force, before it is added."""
    z = FIX.load(task)
    S, A, S2, R, term = z["states"], z["actions"], z["next_states"], z["rewards"], z["terminated"]
    m = GWRReplay(S.shape[1], A.shape[1], seed=0, activation_threshold=THRESHOLDS[task])
    m.cells.tree_from = 64  # the tree from the start (its first build once the cells prune little)
    checked = 0
    for i in range(len(S)):
        ch = m._chains.get(0)
        if ch is not None and ch.last is not None and np.array_equal(ch.last, S[i]):
            T = np.concatenate([S2[i][None], ch.context]).astype(np.float64)
            args = m._kernel_args()
            want = brute_force(T, *m._nodes(), m.alpha, len(m))
            # no hint, the chain's previous BMU (the step's hint), any node, and len(m) (ignored)
            for hint in (-1, ch.prev, (i * 7919) % (len(m) + 1)):
                got = bmus(T, *m._nodes(), m.alpha, len(m), False, args[3], args[4], hint)
                assert got == want, f"input {i}, hint {hint}"
            checked += m.cells.tree.active
        m.add(S[i], A[i], S2[i], float(R[i]), bool(term[i]))
    assert checked > len(S) // 4  # (the rest through the cells, before the tree is built)
    assert m.cells.tree.check(m._nodes(), m.alpha, len(m))


@pytest.mark.parametrize("name", list(FIX.SETTINGS))
def test_maps_files_and_batches_are_the_code_befores(name):
    """The same hash as the code before issue 26 (data/stream_hashes.json) with the default
    search, with the node tree from 64 nodes, and with every input the Python way."""
    task, chains, kw = FIX.SETTINGS[name]
    want = EXPECTED[name]
    for tree_from in (None, 64):
        m, batches = FIX.feed(task, chains, kw, tree_from)
        assert (len(m), m.num_edges) == (want["nodes"], want["edges"])
        assert FIX.fingerprint(m, batches) == want["hash"]
    if tree_from == 64 and name != "ip92_f16":
        assert m.cells.tree.active
    slow = GWRReplay._python_only
    try:
        GWRReplay._python_only = True
        m, batches = FIX.feed(task, chains, kw, 64)
    finally:
        GWRReplay._python_only = slow
    assert FIX.fingerprint(m, batches) == want["hash"]


def test_a_saved_map_goes_on_as_the_one_that_saved_it(tmp_path):
    """A map saved half way and loaded (its tree is not in the file: built again when due) makes
    the same map as the one that went on."""
    z = FIX.load("HalfCheetah")
    S, A, S2, R, term = z["states"], z["actions"], z["next_states"], z["rewards"], z["terminated"]
    a = GWRReplay(S.shape[1], A.shape[1], seed=0, activation_threshold=0.55)
    a.cells.tree_from = 64
    half = len(S) // 2
    for i in range(half):
        a.add(S[i], A[i], S2[i], float(R[i]), bool(term[i]))
    if not a.cells.tree.active:  # (its cells may still prune well enough here)
        a.cells.tree.build(a._nodes(), a.alpha, len(a))
        a._args = None
    a.save(tmp_path / "m.npz")
    b = GWRReplay.load(tmp_path / "m.npz")
    b.cells.tree_from = 64
    assert not b.cells.tree.active and b.nbytes == a.nbytes - a.cells.tree.nbytes
    for i in range(half, len(S)):
        for m in (a, b):
            m.add(S[i], A[i], S2[i], float(R[i]), bool(term[i]))
    np.testing.assert_array_equal(a.positions, b.positions)
    for x, y in zip(a.sample(64), b.sample(64)):
        np.testing.assert_array_equal(x, y)
    assert math.isfinite(a.last_bmus[2]) and a.last_bmus == b.last_bmus
