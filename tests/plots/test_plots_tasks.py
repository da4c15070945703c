"""``mapreplay plot`` on hand-made runs with the new columns: Figure 5 and Table 5 from the task
columns, the batch-diversity figure, and neither when no run has the columns."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib
import pandas as pd
import pytest

from mapreplay import plots
from mapreplay.cli import main as cli_main
from mapreplay.experiments.results import load_run
from mapreplay.plots.forgetting import switch_step
from run_fixtures import at_run, fifo_run, make_run

matplotlib.use("Agg")

HC = "mapreplay/HalfCheetahDirSwitch-v0"
NAN = math.nan
STEPS = dict(env=HC, switch_at=100, max_timesteps=200, timesteps=[0, 50, 100, 150, 200],
             sizes=[0, 50, 100, 150, 200], wall_s=[0, 1, 2, 3, 4])  # fmt: skip


def tasks(a, b, div):
    return {"eval_return_task_a": a, "eval_return_task_b": b, "batch_diversity": div}


@pytest.fixture(scope="module")
def out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """HalfCheetahDirSwitch, switch at 100 of 200 steps: the unbounded FIFO (2 seeds), a 20-row
    FIFO (2 seeds) and a map whose task-A return is negative at the switch; and an
    InvertedPendulum run without the new columns."""
    root = tmp_path_factory.mktemp("forgetting")
    f = "mapreplay-HalfCheetahDirSwitch-v0"
    fifo_run(root / "unbounded" / f"{f}__fifo__0", seed=0, returns=[0, 50, -5, 50, 80], **STEPS,
             columns=tasks([0, 50, 100, 100, 90], [-5, -5, -5, 50, 80], [NAN, 1, 2, 3, 4]))  # fmt: skip
    fifo_run(root / "unbounded" / f"{f}__fifo__1", seed=1, returns=[0, 50, -5, 60, 100], **STEPS,
             columns=tasks([0, 50, 200, 180, 190], [-5, -5, -5, 60, 100], [NAN, 3, 4, 5, 6]))  # fmt: skip
    fifo_run(root / "fifo20" / f"{f}__fifo__0", capacity=20, seed=0, returns=[0, 40, 0, 70, 90], **STEPS,
             columns=tasks([0, 40, 100, -50, -100], [-5, -5, 0, 70, 90], [NAN, 1, 1, 1, 1]))  # fmt: skip
    fifo_run(root / "fifo20" / f"{f}__fifo__1", capacity=20, seed=1, returns=[0, 40, 0, 30, 50], **STEPS,
             columns=tasks([0, 40, 50, 0, 25], [-5, -5, 0, 30, 50], [NAN, 1, 1, 1, 3]))  # fmt: skip
    at_run(root / "aT0.4" / f"{f}__gwr__0", 0.4, returns=[0, -20, 0, 5, 10], **STEPS,
           columns=tasks([0, -20, -10, -15, -30], [0, 0, 0, 5, 10], [NAN, 2, 2, 2, 2]))  # fmt: skip
    fifo_run(root / "ip" / "InvertedPendulum-v5__fifo__0", returns=[1, 2, 3], sizes=[0, 50, 100],
             wall_s=[0, 1, 2])  # fmt: skip
    assert cli_main(["plot", str(root), "--out", str(root / "report")]) == 0
    return root / "report"


def test_the_files_are_written(out: Path) -> None:
    for stem in ("fig5_forgetting", "fig_batch_diversity"):
        for ext in ("png", "pdf"):
            assert (out / f"{stem}.{ext}").stat().st_size > 1000
    for name in ("table5_forgetting.csv", "curves_tasks.csv", "curves_diversity.csv"):
        assert (out / name).is_file()


def test_table5_numbers(out: Path) -> None:
    t = pd.read_csv(out / "table5_forgetting.csv")
    assert list(t["setting"]) == ["baseline", "a_T = 0.4", "FIFO 20"]  # the IP run has no task columns
    b, g, f = (t.iloc[i] for i in range(3))
    assert (b["seeds"], b["switch"], b["final_bytes_mean"]) == (2, 100, 200 * 40)
    assert (b["task_a_at_switch_mean"], b["task_a_at_switch_std"]) == (150, 50)
    assert (b["task_a_end_mean"], b["task_a_end_std"]) == (140, 50)
    assert (b["kept_mean"], b["kept_std"], b["kept_n"]) == (pytest.approx(0.925), pytest.approx(0.025), 2)
    assert (b["task_b_end_mean"], b["task_b_end_std"]) == (90, 10)
    assert (f["task_a_at_switch_mean"], f["task_a_at_switch_std"]) == (75, 25)
    assert (f["task_a_end_mean"], f["task_a_end_std"]) == (-37.5, 62.5)
    assert (f["kept_mean"], f["kept_std"]) == (-0.25, 0.75)  # -100 / 100 and 25 / 50
    # a negative return at the switch: no fraction
    assert (g["task_a_at_switch_mean"], g["task_a_end_mean"], g["kept_n"]) == (-10, -30, 0)
    assert math.isnan(g["kept_mean"])


def test_report_has_table5(out: Path) -> None:
    text = (out / "report.md").read_text()
    assert "Table 5: task-A return kept at the end, as a fraction of the return at the switch, " + HC in text
    assert ("| FIFO 20 | 2 | 7.81 KiB | 100 | 75.0 ± 25.0 | -37.5 ± 62.5 | -0.25 ± 0.75 | 70.0 ± 20.0 |"
            in text)  # fmt: skip
    assert "| a_T = 0.4 | 1 | 7.81 KiB | 100 | -10.0 ± 0.0 | -30.0 ± 0.0 | – (0 of 1) | 10.0 ± 0.0 |" in text
    assert "![fig5_forgetting.png](fig5_forgetting.png)" in text
    assert "![fig_batch_diversity.png](fig_batch_diversity.png)" in text


def test_task_and_diversity_curves(out: Path) -> None:
    c = pd.read_csv(out / "curves_tasks.csv")
    row = c[(c["setting"] == "FIFO 20") & (c["task"] == "a") & (c["timestep"] == 150)].iloc[0]
    assert (row["n"], row["mean"], row["std"]) == (2, -25, 25)
    d = pd.read_csv(out / "curves_diversity.csv")
    base = d[d["setting"] == "baseline"]
    assert list(base["timestep"]) == [50, 100, 150, 200]  # step 0 (NaN: an empty memory) left out
    assert list(base["mean"]) == [2, 3, 4, 5] and list(base["std"]) == [1, 1, 1, 1]
    assert list(d[d["setting"] == "FIFO 20"]["mean"]) == [1, 1, 1, 2]


def test_without_the_columns_neither_is_drawn(tmp_path: Path) -> None:
    fifo_run(tmp_path / "InvertedPendulum-v5__fifo__0", returns=[1, 2, 3], sizes=[0, 50, 100],
             wall_s=[0, 1, 2])  # fmt: skip
    files = {p.name for p in plots.make_report(tmp_path, tmp_path / "r")}
    assert not files & {"fig5_forgetting.png", "fig_batch_diversity.png", "table5_forgetting.csv"}
    assert "Forgetting" not in (tmp_path / "r" / "report.md").read_text()


def test_switch_step_defaults_to_the_environments(tmp_path: Path) -> None:
    run = make_run(tmp_path / "r", env="mapreplay/ReacherSwitch-v0", returns=[0], sizes=[0], wall_s=[0],
                   timesteps=[0])  # fmt: skip
    assert switch_step(load_run(run)) == 50_000  # no switch_at in its config: the env's default
    other = make_run(tmp_path / "s", env="Reacher-v5", returns=[0], sizes=[0], wall_s=[0], timesteps=[0])
    assert math.isnan(switch_step(load_run(other)))
