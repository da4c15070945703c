"""mapreplay inspect: what a memory file or a run folder's memory holds."""

from __future__ import annotations

import numpy as np
import pytest

from mapreplay import FIFOReplay, GWRReplay
from mapreplay.cli import main
from mapreplay.memory.report import describe, memory_file


def _gwr() -> GWRReplay:
    mem = GWRReplay(2, 1, activation_threshold=0.5, habituation_threshold=1.0, context_depth=1)
    mem._w[:2] = np.array([[0, 0], [0, 1]], np.float32)
    mem.cells.moved(np.arange(2), mem._nodes())
    xs = np.array([[10, 0], [20, 0], [30, 0]], np.float32)
    mem.add(xs[0], [0.5], xs[1], 1.0, False)
    mem.add(xs[1], [0.5], xs[2], 1.0, False)
    return mem


def test_inspect_a_gwr_file(tmp_path, capsys):
    mem = _gwr()
    mem.save(tmp_path / "m.npz")
    assert main(["inspect", str(tmp_path / "m.npz")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"{tmp_path / 'm.npz'} (format version 2)"
    assert out[1] == "kind: GWRReplay (state_dim 2, action_dim 1)"
    assert "activation_threshold=0.5" in out[2] and "context_dtype=float32" in out[2]
    assert out[3] == "nodes: 5; temporal edges: 2; neighbourhood edges: 4; linked transitions: 2"
    total = mem.nbytes
    assert out[4] == f"bytes: {total:,} ({total / 2**20:.2f} MiB), {total / 5:.1f} per node"
    parts = [line.split()[0] for line in out[5:]]
    assert parts == [
        "positions",
        "contexts",
        "node",
        "temporal",
        "neighbourhood",
        "search",
        "chains",
        "unused",
    ]
    assert out[5] == f"  {'positions':<28} {40:>14,}  {100 * 40 / total:5.1f} %  {8.0:8.1f} per node"


def test_inspect_a_run_folder_final_or_newest_checkpoint(tmp_path, capsys):
    run = tmp_path / "run"
    (run / "checkpoint-000000100").mkdir(parents=True)
    (run / "checkpoint-000000200").mkdir()
    fifo = FIFOReplay(3, 1, capacity=10)
    fifo.add([0, 0, 0], [0], [1, 1, 1], 0.0, False)
    fifo.save(run / "checkpoint-000000100" / "memory.npz")
    _gwr().save(run / "checkpoint-000000200" / "memory.npz")
    assert memory_file(run) == run / "checkpoint-000000200" / "memory.npz"  # the newest
    fifo.save(run / "memory.npz")  # a finished run: its final memory
    assert memory_file(run) == run / "memory.npz"
    assert main(["inspect", str(run)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[1] == "kind: FIFOReplay (state_dim 3, action_dim 1)" and out[3] == "rows: 1"


def test_inspect_migrates_an_old_file():
    text = describe("tests/memory/data/gwr_v1.npz")
    assert "(format version 1)" in text.splitlines()[0] and "nodes: 159;" in text


def test_inspect_refuses_what_is_not_a_memory(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    for path, message in (
        (tmp_path / "empty", "holds no memory.npz"),
        (tmp_path / "nothing", "neither a memory file nor a run folder"),
        (tmp_path / "junk.npz", "not a readable memory file"),
    ):
        assert main(["inspect", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("mapreplay: error: ") and message in err and err.count("\n") == 1


@pytest.mark.parametrize("argv", [["inspect"], ["inspect", "a", "b"]])
def test_inspect_usage(argv, capsys):
    assert main(argv) == 2
