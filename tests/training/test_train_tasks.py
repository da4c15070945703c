"""The training loop's new columns: batch_diversity (changes no other column) and, on a
task-switching environment, each task evaluated separately, the memory saved at the switch,
and a resume across the switch that equals the uninterrupted run."""

import csv
import json
import math

import pytest
from training_helpers import SMALL, results

import mapreplay.training.evaluation as evaluation
from mapreplay.memory import FIFOReplay
from mapreplay.training.config import TrainConfig
from mapreplay.training.loop import (
    CSV_COLUMNS,
    SWITCH_MEMORY_FILE,
    TASK_COLUMNS,
    WALL_CLOCK_COLUMNS,
    read_metrics,
    resume,
    train,
)

# ReacherSwitch: 50-step episodes, task B from the reset at step 150 on; evaluations at 0..300
SWITCH = dict(env="mapreplay/ReacherSwitch-v0", switch_at=150, max_timesteps=300, start_timesteps=100,
              eval_freq=100, eval_episodes=1, progress=False)  # fmt: skip


def columns(run):
    with open(run / "metrics.csv") as fh:
        return tuple(next(csv.reader(fh)))


def test_the_columns():
    assert CSV_COLUMNS == (
        "timestep", "eval_return_mean", "eval_return_std", "memory_size", "memory_bytes", "wall_s",
        "steps_per_s", "env_s", "act_s", "update_s", "mem_add_s", "mem_sample_s", "eval_s",
        "batch_diversity")  # fmt: skip
    assert TASK_COLUMNS == ("eval_return_task_a", "eval_return_task_b")


@pytest.mark.parametrize("memory", ["gwr", "fifo", "reservoir"])
def test_batch_diversity_changes_no_other_column(tmp_path, monkeypatch, memory):
    kw = dict(capacity=200) if memory == "reservoir" else {}
    cfg = TrainConfig(memory=memory, runs_dir=str(tmp_path), **SMALL, **kw)
    measured = train(cfg)
    monkeypatch.setattr(evaluation, "batch_diversity", lambda memory, batch_size: math.nan)  # not measured
    unmeasured = train(cfg)
    assert columns(measured) == columns(unmeasured) == CSV_COLUMNS
    others = [c for c in CSV_COLUMNS if c not in WALL_CLOCK_COLUMNS and c != "batch_diversity"]
    rows, rows_without = read_metrics(measured), read_metrics(unmeasured)
    assert [[r[c] for c in others] for r in rows] == [[r[c] for c in others] for r in rows_without]
    div = [r["batch_diversity"] for r in rows]
    assert math.isnan(div[0]) and all(d > 0 for d in div[1:])  # empty at step 0
    assert all(math.isnan(r["batch_diversity"]) for r in rows_without)


@pytest.fixture(scope="module")
def switched(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("switch")
    return train(TrainConfig(memory="fifo", runs_dir=str(tmp), run_name="whole", **SWITCH))


def test_each_task_is_evaluated_and_the_mean_is_the_current_tasks(switched):
    assert columns(switched) == CSV_COLUMNS + TASK_COLUMNS
    assert json.loads((switched / "config.json").read_text())["metrics_columns"] == list(
        CSV_COLUMNS + TASK_COLUMNS
    )
    rows = read_metrics(switched)
    assert [r["timestep"] for r in rows] == [0, 100, 200, 300]
    current = ["a", "a", "b", "b"]  # the training env's task: B from its reset at step 150
    for row, task in zip(rows, current, strict=True):
        assert row["eval_return_mean"] == row[f"eval_return_task_{task}"]
        assert row["eval_return_std"] == 0.0  # one episode per task
    assert rows[0]["eval_return_task_a"] != rows[0]["eval_return_task_b"]  # other targets


def test_the_memory_is_saved_at_the_first_evaluation_of_task_b(switched):
    at_switch = FIFOReplay.load(switched / SWITCH_MEMORY_FILE)
    assert len(at_switch) == 200 and len(FIFOReplay.load(switched / "memory.npz")) == 300
    # what the memory held then: the first 200 transitions of the run
    final = FIFOReplay.load(switched / "memory.npz")
    assert (at_switch.states[:200] == final.states[:200]).all()


def test_a_namespaced_env_id_makes_a_plain_folder_name(tmp_path):
    short = SWITCH | dict(max_timesteps=60, eval_freq=60)
    cfg = TrainConfig(memory="fifo", runs_dir=str(tmp_path), **short)
    run = train(cfg)
    assert run.parent == tmp_path and run.name.startswith("mapreplay-ReacherSwitch-v0__fifo__0__")


@pytest.mark.parametrize("at", [130, 260])  # mid-episode, before and after the switch
def test_resume_across_the_switch_equals_the_uninterrupted_run(switched, tmp_path, monkeypatch, crash_at, at):
    crash_at(at)
    cfg = TrainConfig(memory="fifo", runs_dir=str(tmp_path), run_name="cut", checkpoint_every=130, **SWITCH)
    with pytest.raises(RuntimeError, match="simulated crash"):
        train(cfg)
    monkeypatch.undo()
    run = resume(tmp_path / "cut")
    keep = [c for c in CSV_COLUMNS + TASK_COLUMNS if c not in WALL_CLOCK_COLUMNS]
    assert results(run, keep) == results(switched, keep)
    assert (
        FIFOReplay.load(run / SWITCH_MEMORY_FILE).states
        == FIFOReplay.load(switched / SWITCH_MEMORY_FILE).states
    ).all()


def test_switch_at_is_only_for_task_switching_envs():
    with pytest.raises(
        ValueError,
        match=r"^switch_at is for the task-switching environments \(mapreplay/"
        r"ReacherSwitch-v0, mapreplay/HalfCheetahDirSwitch-v0\); 'Reacher-v5' is not one$",
    ):
        TrainConfig(env="Reacher-v5", switch_at=10).validate(check_env=False)
    with pytest.raises(ValueError, match="^switch_at must be a non-negative integer; got -5$"):
        TrainConfig(env="mapreplay/ReacherSwitch-v0", switch_at=-5).validate(check_env=False)
