"""`mapreplay bench stream`: a recorded stream fed into GWR-R, beside a FIFO."""

from __future__ import annotations

import numpy as np

from mapreplay import FIFOReplay, GWRReplay
from mapreplay.cli import main

STATES = [np.array([10.0 * k, 0.0], np.float32) for k in range(7)]
STEPS = ((0, 1), (1, 2), (5, 6))  # two episodes: 0 -> 1 -> 2, then 5 -> 6


def _fifo_file(tmp_path):
    fifo = FIFOReplay(2, 1, 10)
    for a, b in STEPS:
        fifo.add(STATES[a], [0.5], STATES[b], 1.0, False)
    path = tmp_path / "memory.npz"
    fifo.save(path)
    return path


def _node_counts():
    """The same transitions into the same map by hand, the episode ended at the break."""
    m, counts = GWRReplay(2, 1, seed=0, activation_threshold=0.55, habituation_threshold=1.0), []
    for t, (a, b) in enumerate(STEPS):
        if t == 2:
            m.end_chain()
        m.add(STATES[a], [0.5], STATES[b], 1.0, False)
        counts.append(len(m))
    return counts


def test_stream_from_a_fifo_file(tmp_path, capsys):
    assert main(["bench", "stream", str(_fifo_file(tmp_path)), "--activation-threshold", "0.55",
                 "--habituation-threshold", "1.0", "--every", "2"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    lines = out.splitlines()
    assert lines[0].endswith("3 transitions, d=2, A=1, a_T=0.55, h_T=1.0, contexts float32")
    counts = _node_counts()  # two starting nodes, state 0 won by one of them, then a node each
    assert counts == [3, 4, 6]
    assert lines[2].startswith("1. add, GWR-R against the FIFO")
    assert lines[3].split() == ["inputs", "nodes", "cells", "GWR-R", "add", "FIFO", "add", "ratio"]
    rows = [line.split() for line in lines[4:6]]  # every 2 inputs, and the last: inputs, nodes, cells
    assert [tuple(r[:3]) for r in rows] == [("2", "4", "1"), ("3", "6", "1")]
    assert lines[6].startswith("all 3: GWR-R add") and "FIFO add" in lines[6] and "map 6 nodes" in lines[6]
    # pass 2, a second map fed the same transitions: the same nodes; no search timed below 10k nodes
    assert lines[8].startswith("2. where the time goes")
    rows = [line.split() for line in lines[10:12]]
    assert [(r[0], r[1]) for r in rows] == [("2", "4"), ("3", "6")]
    assert [r[7] for r in rows] == ["0", "0"]  # searches timed


def test_habituation_threshold_defaults_to_the_maps(tmp_path, capsys):
    """The default h_T is GWRReplay's (0.8), as in bench_overhead.py and `mapreplay train`."""
    assert main(["bench", "stream", str(_fifo_file(tmp_path))]) == 0
    assert capsys.readouterr().out.splitlines()[0].endswith("a_T=0.55, h_T=0.8, contexts float32")


def test_a_file_without_a_stream_is_refused(tmp_path, capsys):
    np.savez(tmp_path / "x.npz", w=np.zeros(3))
    assert main(["bench", "stream", str(tmp_path / "x.npz")]) == 2
    assert "expected the arrays states, actions, next_states, rewards" in capsys.readouterr().err


def test_caches_evicted_before_each_add_leave_the_map_as_it_was(tmp_path, capsys):
    """``--evict-mb`` writes that much before each add (cold caches, as in a training loop): the
    header says so, and the map grows as without it."""
    cold = ["--evict-mb", "1", "--passes", "1"]
    assert main(["bench", "stream", str(_fifo_file(tmp_path)), "--activation-threshold", "0.55",
                 "--habituation-threshold", "1.0", "--every", "2", *cold]) == 0  # fmt: skip
    lines = capsys.readouterr().out.splitlines()
    header = "1. add, GWR-R against the FIFO (µs, mean over each block of 2 transitions"
    assert lines[2] == header + "; 1 MB written before each add)"
    assert [tuple(line.split()[:3]) for line in lines[4:6]] == [("2", "4", "1"), ("3", "6", "1")]
    assert "map 6 nodes" in lines[6]


def test_a_negative_eviction_is_refused(tmp_path, capsys):
    assert main(["bench", "stream", str(_fifo_file(tmp_path)), "--evict-mb", "-1"]) == 2
    assert "--evict-mb must be 0 (off) to 4096 MB, not -1" in capsys.readouterr().err
