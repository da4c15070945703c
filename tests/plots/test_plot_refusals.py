"""``mapreplay plot`` (issue 25): a damaged --archive is refused in one line naming the file, the
line and the rule, exit 2, before anything is written; --archive and --out that are not
folders; spreadsheet formulas in text cells; two matched settings with one label; 1,100 nested
folders; a 600k-row metrics.csv read into typed columns."""

from __future__ import annotations

import os
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import mapreplay
from mapreplay.cli import main as cli_main
from mapreplay.experiments.results import load_run
from mapreplay.plots.make import PLOTTED
from mapreplay.training import rundir
from run_fixtures import fifo_run, make_run

IP, RE = "InvertedPendulum-v5", "Reacher-v5"
RUNS = (
    "env,setting,group,value,seed,complete,evaluations,final_timestep,final_nodes,final_bytes,"
    "mean_return,final_return,runtime_s,path\n"
    "Reacher-v5,a_T = 0.55,a_T,0.55,0,True,3,100.0,10.0,1000.0,-5.0,-3.0,8.0,sweep/aT0.55/r0\n"
    "Reacher-v5,a_T = 0.55,a_T,0.55,1,True,3,100.0,12.0,1200.0,-6.0,-4.0,9.0,sweep/aT0.55/r1\n"
)
CURVES = (
    "env,setting,group,value,timestep,n,return_mean,return_std,memory_mean,memory_std\n"
    "Reacher-v5,a_T = 0.55,a_T,0.55,0.0,2,-9.0,0.5,2.0,0.0\n"
    "Reacher-v5,a_T = 0.55,a_T,0.55,50.0,2,-5.5,0.5,6.0,1.0\n"
    "Reacher-v5,a_T = 0.55,a_T,0.55,100.0,2,-3.5,0.5,11.0,1.0\n"
)


def one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


@pytest.fixture
def results(tmp_path: Path) -> Path:
    root = tmp_path / "new"
    fifo_run(root / "baseline" / f"{IP}__fifo__0", returns=[1, 5, 9], sizes=[0, 50, 100], wall_s=[0, 1, 2])
    return root


def archive_of(tmp_path: Path, runs: str = RUNS, curves: str = CURVES) -> Path:
    archive = tmp_path / "archive"
    archive.mkdir(exist_ok=True)
    (archive / "runs.csv").write_text(runs, newline="")
    (archive / "curves.csv").write_text(curves, newline="")
    return archive


def plot(results: Path, out: Path, *extra: str) -> int:
    return cli_main(["plot", str(results), "--out", str(out), *extra])


def test_a_sound_archive_joins_the_run_folders(results, tmp_path):
    archive = archive_of(tmp_path)
    assert plot(results, tmp_path / "out", "--archive", str(archive)) == 0
    summary = pd.read_csv(tmp_path / "out" / "summary.csv").set_index(["env", "setting"])
    assert summary.loc[(RE, "a_T = 0.55"), "seeds"] == 2
    assert summary.loc[(RE, "a_T = 0.55"), "mean_return_mean"] == -5.5
    runs = pd.read_csv(tmp_path / "out" / "runs.csv")
    assert list(runs["path"]) == [
        f"baseline/{IP}__fifo__0",
        "archive:sweep/aT0.55/r0",
        "archive:sweep/aT0.55/r1",
    ]


ROW = RUNS.splitlines()[1]
CURVE = CURVES.splitlines()[1]


def runs_with(row: str) -> str:
    return RUNS.splitlines()[0] + "\n" + row + "\n"


def curves_with(row: str) -> str:
    return CURVES.splitlines()[0] + "\n" + row + "\n"


def in_runs(old: str, new: str) -> tuple[str, str]:
    return runs_with(ROW.replace(old, new, 1)), CURVES


def in_curves(old: str, new: str) -> tuple[str, str]:
    return RUNS, curves_with(CURVE.replace(old, new, 1))


EXTRA = RUNS.replace(",path\n", ",path,extra\n").replace("/r0\n", "/r0,1\n").replace("/r1\n", "/r1,2\n")
DAMAGED = [
    (RUNS[:-30], CURVES, "runs.csv line 3: ends in the middle of a row (a truncated file?)"),
    (
        RUNS + ROW + "\n",
        CURVES,
        "runs.csv line 4: repeats line 2 (env 'Reacher-v5', setting 'a_T = 0.55', seed 0); "
        "each must appear once",
    ),
    (*in_runs(",0,True", ",x,True"), "runs.csv line 2: seed = 'x' is not an integer >= 0"),
    (*in_runs(",0,True", ",1.5,True"), "runs.csv line 2: seed = '1.5' is not an integer >= 0"),
    (*in_runs("a_T = 0.55,a_T", ",a_T"), "runs.csv line 2: setting = '' is empty; expected text"),
    (*in_runs("Reacher-v5,", ","), "runs.csv line 2: env = '' is empty; expected text"),
    (*in_runs(",1000.0,", ",lots,"), "runs.csv line 2: final_bytes = 'lots' is not a number"),
    (*in_runs(",True,", ",yes,"), "runs.csv line 2: complete = 'yes' is not True or False"),
    (
        runs_with("Reacher-v5,a_T = 0.55,a_T"),
        CURVES,
        "runs.csv line 2: has 3 values for the 14 columns of the header",
    ),
    (
        EXTRA,
        CURVES,
        "runs.csv has the columns ['extra'] (unknown or repeated); expected those `mapreplay plot` "
        "writes, once each: ['env', 'setting', 'group', 'value', 'seed', 'complete', 'evaluations', "
        "'final_timestep', 'final_nodes', 'final_bytes', 'mean_return', 'final_return', 'runtime_s', "
        "'path']",
    ),
    (*in_curves(",2,-9.0", ",two,-9.0"), "curves.csv line 2: n = 'two' is not an integer >= 1"),
    (*in_curves(",-9.0,", ",abc,"), "curves.csv line 2: return_mean = 'abc' is not a number"),
    (
        *in_curves(",0.0,2,", ",-1,2,"),
        "curves.csv line 2: timestep = '-1' is not a time step (a number >= 0)",
    ),
    (
        RUNS,
        CURVES + CURVES.splitlines()[3] + "\n",
        "curves.csv line 5: repeats line 4 (env 'Reacher-v5', setting 'a_T = 0.55', timestep 100.0); "
        "each must appear once",
    ),
]


@pytest.mark.parametrize("runs, curves, message", DAMAGED)
def test_a_damaged_archive_is_one_line_naming_the_file_line_and_rule_and_writes_nothing(
    results, tmp_path, capsys, runs, curves, message
):
    archive = archive_of(tmp_path, runs, curves)
    out = tmp_path / "out"
    assert plot(results, out, "--archive", str(archive)) == 2
    assert one_line(capsys) == f"mapreplay plot: --archive {archive}: {message}\n"
    assert not out.exists()


def test_nothing_is_replaced_in_an_existing_out_when_the_archive_is_bad(results, tmp_path, capsys):
    """The issue's strings in curves.csv: the tables were written before the error came."""
    out = tmp_path / "out"
    assert plot(results, out) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    archive = archive_of(tmp_path, RUNS, curves_with(CURVE.replace(",-9.0,", ",abc,")))
    assert plot(results, out, "--archive", str(archive)) == 2
    one_line(capsys)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_an_archive_that_is_a_file_or_holds_a_folder_is_one_line(results, tmp_path, capsys):
    (tmp_path / "a.csv").write_text(RUNS)
    out = tmp_path / "out"
    assert plot(results, out, "--archive", str(tmp_path / "a.csv")) == 2
    assert one_line(capsys) == (
        f"mapreplay plot: --archive {tmp_path / 'a.csv'} is a file; name the folder "
        "holding a previous plot's runs.csv and curves.csv\n"
    )
    archive = tmp_path / "archive"
    (archive / "runs.csv").mkdir(parents=True)
    (archive / "curves.csv").write_text(CURVES)
    assert plot(results, out, "--archive", str(archive)) == 2
    assert one_line(capsys) == (
        f"mapreplay plot: --archive {archive}: runs.csv is a folder; expected the "
        "runs.csv and curves.csv files a previous plot wrote\n"
    )
    assert plot(results, out, "--archive", str(tmp_path / "none")) == 2
    assert one_line(capsys) == f"mapreplay plot: --archive {tmp_path / 'none'}: no such folder\n"
    assert not out.exists()


def test_an_out_that_is_a_file_is_one_line(results, tmp_path, capsys):
    (tmp_path / "out").write_text("notes")
    assert plot(results, tmp_path / "out") == 2
    assert one_line(capsys) == (
        f"mapreplay plot: --out {tmp_path / 'out'} is a file; name a folder for the figures and tables\n"
    )
    assert plot(results, tmp_path / "out" / "sub") == 2
    assert one_line(capsys) == (
        f"mapreplay plot: --out {tmp_path / 'out' / 'sub'} lies under "
        f"{tmp_path / 'out'}, which is a file; name a folder for the figures and "
        "tables\n"
    )
    assert (tmp_path / "out").read_text() == "notes"


def test_text_cells_that_a_spreadsheet_would_run_get_a_leading_quote(results, tmp_path):
    """The issue's =HYPERLINK(...) cells, copied as they were into runs.csv, summary.csv and
    curves.csv; numbers (a negative return) are left alone."""
    bad_env, bad_setting = '=HYPERLINK("http://x","y")', "@SUM(1)"
    runs = RUNS.replace("Reacher-v5", f'"{bad_env.replace(chr(34), chr(34) * 2)}"')
    runs = runs.replace("a_T = 0.55,a_T", f"{bad_setting},+a_T").replace("sweep/aT0.55/r0", "-r0")
    curves = CURVES.replace("Reacher-v5", f'"{bad_env.replace(chr(34), chr(34) * 2)}"')
    curves = curves.replace("a_T = 0.55,a_T", f"{bad_setting},+a_T")
    archive = archive_of(tmp_path, runs, curves)
    assert plot(results, tmp_path / "out", "--archive", str(archive)) == 0
    read = {n: pd.read_csv(tmp_path / "out" / n) for n in ("runs.csv", "summary.csv", "curves.csv")}
    r, s, c = read["runs.csv"].iloc[1:], read["summary.csv"].iloc[1:], read["curves.csv"].iloc[3:]
    assert set(r["env"]) == set(s["env"]) == set(c["env"]) == {"'" + bad_env}
    assert set(r["setting"]) == set(s["setting"]) == set(c["setting"]) == {"'" + bad_setting}
    assert set(r["group"]) == set(s["group"]) == set(c["group"]) == {"'+a_T"}
    assert list(r["path"]) == ["archive:-r0", "archive:sweep/aT0.55/r1"]  # "archive:" comes first
    assert list(r["final_return"]) == [-3.0, -4.0] and list(c["return_mean"]) == [-9.0, -5.5, -3.5]
    quoted = sum(
        text.count(",'") + text.count("\n'") + text.count("\"'")
        for text in ((tmp_path / "out" / n).read_text() for n in read)
    )
    assert quoted == 2 * 3 + 1 * 3 + 3 * 3  # runs: 2 rows x 3 cells; summary: 1 x 3; curves: 3 x 3


def test_two_matched_settings_with_one_label_are_two_rows(tmp_path):
    """The issue's capacities 200/300 and 600/700, one "FIFO ≡ a_T = 0.92" row of 4 seeds."""
    root = tmp_path / "sweep"
    for setting, caps in (("fifo_a", (200, 300)), ("fifo_b", (600, 700))):
        for seed, cap in enumerate(caps):
            meta = {
                "sweep": "s",
                "setting": setting,
                "env": IP,
                "seed": seed,
                "match": {"label": "a_T = 0.92", "per_seed": True, "capacity": cap, "given": True},
            }
            fifo_run(
                root / setting / f"{IP}__fifo__{seed}",
                capacity=cap,
                seed=seed,
                meta=meta,
                returns=[0, cap],
                sizes=[0, cap],
                wall_s=[0, 1],
            )
    assert plot(root, tmp_path / "out") == 0
    summary = pd.read_csv(tmp_path / "out" / "summary.csv")
    assert list(zip(summary["setting"], summary["seeds"], summary["final_return_mean"], strict=True)) == [
        ("FIFO ≡ a_T = 0.92 [sweep setting=s/fifo_a]", 2, 250.0),
        ("FIFO ≡ a_T = 0.92 [sweep setting=s/fifo_b]", 2, 650.0),
    ]


@pytest.fixture
def deep_root(tmp_path):
    """A folder for 1,100 nested folders, removed bottom-up afterwards: shutil.rmtree (and so
    pytest's clean-up of old temporary folders) recurses, and would fail on it."""
    root = tmp_path / "deep"
    yield root
    folders = []
    stack = [root]
    while stack:
        d = stack.pop()
        folders.append(d)
        for p in d.iterdir():
            if p.is_dir() and not p.is_symlink():
                stack.append(p)
            else:
                p.unlink()
    for d in reversed(folders):
        d.rmdir()


def test_a_run_under_1100_nested_folders_is_found(deep_root, tmp_path):
    deep = deep_root
    for _ in range(1100):  # one at a time: mkdir(parents=True) recurses too
        deep = deep / "d"
        deep.mkdir(parents=True)
    make_run(
        deep, returns=[1, 2], sizes=[2, 3], wall_s=[0, 1], activation_threshold=0.9, habituation_threshold=1.0
    )
    assert plot(deep_root, tmp_path / "out") == 0
    runs = pd.read_csv(tmp_path / "out" / "runs.csv")
    assert list(runs["path"]) == ["/".join(["d"] * 1100)] and list(runs["final_return"]) == [2.0]


def test_a_600k_row_metrics_csv_is_read_into_the_columns_plot_needs(tmp_path):
    """The issue's 33 MB file took 1.6 GB (one dict a row) and two minutes to plot; now the six
    columns the figures need are kept, as float64, and the rest is parsed and dropped."""
    run = tmp_path / "runs" / "r0"
    n = 600_000
    make_run(run, returns=[0, 1], sizes=[0, 1], wall_s=[0, 1], max_timesteps=n - 1)
    columns = list(rundir.CSV_COLUMNS)
    t = np.arange(n, dtype=float)
    values = {c: (t % 97) / 4 for c in columns} | {
        "timestep": t,
        "memory_size": t % 5000,
        "memory_bytes": 44 * (t % 5000),
    }
    with open(run / "metrics.csv", "w") as fh:
        fh.write(",".join(columns) + "\n")
        np.savetxt(fh, np.column_stack([values[c] for c in columns]), fmt="%.6g", delimiter=",")
    size = os.path.getsize(run / "metrics.csv")
    tracemalloc.start()
    r = load_run(run, keep=PLOTTED)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    kept = ["timestep", "eval_return_mean", "memory_size", "memory_bytes", "wall_s", "batch_diversity"]
    assert list(r.rows.columns) == kept and len(r.rows) == n
    assert peak < 8 * n * len(kept) + 16 * 2**20 and peak < 1.5 * size, f"{peak} bytes for a file of {size}"
    last = (n - 1) % 97 / 4
    assert r.rows[-1] == {
        "timestep": n - 1.0,
        "eval_return_mean": last,
        "memory_size": (n - 1) % 5000,
        "memory_bytes": 44 * ((n - 1) % 5000),
        "wall_s": last,
        "batch_diversity": last,
    }
    # the whole plot, in a process of its own: it took 2 GB and 190 s of CPU here; now about
    # 530 MB (about 240 of them the imports) and 16 s, the figures drawing each long curve's
    # envelope. The process gets a clean environment (the package's folder as its only path, one
    # malloc arena, one BLAS thread), so that what the suite ran before cannot change what it
    # measures (inheriting the suite's environment, it read 1.3 GB in CI where 530 MB alone), and
    # the plot's own growth is read beside the total: the peak after the imports, then at the end
    script = (
        "import resource; import matplotlib.pyplot, pandas; import mapreplay.plots.make; "
        "from mapreplay.cli import main; "
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024; "
        f"rc = main(['plot', {str(tmp_path / 'runs')!r}, '--out', {str(tmp_path / 'out')!r}]); "
        "print(rc, before, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)"
    )
    env = {
        "PATH": os.environ.get("PATH", "/usr/bin:/bin"),
        "HOME": os.environ.get("HOME", str(tmp_path)),
        "TMPDIR": str(tmp_path),
        "PYTHONPATH": str(Path(mapreplay.__file__).resolve().parents[1]),
        "MPLBACKEND": "Agg",
        "MALLOC_ARENA_MAX": "1",
        "OMP_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
    }
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=600, env=env, cwd=tmp_path
    )
    rc, before, rss = done.stdout.split("\n")[-2].split()
    assert rc == "0", (done.stdout, done.stderr[-2000:])
    # the plot's own growth (16 MB here; 1.5 GB before the typed reader), and the whole process
    assert int(rss) - int(before) < 2**29 and int(rss) < 2**31, (before, rss)
    runs = pd.read_csv(tmp_path / "out" / "runs.csv")
    assert list(runs["evaluations"]) == [n] and list(runs["final_nodes"]) == [(n - 1) % 5000]
    curves = pd.read_csv(tmp_path / "out" / "curves.csv")
    assert len(curves) == n and list(curves["return_mean"].iloc[-2:]) == [(n - 2) % 97 / 4, last]


def test_a_long_curve_is_drawn_as_its_envelope_by_hand(monkeypatch):
    from mapreplay.plots import curves

    t, mu, sd = np.arange(8.0), np.array([0.0, 5, 1, 1, 2, -3, 4, 4]), np.full(8, 0.5)
    assert all(np.array_equal(a, b) for a, b in zip(curves.drawn(t, mu, sd), (t, mu, mu - 0.5, mu + 0.5)))
    monkeypatch.setattr(curves, "MAX_DRAWN", 4)  # two runs of four steps: 0-3 and 4-7
    x, line, low, high = curves.drawn(t, mu, sd)
    assert x.tolist() == [0, 3, 4, 7] and line.tolist() == [0, 5, -3, 4]
    assert low.tolist() == [-0.5, -0.5, -3.5, -3.5] and high.tolist() == [5.5, 5.5, 4.5, 4.5]
