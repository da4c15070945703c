"""scripts/map_fidelity.py: a map that keeps every state gives back the stream's own
transitions (all errors 0); a map that merges them does not."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from mapreplay import FIFOReplay

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "map_fidelity.py"


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("map_fidelity", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def stream(tmp_path):
    """One episode through the corners of a square of side 10: far apart at any a_T below 1."""
    corners = np.array([[0, 0], [10, 0], [10, 10], [0, 10], [0, 0]], np.float32)
    f = FIFOReplay(2, 1, capacity=4)
    for t in range(4):
        f.add(corners[t], np.array([t / 4], np.float32), corners[t + 1], float(t + 1), False)
    path = tmp_path / "memory.npz"
    f.save(path)
    return str(path)


def test_a_map_of_every_state_gives_back_the_stream(script, stream):
    r = script.fidelity(stream, inputs=4, episode=4, a_T=1.0, h_T=1.0, batch=64)
    # GWR's two first nodes (random) and one per input: the four corners and the first again (its
    # context, where the agent came from, differs)
    assert r["nodes"] == 7.0
    assert (r["state"], r["next_state"], r["action"], r["reward"]) == (0.0, 0.0, 0.0, 0.0)
    assert r["reward_corr"] == pytest.approx(1.0)


def test_a_map_that_merges_is_off_the_stream(script, stream):
    # a_T 1e-9: no state is ever far enough for a node of its own; two nodes hold all four
    r = script.fidelity(stream, inputs=4, episode=4, a_T=1e-9, h_T=1.0, batch=64)
    assert r["nodes"] == 2.0
    assert r["state"] > 1.0 and r["next_state"] > 1.0


def test_the_printout(script, stream, capsys):
    assert (
        script.main([stream, "--inputs", "4", "--episode", "4", "--batch", "8", "--thresholds", "1,1"]) == 0
    )
    out = capsys.readouterr().out.splitlines()
    assert out[1] == "  1.0   1.0 |      7 | 0.000       0.000  0.000   0.000   1.0000"
