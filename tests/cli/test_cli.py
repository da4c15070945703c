"""`mapreplay` through the real command line: train per memory, Ctrl-C and --resume, bad
arguments (one line, exit 2), demo, dispatch."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mapreplay.cli import main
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
RESULT_COLUMNS = [c for c in CSV_COLUMNS if c not in WALL_CLOCK_COLUMNS]


def mapreplay(*args, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "mapreplay.cli", *args], capture_output=True, text=True, timeout=300, **kw
    )


def results(run_dir):
    # "nan" for NaN (batch_diversity before the memory holds a transition), which equals itself
    return [["nan" if row[c] != row[c] else row[c] for c in RESULT_COLUMNS] for row in read_metrics(run_dir)]


@pytest.mark.parametrize("memory", ["gwr", "fifo"])
def test_train_through_the_command_line(tmp_path, memory):
    out = mapreplay(
        "train",
        "--env",
        "InvertedPendulum-v5",
        "--memory",
        memory,
        "--activation-threshold",
        "0.96",
        "--seed",
        "0",
        "--runs-dir",
        str(tmp_path),
        *FLAGS,
    )
    assert out.returncode == 0, out.stderr
    (run,) = tmp_path.iterdir()
    assert run.name.startswith(f"InvertedPendulum-v5__{memory}__0__")
    assert {"config.json", "metrics.csv", "agent.pt", "memory.npz", "summary.json"} <= {
        p.name for p in run.iterdir()
    }
    with open(run / "metrics.csv") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == list(CSV_COLUMNS)
    assert [r[0] for r in rows[1:]] == ["0", "100", "200", "300"]
    cfg = json.loads((run / "config.json").read_text())["config"]
    assert (cfg["memory"], cfg["activation_threshold"], cfg["max_timesteps"]) == (memory, 0.96, 300)
    assert "final return:" in out.stdout and str(run) in out.stdout


def test_ctrl_c_saves_a_checkpoint_and_resume_finishes_the_same_run(tmp_path):
    flags = [
        "--memory",
        "fifo",
        "--max-timesteps",
        "450",
        "--start-timesteps",
        "150",
        "--eval-freq",
        "100",
        "--eval-episodes",
        "1",
        "--no-progress",
        "--runs-dir",
    ]
    whole = mapreplay("train", *flags, str(tmp_path / "a"), "--run-name", "whole")
    assert whole.returncode == 0, whole.stderr

    proc = subprocess.Popen(
        [sys.executable, "-m", "mapreplay.cli", "train", *flags, str(tmp_path / "b"), "--run-name", "cut"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    metrics = tmp_path / "b" / "cut" / "metrics.csv"
    deadline = time.time() + 120
    while time.time() < deadline:  # wait until training is under way (rows at 0, 100, 200)
        if metrics.exists() and len(metrics.read_text().splitlines()) >= 4:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "mapreplay train --resume" in err and "Traceback" not in err
    run = tmp_path / "b" / "cut"
    state = json.loads((run / "state.json").read_text())
    assert state["status"] == "interrupted" and 200 <= state["timestep"] < 450

    again = mapreplay("train", "--resume", str(run))
    assert again.returncode == 0, again.stderr
    assert results(run) == results(tmp_path / "a" / "whole")


@pytest.mark.parametrize(
    "args, message",
    [
        (["train", "--env", "NoSuchEnv-v0"], "unknown environment 'NoSuchEnv-v0'"),
        (["train", "--env", "CartPole-v1"], "CartPole-v1: the action space must be a 1-d Box"),
        (["train", "--activation-threshold", "1.5"], "activation_threshold must be in (0, 1]; got 1.5"),
        (["train", "--habituation-threshold", "-0.1"], "habituation_threshold must be in (0, 1]"),
        (["train", "--memory", "lru"], "invalid choice 'lru' for argument '--memory'"),
        (["train", "--seed", "abc"], "Error parsing --seed"),
        (["train", "--max-timesteps", "0"], "max_timesteps must be a positive integer; got 0"),
        (["train", "--no-such-flag"], "Unrecognized options: --no-such-flag"),
        (["train", "--resume", "."], "'.' is not a mapreplay run folder (no config.json)"),
        (["train", "--resume", "/no/such/run"], "is not a run folder (no such directory)"),
        (["train", "--resume"], "--resume needs a run folder"),
        (["train", "--resume", ".", "--seed", "3"], "'--seed' cannot be given with it"),
        (["compare", "--memory", "gwr"], "compare runs both memories; leave out --memory"),
        (["bench", "nothing"], "bench needs one of: memory, overhead"),
        (["demo", "--steps", "x"], "argument --steps: invalid int value: 'x'"),
        (["fly"], "unknown command 'fly'"),
    ],
)
def test_bad_arguments_give_one_line_and_exit_2(capsys, args, message):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mapreplay: error: "), err
    assert message in err


def test_bad_arguments_through_the_real_entry_point():
    out = mapreplay("train", "--env", "CartPole-v1")
    assert out.returncode == 2
    assert out.stderr.splitlines() == [
        "mapreplay: error: CartPole-v1: the action space must be a 1-d Box (continuous vector); "
        "got Discrete(2)"
    ]


def test_train_help_lists_every_flag(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for flag in (
        "--env",
        "--memory",
        "--activation-threshold",
        "--habituation-threshold",
        "--seed",
        "--checkpoint-every",
        "--run-name",
        "--torch-threads",
        "--eps-n",
    ):
        assert flag in text


def test_demo_fills_both_memories(capsys):
    assert main(["demo", "--steps", "400"]) == 0
    out = capsys.readouterr().out
    assert "InvertedPendulum-v5: 400 random-policy steps" in out
    assert "nodes" in out and "400 rows" in out


def test_usage_and_plot_dispatch(capsys):
    assert main([]) == 2
    assert main(["--help"]) == 0
    assert "train" in capsys.readouterr().out
    assert main(["plot", "--help"]) == 0  # plot's own argparse help, exit code passed on
    assert "mapreplay plot" in capsys.readouterr().out


def test_the_entry_point_is_installed():
    exe = Path(sys.executable).parent / "mapreplay"
    assert exe.exists()
    out = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60, env=os.environ)
    assert out.returncode == 0 and "compare" in out.stdout


@pytest.mark.parametrize("agent", ["sb3-td3", "sb3-sac", "sb3-ddpg"])
def test_train_sb3_agents_through_the_command_line(tmp_path, agent):
    # SB3's learners in the same loop, memory and run folder; resumable and seeded
    base = [
        "train",
        "--env",
        "InvertedPendulum-v5",
        "--agent",
        agent,
        "--memory",
        "gwr",
        "--runs-dir",
        str(tmp_path),
        *FLAGS,
    ]
    first = mapreplay(*base, "--run-name", "a")
    assert first.returncode == 0, first.stderr
    again = mapreplay(*base, "--run-name", "b")
    assert again.returncode == 0, again.stderr
    assert results(tmp_path / "a") == results(tmp_path / "b")  # same seed, same metrics
    assert [r["timestep"] for r in read_metrics(tmp_path / "a")] == [0, 100, 200, 300]
    cfg = json.loads((tmp_path / "a" / "config.json").read_text())["config"]
    assert cfg["agent"] == agent


def test_train_with_float16_contexts(tmp_path):
    out = mapreplay(
        "train",
        "--env",
        "InvertedPendulum-v5",
        "--memory",
        "gwr",
        "--context-dtype",
        "float16",
        "--seed",
        "0",
        "--runs-dir",
        str(tmp_path),
        *FLAGS,
    )
    assert out.returncode == 0, out.stderr
    (run,) = tmp_path.iterdir()
    assert json.loads((run / "config.json").read_text())["config"]["context_dtype"] == "float16"
    from mapreplay import GWRReplay

    mem = GWRReplay.load(run / "memory.npz")
    assert mem.params["context_dtype"] == "float16" and mem._ctx.dtype.name == "float16"
    bad = mapreplay("train", "--context-dtype", "float8", "--runs-dir", str(tmp_path), *FLAGS)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1


def test_train_with_the_authors_code_variant(tmp_path):
    out = mapreplay(
        "train",
        "--env",
        "InvertedPendulum-v5",
        "--memory",
        "gwr",
        "--variant",
        "authors-code",
        "--seed",
        "0",
        "--runs-dir",
        str(tmp_path),
        *FLAGS,
    )
    assert out.returncode == 0, out.stderr
    (run,) = tmp_path.iterdir()
    cfg = json.loads((run / "config.json").read_text())["config"]
    assert (cfg["variant"], cfg["sampling"]) == ("authors-code", "edge-count")
    from mapreplay import GWRReplay

    mem = GWRReplay.load(run / "memory.npz")
    assert (mem.params["variant"], mem.params["sampling"]) == ("authors-code", "edge-count")
    bad = mapreplay(
        "train",
        "--variant",
        "authors-code",
        "--sampling",
        "uniform-node",
        "--runs-dir",
        str(tmp_path),
        *FLAGS,
    )
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1
    assert "sampling='uniform-node' contradicts variant='authors-code'" in bad.stderr


# ------------------------------------------------------------------------------------------------
# --resume on a run folder that cannot be resumed: one line naming the file, exit 2, no change

CKPT = "checkpoint-000000200"


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    from run_fixtures import interrupted_run

    return interrupted_run(tmp_path_factory.mktemp("interrupted") / "run")


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    from mapreplay.training.config import TrainConfig
    from mapreplay.training.loop import train

    root = tmp_path_factory.mktemp("finished")
    return train(
        TrainConfig(
            memory="fifo",
            max_timesteps=160,
            start_timesteps=160,
            eval_freq=80,
            eval_episodes=1,
            progress=False,
        ),
        root / "run",
    )


def _files(run):
    return {
        str(p.relative_to(run)): p.read_bytes()
        for p in sorted(run.rglob("*"))
        if p.is_file() and p.name != ".lock"
    }


@pytest.mark.parametrize(
    "damage, names",
    [
        (lambda run: (run / CKPT / "memory.npz").unlink(), f"{CKPT}' is incomplete (no memory.npz)"),
        (lambda run: (run / CKPT / "agent.pt").write_bytes(b"garbage"), f"{CKPT}/agent.pt' is damaged"),
        (
            lambda run: (run / CKPT / "loop.json").write_text('{"timestep": 200}'),
            f"{CKPT}/loop.json' is damaged",
        ),
        (
            lambda run: (run / "state.json").write_text('{"status": "running", "checkpoint": 5}'),
            "state.json' is damaged",
        ),
        (lambda run: (run / "state.json").unlink(), "state.json' is missing"),
    ],
)
def test_resume_of_a_damaged_run_is_one_line_and_exit_2(interrupted, tmp_path, capsys, damage, names):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(interrupted, run)
    damage(run)
    before = _files(run)
    assert main(["train", "--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"mapreplay: error: '{run}/"), err
    assert names in err and "Traceback" not in err
    assert _files(run) == before


def test_resume_of_a_run_being_trained_is_one_line_and_exit_2(interrupted, capsys):
    """Item 8: a second --resume on a locked run was a 22-line RunLockedError and exit 1."""
    import socket

    from mapreplay.training.runlock import run_lock

    before = _files(interrupted)
    with run_lock(interrupted):
        assert main(["train", "--resume", str(interrupted)]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"mapreplay: error: {str(interrupted)!r} is being trained by another process (pid "
        f"{os.getpid()} on {socket.gethostname()}); wait for it to finish or stop it, then "
        "run this again\n"
    )
    assert _files(interrupted) == before


def test_a_finished_run_with_a_damaged_summary_is_one_line_and_exit_2(finished, tmp_path, capsys):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(finished, run)
    (run / "summary.json").write_text('{"env": "InvertedPendulum-v5", "memo')
    assert main(["train", "--resume", str(run)]) == 2
    err = capsys.readouterr().err
    assert err == (
        f"mapreplay: error: {str(run / 'summary.json')!r} is damaged (JSONDecodeError: "
        "Unterminated string starting at: line 1 column 32 (char 31)); the run is finished, "
        "only its summary cannot be shown\n"
    )
    # an intact one: its summary
    assert main(["train", "--resume", str(finished)]) == 0
    out = capsys.readouterr()
    assert out.err == ""
    assert out.out.startswith(f"run folder:   {finished}\nfinal return: ")
