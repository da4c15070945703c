"""``mapreplay train`` (issue 25, items 1, 3, 4 and 5): one line and exit 2 where it used to be a
traceback or a run gone on wrongly: a --resume whose config.json was edited, --runs-dir and
--run-name that are files, a tensorboard too old for torch, a full disk or a read-only folder at
a checkpoint, a NaN observation, a capacity of 2**62; a refused train leaves no folder."""

from __future__ import annotations

import errno
import importlib.machinery
import json
import sys
import types

import gymnasium as gym
import numpy as np
import pytest

from mapreplay.cli import main
from mapreplay.memory import FIFOReplay
from mapreplay.training.loop import _Run
from mapreplay.training.rundir import read_metrics
from readonly import lock, unlock
from run_fixtures import TINY_RUN, interrupted_run

TINY = [
    "--max-timesteps",
    "300",
    "--start-timesteps",
    "150",
    "--eval-freq",
    "120",
    "--eval-episodes",
    "2",
    "--no-progress",
]


def one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def snapshot(run):
    return {
        str(p.relative_to(run)): p.read_bytes()
        for p in sorted(run.rglob("*"))
        if p.is_file() and p.name != ".lock"
    }


def state(run):
    return json.loads((run / "state.json").read_text())


# ---------------------------------------------------------------------------------------------
# --resume after config.json was edited: the checkpoint records the settings it was written under


@pytest.fixture(scope="module")
def crashed(tmp_path_factory):
    """A tiny FIFO run that crashed right after its checkpoint at step 200."""
    return interrupted_run(tmp_path_factory.mktemp("crashed") / "run")


def edited(crashed, tmp_path, **changes):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(crashed, run)
    data = json.loads((run / "config.json").read_text())
    data["config"].update(changes)
    (run / "config.json").write_text(json.dumps(data))
    return run


@pytest.mark.parametrize(
    "changes, diff",
    [
        ({"seed": 1}, "seed: 0 there, 1 now"),
        ({"env": "InvertedPendulum-v4"}, "env: 'InvertedPendulum-v5' there, 'InvertedPendulum-v4' now"),
        ({"seed": 3, "capacity": 500}, "seed: 0 there, 3 now, capacity: 1000000 there, 500 now"),
    ],
)
def test_a_resume_whose_config_json_was_edited_is_refused(crashed, tmp_path, capsys, changes, diff):
    run = edited(crashed, tmp_path, **changes)
    before = snapshot(run)
    assert main(["train", "--resume", str(run)]) == 2
    assert one_line(capsys) == (
        f"mapreplay: error: {str(run / 'config.json')!r} differs from the settings checkpoint-000000200 was "
        f"written under ({diff}); the run cannot continue with them (nothing was changed): restore them, or "
        "start a new run\n"
    )
    assert snapshot(run) == before


def test_a_resume_whose_config_json_changed_only_its_progress_goes_on(crashed, tmp_path, capsys):
    run = edited(crashed, tmp_path, progress=True)
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    assert state(run)["status"] == "finished" and read_metrics(run)[-1]["timestep"] == 300


# ---------------------------------------------------------------------------------------------
# where the run folder goes


def test_a_runs_dir_that_is_a_file_or_cannot_be_made_is_one_line(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert main(["train", "--runs-dir", str(tmp_path / "f"), *TINY]) == 2
    assert (
        one_line(capsys) == f"mapreplay: error: --runs-dir {str(tmp_path / 'f')!r} is a file, not a folder\n"
    )
    assert main(["train", "--runs-dir", str(tmp_path / "f" / "runs"), *TINY]) == 2
    assert one_line(capsys) == (
        f"mapreplay: error: --runs-dir {str(tmp_path / 'f' / 'runs')!r} cannot be created (Not a directory)\n"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"] and (tmp_path / "f").read_text() == "x"


def test_a_run_name_naming_a_file_is_one_line(tmp_path, capsys):
    (tmp_path / "taken").write_text("x")
    assert main(["train", "--runs-dir", str(tmp_path), "--run-name", "taken", *TINY]) == 2
    assert one_line(capsys) == (
        f"mapreplay: error: --run-name 'taken': {str(tmp_path / 'taken')!r} is a file, "
        "not a run folder; name another\n"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"]


def test_a_tensorboard_too_old_for_torch_is_refused_before_anything_is_written(tmp_path, capsys, monkeypatch):
    old = types.ModuleType("tensorboard")
    old.__version__ = "1.14.0"  # torch.utils.tensorboard needs 1.15 or later
    old.__spec__ = importlib.machinery.ModuleSpec("tensorboard", None)
    monkeypatch.setitem(sys.modules, "tensorboard", old)
    monkeypatch.delitem(sys.modules, "torch.utils.tensorboard", raising=False)
    assert main(["train", "--runs-dir", str(tmp_path / "runs"), "--tensorboard", *TINY]) == 2
    assert one_line(capsys) == (
        "mapreplay: error: tensorboard (--tensorboard) is installed but torch cannot use it (TensorBoard "
        "logging requires TensorBoard version 1.15 or above): pip install -U tensorboard, or pip install "
        "'mapreplay[tensorboard]'\n"
    )
    assert not (tmp_path / "runs").exists()


def test_a_capacity_of_2_62_is_refused_and_leaves_no_folder(tmp_path, capsys):
    for memory in ("fifo", "gwr"):  # (gwr does not use it: bounded where it is read all the same)
        assert (
            main(
                [
                    "train",
                    "--memory",
                    memory,
                    "--capacity",
                    str(2**62),
                    "--runs-dir",
                    str(tmp_path / "r"),
                    *TINY,
                ]
            )
            == 2
        )
        assert one_line(capsys) == f"mapreplay: error: capacity must be below 2**62; got {2**62}\n"
    assert not (tmp_path / "r").exists()


def test_a_train_refused_as_it_starts_leaves_no_folder(tmp_path, capsys, monkeypatch):
    """The issue's empty run folder holding only .lock, left by a trial that failed at start."""

    def refuse(*args, **kwargs):
        raise ValueError("the agent cannot be built here")

    monkeypatch.setattr("mapreplay.training.loop.make_agent", refuse)
    assert main(["train", "--runs-dir", str(tmp_path / "runs"), "--run-name", "r", *TINY]) == 2
    assert one_line(capsys) == "mapreplay: error: the agent cannot be built here\n"
    assert list((tmp_path / "runs").iterdir()) == []


# ---------------------------------------------------------------------------------------------
# a checkpoint that cannot be written: a full disk, a folder made read-only


CKPT_FLAGS = ["--memory", "fifo", "--checkpoint-every", "100", "--run-name", "r", *TINY]


def hint(run):
    return (
        f"the last checkpoint, checkpoint-000000100 (step 100), is intact: continue with mapreplay train "
        f"--resume {run} once it can be written"
    )


def resumes(run, capsys):
    """The run goes on from its checkpoint and finishes."""
    assert main(["train", "--resume", str(run)]) == 0
    capsys.readouterr()
    assert state(run)["status"] == "finished" and [r["timestep"] for r in read_metrics(run)] == [
        0,
        120,
        240,
        300,
    ]


def test_a_full_disk_at_a_checkpoint_says_so_and_the_run_resumes(tmp_path, capsys, monkeypatch):
    """torch.save's own message when the disk fills: "unexpected pos 1979456 vs 1979408"."""
    import torch

    real, calls = torch.save, []

    def save(obj, f, *args, **kwargs):
        calls.append(f)
        if len(calls) == 2:  # the checkpoint at step 200's agent.pt
            raise RuntimeError(
                "[enforce fail at inline_container.cc:664] . unexpected pos 1979456 vs 1979408"
            )
        return real(obj, f, *args, **kwargs)

    monkeypatch.setattr(torch, "save", save)
    assert main(["train", "--runs-dir", str(tmp_path), *CKPT_FLAGS]) == 2
    run = tmp_path / "r"
    assert one_line(capsys) == (
        f"mapreplay: error: {run}: the checkpoint of step 200 could not be written: the disk is full "
        f"({run / '.checkpoint-000000200.tmp' / 'agent.pt'}: RuntimeError: [enforce fail at "
        f"inline_container.cc:664] . unexpected pos 1979456 vs 1979408); {hint(run)}\n"
    )
    assert state(run) == {"status": "failed", "checkpoint": "checkpoint-000000100", "timestep": 200}
    assert sorted(p.name for p in run.iterdir() if "checkpoint" in p.name) == ["checkpoint-000000100"]
    assert sorted(p.name for p in (run / "checkpoint-000000100").iterdir()) == [
        "agent.pt",
        "episode.npz",
        "loop.json",
        "memory.npz",
    ]
    monkeypatch.undo()
    resumes(run, capsys)


def test_no_space_left_for_the_memory_file_says_so(tmp_path, capsys, monkeypatch):
    real, calls = FIFOReplay.save, []

    def save(self, path):
        calls.append(path)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real(self, path)

    monkeypatch.setattr(FIFOReplay, "save", save)
    assert main(["train", "--runs-dir", str(tmp_path), *CKPT_FLAGS]) == 2
    run, file = tmp_path / "r", tmp_path / "r" / ".checkpoint-000000200.tmp" / "memory.npz"
    assert one_line(capsys) == (
        f"mapreplay: error: {run}: the checkpoint of step 200 could not be written: the disk is full "
        f"({file}: "
        f"OSError: [Errno 28] No space left on device: '{file}'); {hint(run)}\n"
    )
    assert state(run)["status"] == "failed" and not (run / ".checkpoint-000000200.tmp").exists()


def test_a_folder_made_read_only_after_a_checkpoint_is_one_line(tmp_path, capsys, monkeypatch):
    original = _Run._checkpoint

    def checkpoint_then_lock(self, status="running"):
        original(self, status)
        if self.t == 100:
            lock(self.run_dir)

    monkeypatch.setattr(_Run, "_checkpoint", checkpoint_then_lock)
    run = tmp_path / "r"
    try:
        assert main(["train", "--runs-dir", str(tmp_path), *CKPT_FLAGS]) == 2
        before = snapshot(run)
    finally:
        unlock(run)
    err = one_line(capsys)
    tmp = run / ".checkpoint-000000200.tmp"
    assert err in (
        f"mapreplay: error: {run}: the checkpoint of step 200 could not be written: the folder is not "
        "writable "
        f"({tmp}: PermissionError: [Errno {code}] {why}: '{tmp}'); {hint(run)}\n"
        for code, why in ((1, "Operation not permitted"), (13, "Permission denied"))  # chattr +i, chmod
    )
    assert state(run) == {"status": "running", "checkpoint": "checkpoint-000000100", "timestep": 100}
    assert "checkpoint-000000100/memory.npz" in before  # state.json could not be written: as it was
    monkeypatch.undo()
    resumes(run, capsys)


# ---------------------------------------------------------------------------------------------
# a NaN observation mid-run


class NaNAt(gym.Env):
    """Random 3-d observations, and NaN ones from the environment's 230th step on."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (3,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def __init__(self):
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.np_random.normal(size=3).astype(np.float32), {}

    def step(self, action):
        self.t += 1
        obs = (
            np.full(3, np.nan, np.float32)
            if self.t >= 230
            else self.np_random.normal(size=3).astype(np.float32)
        )
        return obs, 0.0, False, False, {}


gym.register("mapreplay-tests/NaNAt-v0", entry_point=NaNAt, max_episode_steps=50)


def test_a_nan_observation_names_the_step_and_the_run_and_marks_it_failed(tmp_path, capsys):
    flags = [
        "--env",
        "mapreplay-tests/NaNAt-v0",
        "--memory",
        "fifo",
        "--checkpoint-every",
        "100",
        "--run-name",
        "r",
        "--max-timesteps",
        "300",
        "--start-timesteps",
        "150",
        "--eval-freq",
        "120",
        "--eval-episodes",
        "1",
        "--no-progress",
    ]
    assert main(["train", "--runs-dir", str(tmp_path), *flags]) == 2
    run = tmp_path / "r"
    assert one_line(capsys) == (
        f"mapreplay: error: {run}: stopped at step 230: the memory refused its transition (next_state must "
        "be finite; got NaN or infinite values in [nan, nan, nan]); state.json says failed; the last "
        "checkpoint, "
        f"checkpoint-000000200 (step 200), is intact: continue with mapreplay train --resume {run}\n"
    )
    assert state(run) == {"status": "failed", "checkpoint": "checkpoint-000000200", "timestep": 229}
    assert [r["timestep"] for r in read_metrics(run)] == [0, 120]
    assert TINY_RUN["max_timesteps"] == 300  # (the run stopped before its end)
