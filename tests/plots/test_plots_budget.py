"""Table 6 and Figure 6 (``mapreplay plot`` on task-switching runs at a byte budget), on hand-made
runs: every figure by hand, Welch's t against the float16 reservoir, and nothing without a budget."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib
import pandas as pd
import pytest

from mapreplay.cli import main as cli_main
from mapreplay.experiments.results import load_run
from mapreplay.plots.budget import budget_runs, kept_of_means, mean_std, welch
from run_fixtures import fifo_run, make_run

matplotlib.use("Agg")

HC = "mapreplay/HalfCheetahDirSwitch-v0"
F = "mapreplay-HalfCheetahDirSwitch-v0"
NAN = math.nan
# the switch at 20k of 40k steps; the last 20k steps are the evaluations after 20k: 30k and 40k
STEPS = dict(env=HC, switch_at=20_000, max_timesteps=40_000, timesteps=[0, 10_000, 20_000, 30_000, 40_000],
             sizes=[0, 50, 100, 100, 100], wall_s=[0, 1, 2, 3, 4])  # fmt: skip
BUDGET = dict(capacity_bytes=3000, storage_dtype="float16")
TASKS_ONLY = {"eval_return_task_a": [0, 1, 2, 3, 4], "eval_return_task_b": [0, 0, 0, 1, 2]}


def run(path: Path, memory: str, seed: int, a: list[float], b: list[float], div: list[float], **kw) -> Path:
    columns = {"eval_return_task_a": a, "eval_return_task_b": b, "batch_diversity": div}
    return make_run(path / f"{F}__{memory}__{seed}", memory=memory, seed=seed, returns=a, columns=columns,
                    **STEPS, **kw)  # fmt: skip


@pytest.fixture(scope="module")
def out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("budget")
    res, cov = root / "reservoir_f16", root / "coverage_f16"
    # kept 0.8 and 0.5, task B at the end 20 and 40
    run(res, "reservoir", 0, [0, 50, 100, 90, 80], [-5, -5, -5, 10, 20], [NAN, 1, 2, 3, 4], **BUDGET)
    run(res, "reservoir", 1, [0, 60, 200, 150, 100], [-5, -5, -5, 30, 40], [NAN, 2, 2, 2, 2], **BUDGET)
    # kept 0.95 and 0.85, task B at the end 60 and 80
    run(cov, "coverage", 0, [0, 50, 100, 100, 95], [-5, -5, -5, 50, 60], [NAN, 3, 3, 3, 3], **BUDGET)
    run(cov, "coverage", 1, [0, 50, 100, 100, 85], [-5, -5, -5, 70, 80], [NAN, 4, 4, 4, 4], **BUDGET)
    fifo_run(root / "unbounded" / f"{F}__fifo__0", seed=0, returns=[0, 1, 2, 3, 4], **STEPS,
             columns=TASKS_ONLY)  # fmt: skip
    assert cli_main(["plot", str(root), "--out", str(root / "report")]) == 0
    return root / "report"


def test_welch_by_hand():
    # kept: coverage [0.95, 0.85] against the reservoir [0.8, 0.5]: means 0.9 and 0.65, variances
    # of the mean 0.005 / 2 and 0.045 / 2: t = 0.25 / sqrt(0.025); df = 0.025^2 / (0.0025^2 + 0.0225^2)
    t, df = welch([0.95, 0.85], [0.8, 0.5])
    assert t == pytest.approx(0.25 / math.sqrt(0.025), rel=1e-12)
    assert df == pytest.approx(0.025**2 / (0.0025**2 + 0.0225**2), rel=1e-12)
    assert welch([60, 80], [20, 40]) == (pytest.approx(40 / math.sqrt(200)), pytest.approx(2.0))
    assert all(math.isnan(x) for x in welch([1.0], [1.0, 2.0])) and all(
        math.isnan(x) for x in welch([1, 1], [2, 2])
    )
    assert mean_std([1.0, 3.0, NAN]) == (2.0, math.sqrt(2.0), 2)
    assert math.isnan(mean_std([5.0])[1])


def test_kept_of_means_by_hand():
    def seed(end: float, switch: float) -> dict[str, float]:
        return {"task_a_end": end, "task_a_at_switch": switch}

    # (90 + 30) / (100 + 200): the means' ratio, not the fractions' mean (0.9 + 0.15) / 2
    assert kept_of_means([seed(90, 100), seed(30, 200)]) == pytest.approx(0.4)
    # a seed with no return at the end leaves both means: 90 / 100, not 90 / ((100 + 300) / 2)
    assert kept_of_means([seed(90, 100), seed(NAN, 300)]) == pytest.approx(0.9)
    assert kept_of_means([seed(90, 100), seed(50, NAN)]) == pytest.approx(0.9)
    assert math.isnan(kept_of_means([seed(NAN, 100)]))
    assert math.isnan(kept_of_means([seed(10, -50), seed(10, 0)]))  # no task A learned: no fraction


def test_table6_by_hand(out: Path) -> None:
    t = pd.read_csv(out / "table6_budget.csv").set_index("setting")
    assert list(t.index) == ["baseline", "reservoir 0.003 MB float16", "coverage 0.003 MB float16"]
    cov, res = t.loc["coverage 0.003 MB float16"], t.loc["reservoir 0.003 MB float16"]
    assert (cov["seeds"], cov["budget"], cov["reference"]) == (2, 3000, "reservoir 0.003 MB float16")
    assert (cov["task_a_at_switch_mean"], cov["task_a_end_mean"], cov["task_b_end_mean"]) == (100, 90, 70)
    assert cov["kept_mean"] == pytest.approx(0.9) and cov["kept_std"] == pytest.approx(math.sqrt(0.005))
    assert cov["task_a_last_mean"] == pytest.approx(
        (97.5 + 92.5) / 2
    )  # 30k and 40k: (100 + 95) / 2, (100 + 85) / 2
    assert cov["task_b_last_mean"] == pytest.approx((55 + 75) / 2)
    assert cov["diversity_mean"] == 3.5  # each run's mean over its evaluations: 3 and 4
    assert cov["t_kept"] == pytest.approx(0.25 / math.sqrt(0.025)) and cov["df_task_b_end"] == pytest.approx(
        2
    )
    assert cov["t_task_b_end"] == pytest.approx(40 / math.sqrt(200))
    assert res["kept_mean"] == pytest.approx(0.65) and math.isnan(res["t_kept"])  # the reference itself
    # of the means: the reservoir's end 90 over its switch 150 (not the seeds' 0.8 and 0.5 averaged)
    assert res["kept_of_means"] == pytest.approx(0.6) and cov["kept_of_means"] == pytest.approx(0.9)
    assert res["diversity_mean"] == pytest.approx((2.5 + 2.0) / 2)
    assert math.isnan(t.loc["baseline", "budget"])  # the unbounded FIFO joins, with no budget


def test_the_report_and_figure(out: Path) -> None:
    assert (out / "fig6_budget.png").stat().st_size > 1000 and (out / "fig6_budget.pdf").is_file()
    text = (out / "report.md").read_text()
    assert "## Forgetting at one byte budget" in text
    assert "Welch's t against reservoir 0.003 MB float16" in text
    assert "| coverage 0.003 MB float16 | 2 | " in text and "| 0.90 ± 0.07 | 0.90 |" in text
    assert "| 0.65 ± 0.21 | 0.60 |" in text  # the reservoir: kept, then kept of the means


def test_nothing_without_a_budget(tmp_path: Path) -> None:
    r = fifo_run(tmp_path / f"{F}__fifo__0", returns=[0, 1, 2, 3, 4], **STEPS,
                 columns=TASKS_ONLY)  # fmt: skip
    assert budget_runs([load_run(r)]) == []
