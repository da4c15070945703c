"""The training loop (Algorithm 1): run folder, metrics, determinism, checkpoints and resume."""

import csv
import dataclasses
import json
import os
import signal
import time

import numpy as np
import pytest
from training_helpers import RESULT_COLUMNS, SMALL, results

import mapreplay
from mapreplay.memory import FIFOReplay, GWRReplay, ReservoirReplay
from mapreplay.training.config import TrainConfig
from mapreplay.training.loop import (
    CSV_COLUMNS,
    METRIC_COLUMNS,
    _Run,
    read_metrics,
    resume,
    train,
)


def small(tmp, memory, **kw) -> TrainConfig:
    return TrainConfig(memory=memory, runs_dir=str(tmp), **(SMALL | kw))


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
        "config.json",
        "metrics.csv",
        "state.json",
        "summary.json",
        "agent.pt",
        "memory.npz",
        ".lock",
    }
    with open(run / "metrics.csv") as fh:
        header = next(csv.reader(fh))
    assert (
        tuple(header[:7])
        == METRIC_COLUMNS
        == (
            "timestep",
            "eval_return_mean",
            "eval_return_std",
            "memory_size",
            "memory_bytes",
            "wall_s",
            "steps_per_s",
        )
    )
    rows = read_metrics(run)
    assert [r["timestep"] for r in rows] == [0, 120, 240, 300]  # step 0, every 120, the end
    config = json.loads((run / "config.json").read_text())
    assert config["config"] == small(run.parent, memory).to_dict()
    assert config["mapreplay_version"] == mapreplay.__version__ == "0.2.0"
    assert {"torch", "gymnasium", "mujoco", "numpy"} <= set(config["versions"])
    assert json.loads((run / "state.json").read_text())["status"] == "finished"
    mem = (GWRReplay if memory == "gwr" else FIFOReplay).load(run / "memory.npz")
    assert len(mem) == rows[-1]["memory_size"]
    summary = json.loads((run / "summary.json").read_text())
    assert summary["timesteps"] == 300 and summary["final_return"] == rows[-1]["eval_return_mean"]


def test_fifo_stores_every_step(runs):
    rows = read_metrics(runs["fifo"])
    assert [r["memory_size"] for r in rows] == [0, 120, 240, 300]
    # none at step 0 (an empty buffer allocates no rows), then 1024 rows of (4+1+4+1+1) f32
    assert [r["memory_bytes"] for r in rows] == [0] + [1024 * 44] * 3


def test_reservoir_memory_run(tmp_path):
    """--memory reservoir --capacity 200: full after 200 of the 300 steps, then a sample of all."""
    run = train(small(tmp_path, "reservoir", capacity=200))
    rows = read_metrics(run)
    assert [r["memory_size"] for r in rows] == [0, 120, 200, 200]
    assert [r["memory_bytes"] for r in rows] == [0] + [200 * 44] * 3  # 200 rows of (4+1+4+1+1) f32
    mem = ReservoirReplay.load(run / "memory.npz")
    assert (len(mem), mem.seen, mem.capacity) == (200, 300, 200)
    assert json.loads((run / "summary.json").read_text())["memory"] == "reservoir"


def test_a_reservoir_that_never_fills_runs_the_fifo_baselines_run(runs, tmp_path):
    """A reservoir holding every step draws no replacement, so its sampling draws are the FIFO's:
    a byte-matched reservoir larger than the run (docs/EQUAL_SIZE.md) is the baseline's run."""
    run = train(small(tmp_path, "reservoir", capacity=1_000_000))
    columns = [c for c in RESULT_COLUMNS if c != "memory_bytes"]  # the arrays grow differently
    assert results(run, columns) == results(runs["fifo"], columns)
    a = FIFOReplay.load(runs["fifo"] / "memory.npz").sample(64)
    b = ReservoirReplay.load(run / "memory.npz").sample(64)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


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


_ORIGINAL_CHECKPOINT = _Run._checkpoint


@pytest.mark.parametrize("memory", ["gwr", "fifo"])
def test_resume_after_a_crash_equals_the_uninterrupted_run(crash_at, runs, tmp_path, monkeypatch, memory):
    cfg = small(tmp_path, memory, checkpoint_every=100, run_name="crashed")
    crash_at(200)  # mid-training, mid-episode
    with pytest.raises(RuntimeError, match="simulated crash"):
        train(cfg)
    monkeypatch.undo()
    run = tmp_path / "crashed"
    assert json.loads((run / "state.json").read_text())["checkpoint"] == "checkpoint-000000200"
    assert (run / "checkpoint-000000200").is_dir() and not (run / "checkpoint-000000100").exists()
    assert resume(run) == run
    assert results(run, RESULT_COLUMNS) == results(runs[memory], RESULT_COLUMNS)  # memory_bytes too
    assert not list(run.glob("checkpoint-*"))  # removed once the run finished


def test_a_run_recorded_without_flush_denormals_resumes_without_it(crash_at, tmp_path, monkeypatch):
    """A new run records flush_denormals (on by default) and its agent uses it; a run folder
    written before the setting existed (no such key in config.json) resumes with it off, as that
    code ran, and ``train`` with today's default still continues it."""
    made = []
    original = _Run._setup

    def setup_and_note(self):
        original(self)
        made.append(self.agent.flush_denormals)

    monkeypatch.setattr(_Run, "_setup", setup_and_note)
    cfg = small(tmp_path, "fifo", checkpoint_every=100, run_name="old")
    crash_at(200)
    with pytest.raises(RuntimeError, match="simulated crash"):
        train(cfg)
    config_file = tmp_path / "old" / "config.json"
    config = json.loads(config_file.read_text())
    assert config["config"]["flush_denormals"] is True and made == [True]
    del config["config"]["flush_denormals"]  # as older code wrote it
    config_file.write_text(json.dumps(config))
    monkeypatch.setattr(_Run, "_checkpoint", _ORIGINAL_CHECKPOINT)  # no more crashes
    assert train(cfg, tmp_path / "old") == tmp_path / "old"
    assert made == [True, False]


def test_a_checkpoint_from_before_a_column_existed_resumes(crash_at, runs, tmp_path, monkeypatch):
    """A run started by an older version (no batch_diversity: not in its config.json's
    metrics_columns, its metrics.csv or its checkpoint's rows) continues under this one, and goes
    on without the column, as it began."""
    cfg = small(tmp_path, "gwr", checkpoint_every=100, run_name="old")
    crash_at(200)
    with pytest.raises(RuntimeError, match="simulated crash"):
        train(cfg)
    monkeypatch.setattr(_Run, "_checkpoint", _ORIGINAL_CHECKPOINT)
    run = tmp_path / "old"
    config = json.loads((run / "config.json").read_text())
    config["metrics_columns"].remove("batch_diversity")
    (run / "config.json").write_text(json.dumps(config))
    loop_file = run / "checkpoint-000000200" / "loop.json"
    loop = json.loads(loop_file.read_text())
    for row in loop["rows"]:
        del row["batch_diversity"]
    loop_file.write_text(json.dumps(loop))
    with open(run / "metrics.csv") as fh:
        old_rows = list(csv.DictReader(fh))
    with open(run / "metrics.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, config["metrics_columns"], extrasaction="ignore")
        w.writeheader()
        w.writerows(old_rows)
    assert resume(run) == run
    with open(run / "metrics.csv") as fh:
        assert next(csv.reader(fh)) == config["metrics_columns"]
    columns = [c for c in RESULT_COLUMNS if c != "batch_diversity"]
    assert results(run, columns) == results(runs["gwr"], columns)


def test_truncation_ends_the_episode_but_is_not_done(crash_at, tmp_path, monkeypatch):
    """Pendulum-v1 never terminates; its 200-step time limit must reach the memory as done=0.
    A crash in the third episode also checks the replay of an episode that began with an
    unseeded reset (the environment's generator state is restored, then the actions replayed)."""
    kw = dict(
        env="Pendulum-v1",
        max_timesteps=450,
        start_timesteps=430,
        eval_freq=450,
        eval_episodes=1,
        checkpoint_every=425,
    )
    whole = train(small(tmp_path, "fifo", run_name="whole", **kw))
    mem = FIFOReplay.load(whole / "memory.npz")
    assert len(mem) == 450 and not mem.dones[:450].any()
    assert json.loads((whole / "summary.json").read_text())["episodes"] == 2
    # episode starts: state[i] != next_state[i-1] exactly at the two truncations
    breaks = np.flatnonzero((mem.states[1:450] != mem.next_states[:449]).any(axis=1)) + 1
    assert breaks.tolist() == [200, 400]

    crash_at(425)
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
    from mapreplay.training.runlock import RunLockedError, run_lock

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
    from mapreplay.training.runlock import RunLockedError, run_lock

    with run_lock(tmp_path):
        with pytest.raises(RunLockedError), run_lock(tmp_path):
            pass
    with run_lock(tmp_path):  # released by the first
        assert (tmp_path / ".lock").read_text().startswith(f"pid {os.getpid()} on ")


def test_a_fresh_start_never_overwrites_a_run_that_appeared_meanwhile(runs):
    from mapreplay.training.runlock import RunLockedError

    run = runs["fifo"]
    before = (run / "metrics.csv").read_text()
    with pytest.raises(RunLockedError, match="already holds a run"):
        _Run(small(run.parent, "fifo"), run, resume=False).run()
    assert (run / "metrics.csv").read_text() == before


def test_sigterm_asks_for_a_checkpoint_and_never_escalates():
    from mapreplay.training.plumbing import StopFlag as _StopFlag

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

    from mapreplay.training.loop import TrainingInterrupted

    exc = pickle.loads(pickle.dumps(TrainingInterrupted(tmp_path, 1200)))
    assert (type(exc), exc.run_dir, exc.timestep) == (TrainingInterrupted, tmp_path, 1200)
    assert str(exc) == f"interrupted at step 1200; checkpoint saved in {tmp_path}"


# ------------------------------------------------------------------------------------------------
# nothing a user feeds it may break a map or lose a run: checkpoints, state.json, resume

CKPT = "checkpoint-000000200"
NOTHING = (
    "the run cannot continue from it (nothing was changed): restore it, or start the run "
    "again in another folder"
)


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """A FIFO run (SMALL, checkpoint every 100 steps) killed right after its checkpoint at 200."""
    from run_fixtures import interrupted_run

    return interrupted_run(tmp_path_factory.mktemp("interrupted") / "run")


def copy_run(run, dest):
    import shutil

    shutil.copytree(run, dest)
    return dest


def snapshot(run):
    """Every file of a run folder (but its lock) and its bytes."""
    return {
        str(p.relative_to(run)): p.read_bytes()
        for p in sorted(run.rglob("*"))
        if p.is_file() and p.name != ".lock"
    }


def hint(run, ckpt=CKPT):
    return (
        f"to continue from its newest complete checkpoint, {ckpt}, write "
        f'{{"status": "interrupted", "checkpoint": "{ckpt}"}} into {str(run / "state.json")!r}'
    )


def test_a_sigterm_at_a_checkpoint_step_never_deletes_that_checkpoint(runs, tmp_path, monkeypatch):
    """Item 6: SIGTERM arriving right after the checkpoint of step 200. The second checkpoint of
    the same step must not delete the first: here a kill is simulated the moment anything
    deletes the checkpoint state.json names."""
    import shutil

    import mapreplay.training.loop as train_mod

    original, rmtree = _Run._checkpoint, shutil.rmtree

    def checkpoint_then_sigterm(self, status="running"):
        original(self, status)
        if self.t == 200 and status == "running":
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)  # the handler runs: the loop's stop flag is set

    def rmtree_then_killed(path, *a, **kw):
        named = json.loads((run / "state.json").read_text())["checkpoint"]
        rmtree(path, *a, **kw)
        if named and os.path.basename(path) == named:
            raise RuntimeError("killed after deleting the checkpoint state.json names")

    run = tmp_path / "term"
    monkeypatch.setattr(_Run, "_checkpoint", checkpoint_then_sigterm)
    monkeypatch.setattr(train_mod.shutil, "rmtree", rmtree_then_killed)
    with pytest.raises(train_mod.TrainingInterrupted):
        train(small(tmp_path, "fifo", checkpoint_every=100), run)
    monkeypatch.undo()
    assert json.loads((run / "state.json").read_text()) == {
        "status": "interrupted",
        "checkpoint": CKPT,
        "timestep": 200,
    }
    assert sorted(p.name for p in run.iterdir() if "checkpoint" in p.name) == [CKPT]
    assert resume(run) == run
    assert results(run) == results(runs["fifo"])


def test_resume_recovers_a_complete_temporary_checkpoint(runs, interrupted, tmp_path):
    """Item 6: what the old code left after a kill between deleting and renaming: state.json
    names checkpoint-000000200, and its complete copy sits in .checkpoint-000000200.tmp."""
    run = copy_run(interrupted, tmp_path / "run")
    (run / CKPT).rename(run / f".{CKPT}.tmp")
    lines = []
    assert resume(run, log=lines.append) == run
    assert lines == [f"resuming {run} from {CKPT} (step 200)"]
    assert results(run) == results(runs["fifo"])
    assert not list(run.glob("*checkpoint-*"))  # renamed into place, then removed at the end


def test_an_incomplete_temporary_checkpoint_is_refused_and_left_alone(interrupted, tmp_path):
    run = copy_run(interrupted, tmp_path / "run")
    (run / CKPT).rename(run / f".{CKPT}.tmp")
    (run / f".{CKPT}.tmp" / "loop.json").unlink()
    before = snapshot(run)
    with pytest.raises(ValueError) as exc:
        resume(run)
    assert str(exc.value) == (
        f"{str(run / CKPT)!r}, which state.json names, is missing, and its temporary copy "
        f".{CKPT}.tmp lacks loop.json; {NOTHING}"
    )
    assert snapshot(run) == before


def test_a_lost_state_json_is_refused_with_the_way_back(runs, interrupted, tmp_path):
    """Item 7: without state.json the run used to start again from step 0 over its results."""
    run = copy_run(interrupted, tmp_path / "run")
    (run / "state.json").unlink()
    before = snapshot(run)
    with pytest.raises(ValueError) as exc:
        resume(run)
    path = str(run / "state.json")
    assert str(exc.value) == (
        f"{path!r} is missing, so where the run stands is unknown; nothing was changed; {hint(run)}"
    )
    assert snapshot(run) == before
    # doing what the message says continues the run, to the uninterrupted run's results
    (run / "state.json").write_text(json.dumps({"status": "interrupted", "checkpoint": CKPT}))
    assert resume(run) == run and results(run) == results(runs["fifo"])


def test_a_lost_state_json_points_at_a_temporary_copy_when_it_is_all_there_is(interrupted, tmp_path):
    run = copy_run(interrupted, tmp_path / "run")
    (run / "state.json").unlink()
    (run / CKPT).rename(run / f".{CKPT}.tmp")
    with pytest.raises(ValueError) as exc:
        resume(run)
    path = str(run / "state.json")
    assert str(exc.value) == (
        f"{path!r} is missing, so where the run stands is unknown; nothing was changed; its newest "
        f"complete checkpoint is the temporary copy .{CKPT}.tmp: to continue from it, write "
        f'{{"status": "interrupted", "checkpoint": "{CKPT}"}} into {path!r}'
    )
    (run / "state.json").write_text(json.dumps({"status": "interrupted", "checkpoint": CKPT}))
    assert resume(run) == run and json.loads((run / "state.json").read_text())["status"] == "finished"


@pytest.mark.parametrize(
    "text, problem",
    [
        ("[]", "expected a JSON object, got list []"),
        ('"finished"', "expected a JSON object, got str 'finished'"),
        (
            '{"status": "running", "checkpoint": 5}',
            "checkpoint must be null or a folder name checkpoint-NNNNNNNNN; got 5",
        ),  # item 8
        (
            '{"status": "running", "checkpoint": "../elsewhere"}',
            "checkpoint must be null or a folder name checkpoint-NNNNNNNNN; got '../elsewhere'",
        ),
        ('{"checkpoint": null}', "status must be one of running, interrupted, finished, failed; got None"),
        ('{"status": "runn', "Unterminated string starting at: line 1 column 12 (char 11)"),
    ],
)
def test_a_damaged_state_json_is_refused_and_left_alone(interrupted, tmp_path, text, problem):
    """Items 7 and 8: valid JSON that is not an object used to restart the run from step 0;
    ``"checkpoint": 5`` was a TypeError."""
    run = copy_run(interrupted, tmp_path / "run")
    (run / "state.json").write_text(text)
    before = snapshot(run)
    with pytest.raises(ValueError) as exc:
        resume(run)
    assert str(exc.value) == (
        f"{str(run / 'state.json')!r} is damaged ({problem}); nothing was changed; {hint(run)}"
    )
    assert snapshot(run) == before


def test_a_lost_state_json_of_a_finished_run_says_so(runs, tmp_path):
    run = copy_run(runs["fifo"], tmp_path / "run")
    (run / "state.json").unlink()
    before = snapshot(run)
    with pytest.raises(ValueError) as exc:
        resume(run)
    path = str(run / "state.json")
    assert str(exc.value) == (
        f"{path!r} is missing, so where the run stands is unknown; nothing was changed; summary.json "
        f'is there, so the run probably finished: if it did, write {{"status": "finished", '
        f'"checkpoint": null}} into {path!r}'
    )
    assert snapshot(run) == before


def test_a_lost_state_json_with_nothing_logged_starts_again(tmp_path):
    """A run that died between writing config.json and state.json has nothing to lose."""
    cfg = small(tmp_path, "fifo", max_timesteps=160, start_timesteps=160)
    run = train(cfg, tmp_path / "run")
    want = results(run)
    for name in ("state.json", "summary.json", "agent.pt", "memory.npz"):
        (run / name).unlink()
    (run / "metrics.csv").write_text(",".join(CSV_COLUMNS) + "\r\n")
    assert resume(run) == run and results(run) == want


def _drop_memory(run):
    (run / CKPT / "memory.npz").unlink()


def _garbage_agent(run):
    (run / CKPT / "agent.pt").write_bytes(b"not a torch file\n")


def _other_agent(run):  # a DDPG of 5-d states, as a checkpoint of another task would hold
    import torch

    from mapreplay.agents import DDPG

    agent = DDPG(5, 1, -3.0, 3.0)
    torch.save({"agent": agent.state_dict(), "torch_rng": torch.get_rng_state()}, run / CKPT / "agent.pt")


def _edit_loop(change):
    def edit(run):
        path = run / CKPT / "loop.json"
        loop = json.loads(path.read_text())
        change(loop)
        path.write_text(json.dumps(loop))

    return edit


@pytest.mark.parametrize(
    "damage, file, why",
    [
        (_drop_memory, "", None),
        (_garbage_agent, "agent.pt", "UnpicklingError: Weights only load failed."),
        (
            _other_agent,
            "agent.pt",
            "RuntimeError: Error(s) in loading state_dict for Actor: size mismatch "
            "for l1.weight: copying a param with shape torch.Size([400, 5])",
        ),
        (_edit_loop(lambda loop: loop.pop("noise_rng")), "loop.json", "no 'noise_rng'"),
        (
            _edit_loop(lambda loop: loop.update(episode_num="3")),
            "loop.json",
            "'episode_num' must be an integer; got '3'",
        ),
        (
            _edit_loop(lambda loop: loop["rows"][1].pop("memory_size")),
            "loop.json",
            "'rows'[1]['memory_size'] must be a number; got None",
        ),
        (
            _edit_loop(lambda loop: loop.update(timestep=100)),
            "loop.json",
            "timestep 100 in a checkpoint of step 200",
        ),
    ],
)
def test_a_damaged_checkpoint_is_refused_and_left_alone(interrupted, tmp_path, damage, file, why):
    """Item 8: each of these was a traceback (KeyError, UnpicklingError, FileNotFoundError,
    RuntimeError) and the loop.json ones left metrics.csv.tmp behind."""
    run = copy_run(interrupted, tmp_path / "run")
    damage(run)
    before = snapshot(run)
    with pytest.raises(ValueError) as exc:
        resume(run)
    msg = str(exc.value)
    if why is None:
        assert msg == f"{str(run / CKPT)!r} is incomplete (no memory.npz); {NOTHING}"
    else:
        head = f"{str(run / CKPT / file)!r} is damaged or not from this run ("
        assert msg.startswith(head + why) and msg.endswith(f"); {NOTHING}"), msg
        assert "\n" not in msg and len(msg) < len(head) + 170 + len(NOTHING)
    assert snapshot(run) == before  # no metrics.csv.tmp, nothing rewritten


def test_resuming_past_max_timesteps_is_refused(interrupted, tmp_path):
    """Item 8: a checkpoint at step 200 and max_timesteps edited down to 150 used to 'finish' at
    step 200, past the configured end."""
    run = copy_run(interrupted, tmp_path / "run")
    data = json.loads((run / "config.json").read_text())
    data["config"]["max_timesteps"] = 150
    (run / "config.json").write_text(json.dumps(data))
    before = snapshot(run)
    with pytest.raises(ValueError) as exc:
        resume(run)
    assert str(exc.value) == (
        f"{str(run / CKPT)!r} is at step 200, past max_timesteps = 150 in "
        f"{str(run / 'config.json')!r}; the run cannot end there (nothing was changed): set "
        "max_timesteps to 200 or more"
    )
    assert snapshot(run) == before


def test_run_files_get_the_mode_the_umask_gives(tmp_path):
    """Item 12: mkstemp makes its files 0600; config.json, state.json, summary.json and
    memory.npz were renamed into place from one."""
    old = os.umask(0o027)
    try:
        run = train(small(tmp_path, "fifo", max_timesteps=160, start_timesteps=160), tmp_path / "r")
    finally:
        os.umask(old)
    modes = {p.name: p.stat().st_mode & 0o777 for p in run.iterdir() if p.is_file()}
    assert modes == {
        name: 0o640
        for name in ("config.json", "metrics.csv", "state.json", "summary.json", "agent.pt", "memory.npz")
    } | {".lock": 0o640}  # os.open(..., 0o644) less the umask


def test_a_write_error_names_the_file_not_its_temporary(tmp_path, monkeypatch):
    """Item 12: the error of a failed atomic write names the file asked for."""
    import tempfile

    from mapreplay.training.rundir import write_json as _write_json

    def denied(prefix="", suffix="", dir=None):
        raise PermissionError(13, "Permission denied", os.path.join(dir, f"{prefix}abc123{suffix}"))

    monkeypatch.setattr(tempfile, "mkstemp", denied)
    with pytest.raises(PermissionError) as exc:
        _write_json(tmp_path / "state.json", {})
    assert exc.value.filename == str(tmp_path / "state.json")
    assert str(exc.value) == f"[Errno 13] Permission denied: '{tmp_path / 'state.json'}'"
    assert list(tmp_path.iterdir()) == []
