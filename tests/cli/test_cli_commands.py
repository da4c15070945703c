"""Every command is a tyro subcommand: its --help lists every flag, a bad flag is one line and exit
2 (never tyro's framed error), the flag check agrees with what tyro parses, and ``compare`` runs
its two runs through the sweep's local backend."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from mapreplay.cli import COMMANDS, main
from mapreplay.cli.args import UsageError, _spec, parse
from mapreplay.cli.experiments import Sweep
from mapreplay.cli.tools import Show
from mapreplay.cli.train import Compare, Train
from mapreplay.training.loop import CSV_COLUMNS, WALL_CLOCK_COLUMNS, read_metrics

FLAGS = [
    "--max-timesteps",
    "300",
    "--start-timesteps",
    "150",
    "--eval-freq",
    "100",
    "--eval-episodes",
    "2",
    "--no-progress",
]
BOX = set("│╭╮╰╯─")


def help_text(capsys: Any, command: str) -> str:
    try:
        assert main([command, "--help"]) == 0  # sweep and plot return their status
    except SystemExit as exc:  # the others exit as tyro does
        assert exc.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_help_lists_every_flag(capsys: Any, command: str) -> None:
    text = help_text(capsys, command)
    assert text.startswith(f"usage: mapreplay {command} ")
    cls = COMMANDS[command]
    flags, positional = _spec(cls)  # the fields, as the flag check reads them
    assert {a.field for a in [*flags.values(), *positional]} | (
        {"memory", "run_name"} if cls is Compare else set()
    ) == {f.name for f in dataclasses.fields(cls)}
    for flag in flags:
        assert flag in text, flag
    if cls is Compare:  # compare names its runs and chooses their memories itself
        assert "--memory {gwr" not in text and "--run-name {None}" not in text


def test_train_help_lists_resume_and_tensorboard(capsys: Any) -> None:
    text = help_text(capsys, "train")
    assert "--resume RUN_DIR" in text and "--tensorboard" in text and "--no-progress" in text


@pytest.mark.parametrize("args, message", [
    (["train", "--seed", "--memory", "fifo"], "--seed needs a value (--seed INT)"),
    (["train", "--remove-isolated-nodes=yes"], "--remove-isolated-nodes takes no value"),
    (["train", "--switch-at", "soon"], "Error parsing --switch-at: argument --switch-at: invalid int"),
    (["compare", "--activation-threshold", "x"], "argument --activation-threshold: invalid float value"),
    (["compare", "--variant", "mine"], "invalid choice 'mine' for argument '--variant'"),
    (["demo", "--env"], "--env needs a value"),
    (["show", "m.npz", "--out", "m.png", "--dims", "1"], "--dims needs 2 values (--dims INT INT)"),
    (["show", "m.npz", "--out", "m.png", "--dims=1"], "--dims needs 2 values"),
    (["show", "m.npz"], "the following arguments are required: --out"),
    (["inspect", "--path", "x"], "Unrecognized options: --path (see"),
    (["sweep", "s.toml", "--num-cpus", "two"], "argument --num-cpus: invalid int value: 'two'"),
    (["sweep", "s.toml", "--local", "--address", "auto"], "--local runs without Ray; drop --address"),
    (["sweep", "s.toml", "--address", "auto", "--num-cpus", "2"], "--num-cpus is for a local Ray"),
    (["plot", "a", "b"], "Unrecognized options: b"),
    (["plot", "--out"], "--out needs a value"),
    (["compare", "--run-name", "x"], "compare names its two run folders itself"),
])  # fmt: skip
def test_bad_flags_of_every_command_are_one_line(capsys: Any, args: list[str], message: str) -> None:
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("mapreplay: error: ") and err.count("\n") == 1, err
    assert message in err and not BOX & set(err)


@pytest.mark.parametrize("cls, args, want", [
    (Train, ["--seed=3", "--max_timesteps", "5", "--switch-at", "None", "--no-progress",
             "--tau", "-0.5", "--sampling", "edge-count", "--resume", "runs/x"],
     dict(seed=3, max_timesteps=5, switch_at=None, progress=False, tau=-0.5, sampling="edge-count",
          resume="runs/x")),
    (Train, ["--remove-isolated-nodes", "--no-remove-isolated-nodes", "--switch-at", "7"],
     dict(remove_isolated_nodes=False, switch_at=7)),
    (Show, ["m.npz", "--out", "m.png", "--dims", "4", "5", "--size", "300", "200"],
     dict(path=Path("m.npz"), out=Path("m.png"), dims=(4, 5), size=(300, 200))),
    (Show, ["--out=m.png", "m.npz", "--dims", "None"], dict(path=Path("m.npz"), dims=None)),
    (Sweep, ["s.toml", "--only", "a", "b", "--local", "--num-cpus", "2", "--max-failures", "0"],
     dict(config=Path("s.toml"), only=("a", "b"), local=True, num_cpus=2, max_failures=0)),
])  # fmt: skip
def test_the_flag_check_agrees_with_tyro(cls: type, args: list[str], want: dict[str, Any]) -> None:
    obj, given = parse(cls, args, "mapreplay x")
    assert {k: getattr(obj, k) for k in want} == want
    assert set(want) <= set(given)


def test_a_flag_tyro_rejects_after_the_check_is_one_line_too(monkeypatch: Any) -> None:
    from mapreplay.cli import args as _args

    monkeypatch.setattr(_args, "check", lambda cls, args, prog: {})  # let everything through
    with pytest.raises(UsageError, match=r"^invalid arguments '--seed x' \(see mapreplay train --help\)$"):
        _args.parse(Train, ["--seed", "x"], "mapreplay train")


# ------------------------------------------------------------------------------------------------
# compare, through the sweep's LocalBackend

RESULT_COLUMNS = [c for c in CSV_COLUMNS if c not in WALL_CLOCK_COLUMNS]


def results(run_dir: Path) -> list[list[str]]:
    return [[str(row[c]) for c in RESULT_COLUMNS] for row in read_metrics(run_dir)]


def test_compare_runs_both_memories_as_train_would(tmp_path: Path, capsys: Any) -> None:
    assert main(["compare", "--runs-dir", str(tmp_path / "c"), *FLAGS]) == 0
    out = capsys.readouterr().out
    runs = {p.name.split("__")[1]: p for p in (tmp_path / "c").iterdir()}
    assert sorted(runs) == ["fifo", "gwr"]
    for memory, run in runs.items():
        assert run.name.startswith(f"InvertedPendulum-v5__{memory}__0__")
        assert not (run / "sweep.json").exists()  # a run folder as `train` writes it
        cfg = json.loads((run / "config.json").read_text())["config"]
        assert (cfg["memory"], cfg["run_name"], cfg["progress"]) == (memory, run.name, False)
        for step in (0, 100, 200, 300):
            assert f"{memory:4s} step {step:7d}  return" in out
        assert main(["train", "--memory", memory, "--runs-dir", str(tmp_path / memory), *FLAGS]) == 0
        (alone,) = (tmp_path / memory).iterdir()
        assert results(run) == results(alone), memory  # the same run, seeded the same
    assert "GWR-R/FIFO" in out and "both runs side by side took" in out
    assert out.index("the map's kernels ready") < out.index("gwr  step       0")  # compiled first


def test_compare_stopped_saves_both_runs_and_says_how_to_resume(tmp_path: Path) -> None:
    """SIGTERM to compare alone (not its process group): the backend passes it on to both runs,
    each saves a checkpoint, none trains on."""
    cmd = [
        sys.executable,
        "-m",
        "mapreplay.cli",
        "compare",
        "--max-timesteps",
        "50000",
        "--start-timesteps",
        "100",
        "--eval-freq",
        "10000",
        "--eval-episodes",
        "1",
        "--batch-size",
        "16",
        "--checkpoint-every",
        "200",
        "--runs-dir",
        str(tmp_path),
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )

    def checkpointed() -> list[Path]:
        found = []
        for run in tmp_path.iterdir() if tmp_path.exists() else []:
            try:
                if json.loads((run / "state.json").read_text()).get("checkpoint"):
                    found.append(run)
            except (OSError, ValueError):
                pass
        return found

    try:
        end = time.monotonic() + 180
        while len(checkpointed()) < 2:
            assert proc.poll() is None and time.monotonic() < end, proc.communicate()
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
        end = time.monotonic() + 60
        while time.monotonic() < end:
            try:
                os.killpg(proc.pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.2)
        else:
            pytest.fail("a run went on training after compare was stopped")
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert proc.returncode == 130, err
    assert err.count("mapreplay train --resume ") == 2 and "Traceback" not in err, err
    for run in checkpointed():
        state = json.loads((run / "state.json").read_text())
        assert state["status"] == "interrupted" and 0 < state["timestep"] < 50_000
