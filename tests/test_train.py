"""The training loop (Algorithm 1): run folder, metrics, determinism, checkpoints and resume."""

import csv
import dataclasses
import json
import os
import signal
import time

import numpy as np
import pytest

from mapreplay.config import TrainConfig
from mapreplay.memory import FIFOReplay, GWRReplay, ReservoirReplay
from mapreplay.train import (
    CSV_COLUMNS,
    METRIC_COLUMNS,
    WALL_CLOCK_COLUMNS,
    _Run,
    read_metrics,
    resume,
    train,
)

SMALL = dict(max_timesteps=300, start_timesteps=150, eval_freq=120, eval_episodes=2, progress=False)
RESULT_COLUMNS = [c for c in CSV_COLUMNS if c not in WALL_CLOCK_COLUMNS]


def small(tmp, memory, **kw) -> TrainConfig:
    return TrainConfig(memory=memory, runs_dir=str(tmp), **(SMALL | kw))


def results(run_dir, columns=RESULT_COLUMNS):
    # "nan" for NaN (batch_diversity before the memory holds a transition), which equals itself
    return [["nan" if row[c] != row[c] else row[c] for c in columns] for row in read_metrics(run_dir)]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One small InvertedPendulum run per memory, shared by the tests that only read it."""
    tmp = tmp_path_factory.mktemp("runs")
    return {m: train(small(tmp, m)) for m in ("gwr", "fifo")}


@pytest.mark.parametrize("memory", ["gwr", "fifo"])
def test_run_folder(runs, memory):
    run = runs[memory]
    assert run.name.startswith(f"InvertedPendulum-v5__{memory}__0__")
    assert {p.name for p in run.iterdir()} == {
        "config.json", "metrics.csv", "state.json", "summary.json", "agent.pt", "memory.npz", ".lock"}
    with open(run / "metrics.csv") as fh:
        header = next(csv.reader(fh))
    assert tuple(header[:7]) == METRIC_COLUMNS == (
        "timestep", "eval_return_mean", "eval_return_std", "memory_size", "memory_bytes",
        "wall_s", "steps_per_s")
    rows = read_metrics(run)
    assert [r["timestep"] for r in rows] == [0, 120, 240, 300]  # step 0, every 120, the end
    config = json.loads((run / "config.json").read_text())
    assert config["config"] == small(run.parent, memory).to_dict()
    assert config["mapreplay_version"] == "0.1.0"
    assert {"torch", "gymnasium", "mujoco", "numpy"} <= set(config["versions"])
    assert json.loads((run / "state.json").read_text())["status"] == "finished"
    mem = (GWRReplay if memory == "gwr" else FIFOReplay).load(run / "memory.npz")
    assert len(mem) == rows[-1]["memory_size"]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["timesteps"] == 300 and summary["final_return"] == rows[-1]["eval_return_mean"]


def test_fifo_stores_every_step(runs):
    rows = read_metrics(runs["fifo"])
    assert [r["memory_size"] for r in rows] == [0, 120, 240, 300]
    assert [r["memory_bytes"] for r in rows] == [1024 * 44] * 4  # 1024 rows of (4+1+4+1+1) f32


def test_reservoir_memory_run(tmp_path):
    """--memory reservoir --capacity 200: full after 200 of the 300 steps, then a sample of all."""
    run = train(small(tmp_path, "reservoir", capacity=200))
    rows = read_metrics(run)
    assert [r["memory_size"] for r in rows] == [0, 120, 200, 200]
    assert [r["memory_bytes"] for r in rows] == [200 * 44] * 4  # 200 rows of (4+1+4+1+1) f32
    mem = ReservoirReplay.load(run / "memory.npz")
    assert (len(mem), mem.seen, mem.capacity) == (200, 300, 200)
    assert json.loads((run / "summary.json").read_text())["memory"] == "reservoir"


def test_time_split_is_recorded(runs):
    last = read_metrics(runs["gwr"])[-1]
    assert last["update_s"] > 0 and last["mem_add_s"] > 0 and last["mem_sample_s"] > 0
    assert last["env_s"] > 0 and last["eval_s"] > 0
    assert last["wall_s"] >= last["update_s"] + last["mem_add_s"] + last["env_s"]


@pytest.mark.parametrize("memory", ["gwr", "fifo"])
def test_same_seed_same_metrics(runs, tmp_path, memory):
    again = train(small(tmp_path, memory))
    assert results(again) == results(runs[memory])  # every column but the wall-clock ones


def test_another_seed_other_metrics(runs, tmp_path):
    other = train(small(tmp_path, "gwr", seed=1))
    assert results(other) != results(runs["gwr"])


def crash_after_checkpoint(monkeypatch, at: int):
    original = _Run._checkpoint

    def checkpoint_then_crash(self, status="running"):
        original(self, status)
        if self.t == at:
            raise RuntimeError("simulated crash")

    monkeypatch.setattr(_Run, "_checkpoint", checkpoint_then_crash)


@pytest.mark.parametrize("memory", ["gwr", "fifo"])
def test_resume_after_a_crash_equals_the_uninterrupted_run(runs, tmp_path, monkeypatch, memory):
    cfg = small(tmp_path, memory, checkpoint_every=100, run_name="crashed")
    crash_after_checkpoint(monkeypatch, at=200)  # mid-training, mid-episode
    with pytest.raises(RuntimeError, match="simulated crash"):
        train(cfg)
    monkeypatch.undo()
    run = tmp_path / "crashed"
    assert json.loads((run / "state.json").read_text())["checkpoint"] == "checkpoint-000000200"
    assert (run / "checkpoint-000000200").is_dir() and not (run / "checkpoint-000000100").exists()
    assert resume(run) == run
    assert results(run, RESULT_COLUMNS) == results(runs[memory], RESULT_COLUMNS)  # memory_bytes too
    assert not list(run.glob("checkpoint-*"))  # removed once the run finished


def test_truncation_ends_the_episode_but_is_not_done(tmp_path, monkeypatch):
    """Pendulum-v1 never terminates; its 200-step time limit must reach the memory as done=0.
    A crash in the third episode also checks the replay of an episode that began with an
    unseeded reset (the environment's generator state is restored, then the actions replayed)."""
    kw = dict(env="Pendulum-v1", max_timesteps=450, start_timesteps=430, eval_freq=450,
              eval_episodes=1, checkpoint_every=425)
    whole = train(small(tmp_path, "fifo", run_name="whole", **kw))
    mem = FIFOReplay.load(whole / "memory.npz")
    assert len(mem) == 450 and not mem.dones[:450].any()
    assert json.loads((whole / "summary.json").read_text())["episodes"] == 2
    # episode starts: state[i] != next_state[i-1] exactly at the two truncations
    breaks = np.flatnonzero((mem.states[1:450] != mem.next_states[:449]).any(axis=1)) + 1
    assert breaks.tolist() == [200, 400]

    crash_after_checkpoint(monkeypatch, at=425)
    with pytest.raises(RuntimeError):
        train(small(tmp_path, "fifo", run_name="cut", **kw))
    monkeypatch.undo()
    cut = resume(tmp_path / "cut")
    assert results(cut) == results(whole)
    np.testing.assert_array_equal(FIFOReplay.load(cut / "memory.npz").states, mem.states)


def test_a_finished_run_is_returned_as_is(runs):
    run = runs["fifo"]
    before = (run / "metrics.csv").read_text()
    cfg = dataclasses.replace(small(run.parent, "fifo"), progress=True)  # display-only change
    assert train(cfg, run) == run
    assert resume(run) == run
    assert (run / "metrics.csv").read_text() == before


def test_other_settings_are_refused_for_an_existing_run(runs):
    with pytest.raises(ValueError, match=r"other settings \(seed\)"):
        train(small(runs["fifo"].parent, "fifo", seed=5), runs["fifo"])


def test_resume_needs_a_run_folder(tmp_path):
    with pytest.raises(ValueError, match="not a mapreplay run folder"):
        resume(tmp_path)
    with pytest.raises(ValueError, match="no such directory"):
        resume(tmp_path / "missing")


def test_run_dir_argument_and_no_checkpoint_restarts(tmp_path):
    cfg = small(tmp_path, "fifo", max_timesteps=160, start_timesteps=160)
    run = train(cfg, tmp_path / "mine")
    assert run == tmp_path / "mine"
    # a run that died before its first checkpoint starts over in its folder
    (run / "state.json").write_text(json.dumps({"status": "running", "checkpoint": None}))
    before = results(run)
    assert resume(run) == run and results(run) == before


# ------------------------------------------------------------------------------------------------
# one process per run folder; SIGTERM stops like Ctrl-C


def test_a_run_folder_being_trained_is_refused_and_left_alone(tmp_path):
    from mapreplay.runlock import RunLockedError, run_lock

    run = tmp_path / "busy"
    run.mkdir()
    with run_lock(run):  # as another process training it would
        with pytest.raises(RunLockedError, match=rf"being trained by another process \(pid {os.getpid()} "):
            train(small(tmp_path, "fifo"), run)
        assert [p.name for p in run.iterdir()] == [".lock"]  # nothing written
    # free again: the same call trains
    assert train(small(tmp_path, "fifo", max_timesteps=160, start_timesteps=160), run) == run
    assert read_metrics(run)[-1]["timestep"] == 160


def test_the_lock_is_exclusive_and_released(tmp_path):
    from mapreplay.runlock import RunLockedError, run_lock

    with run_lock(tmp_path):
        with pytest.raises(RunLockedError), run_lock(tmp_path):
            pass
    with run_lock(tmp_path):  # released by the first
        assert (tmp_path / ".lock").read_text().startswith(f"pid {os.getpid()} on ")


def test_a_fresh_start_never_overwrites_a_run_that_appeared_meanwhile(runs):
    from mapreplay.runlock import RunLockedError

    run = runs["fifo"]
    before = (run / "metrics.csv").read_text()
    with pytest.raises(RunLockedError, match="already holds a run"):
        _Run(small(run.parent, "fifo"), run, resume=False).run()
    assert (run / "metrics.csv").read_text() == before


def test_sigterm_asks_for_a_checkpoint_and_never_escalates():
    from mapreplay.train import _StopFlag

    before = signal.getsignal(signal.SIGTERM)  # SIG_DFL, or Ray's if a test started one here
    with _StopFlag() as stop:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)  # the handler runs in this (the main) thread
        assert stop.set
        os.kill(os.getpid(), signal.SIGTERM)  # a second SIGTERM: still just the flag
        time.sleep(0.05)
        with pytest.raises(KeyboardInterrupt):  # a second Ctrl-C stops at once
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
    assert signal.getsignal(signal.SIGTERM) is before  # put back


def test_training_interrupted_survives_pickling(tmp_path):
    import pickle

    from mapreplay.train import TrainingInterrupted

    exc = pickle.loads(pickle.dumps(TrainingInterrupted(tmp_path, 1200)))
    assert (type(exc), exc.run_dir, exc.timestep) == (TrainingInterrupted, tmp_path, 1200)
    assert str(exc) == f"interrupted at step 1200; checkpoint saved in {tmp_path}"
