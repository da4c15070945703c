"""``mapreplay inspect`` (issue 25, items 3 and 5): a name the system refuses is one line and
exit 2; a run folder's memory shows the bytes the run logged beside the bytes it takes loaded."""

from __future__ import annotations

import numpy as np

from mapreplay import FIFOReplay, GWRReplay
from mapreplay.cli import main
from mapreplay.training import rundir

COLUMNS = ["timestep", "eval_return_mean", "eval_return_std", "memory_size", "memory_bytes", "wall_s",
           "steps_per_s"]  # fmt: skip


def one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def test_a_name_over_255_characters_is_one_line(tmp_path, capsys):
    long = tmp_path / ("m" * 300 + ".npz")
    assert main(["inspect", str(long)]) == 2
    assert one_line(capsys) == f"mapreplay: error: {str(long)!r} cannot be read (File name too long)\n"


def a_run(run, sizes_bytes):
    run.mkdir(parents=True)
    rundir.write_json(run / rundir.CONFIG_FILE, {"config": {"memory": "gwr"}})
    rows = [dict(zip(COLUMNS, [t, 0.0, 0.0, 0, b, 1.0, 1.0], strict=True)) for t, b in sizes_bytes]
    rundir.write_metrics(run, COLUMNS, rows)


def gwr(steps):
    mem = GWRReplay(2, 1, seed=0)
    rng = np.random.default_rng(0)
    s = rng.normal(size=2)
    for _ in range(steps):
        s2 = s + rng.normal(size=2)
        mem.add(s, [0.0], s2, 0.0, False)
        s = s2
    return mem


def test_a_run_folder_shows_the_bytes_the_run_held_and_the_bytes_loaded(tmp_path, capsys):
    run = tmp_path / "run"
    a_run(run, [(0, 1000), (100, 5000), (200, 6_836_000)])
    mem = gwr(30)
    mem.save(run / "memory.npz")
    assert main(["inspect", str(run)]) == 0
    out = capsys.readouterr().out.splitlines()
    loaded = GWRReplay.load(run / "memory.npz").nbytes
    n = len(mem)
    assert out[4] == f"bytes loaded: {loaded:,} ({loaded / 2**20:.2f} MiB), {loaded / n:.1f} per node"
    assert out[5] == "bytes the run held: 6,836,000 (6.52 MiB) at step 200 (its metrics.csv)"
    # a checkpoint's memory: the last row at or before its step
    (run / "memory.npz").unlink()
    (run / "checkpoint-000000150").mkdir()
    mem.save(run / "checkpoint-000000150" / "memory.npz")
    assert main(["inspect", str(run)]) == 0
    assert capsys.readouterr().out.splitlines()[5] == (
        "bytes the run held: 5,000 (0.00 MiB) at step 100 (its metrics.csv)"
    )


def test_a_memory_file_named_itself_shows_only_its_bytes(tmp_path, capsys):
    run = tmp_path / "run"
    a_run(run, [(0, 1000)])
    fifo = FIFOReplay(3, 1, capacity=10)
    fifo.add([0, 0, 0], [0], [1, 1, 1], 0.0, False)
    fifo.save(run / "memory.npz")
    assert main(["inspect", str(run / "memory.npz")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[4] == f"bytes: {fifo.nbytes:,} ({fifo.nbytes / 2**20:.2f} MiB), {fifo.nbytes:.1f} per row"
    assert not any(line.startswith("bytes the run held") for line in out)


def test_a_run_folder_whose_metrics_cannot_be_read_shows_the_memorys_bytes_only(tmp_path, capsys):
    run = tmp_path / "run"
    a_run(run, [(0, 1000)])
    (run / "metrics.csv").write_text("timestep,memory_bytes\n0,1")  # cut off mid-row
    gwr(5).save(run / "memory.npz")
    assert main(["inspect", str(run)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[4].startswith("bytes: ") and not any("run held" in line for line in out)
