"""``mapreplay train --tensorboard``: every metrics.csv column as TensorBoard scalars in the run
folder, read back with TensorBoard's own EventAccumulator; a resumed run appends, each step once."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mapreplay.cli import main
from mapreplay.training.config import TrainConfig
from mapreplay.training.loop import _Run, read_metrics, resume, train
from run_fixtures import TINY_RUN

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


def scalars(run: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar of the run folder's event files, by tag: (step, value) in the order read."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def assert_scalars_are_the_metrics(run: Path) -> None:
    rows = read_metrics(run)
    got = scalars(run)
    columns = [c for c in rows[0] if c != "timestep"]
    assert sorted(got) == sorted(columns)
    steps = [int(r["timestep"]) for r in rows]
    for c in columns:
        assert [s for s, _ in got[c]] == steps, c  # each step once, in order
        want = np.array([r[c] for r in rows], np.float32)  # TensorBoard keeps float32
        np.testing.assert_array_equal(np.array([v for _, v in got[c]], np.float32), want, err_msg=c)


def test_train_tensorboard_writes_every_metrics_column(tmp_path: Path) -> None:
    pytest.importorskip("tensorboard")
    assert main(["train", "--memory", "gwr", "--tensorboard", "--runs-dir", str(tmp_path), *FLAGS]) == 0
    (run,) = tmp_path.iterdir()
    assert len(list(run.glob("events.out.tfevents.*"))) == 1
    assert [int(r["timestep"]) for r in read_metrics(run)] == [0, 100, 200, 300]
    assert_scalars_are_the_metrics(run)


class _Crash(Exception):
    pass


def test_a_resumed_run_appends_and_logs_each_step_once(tmp_path: Path, monkeypatch: Any) -> None:
    """Killed after its evaluation at step 240, past its checkpoint at 200: the resumed run
    evaluates 240 again, and TensorBoard shows it once."""
    pytest.importorskip("tensorboard")
    cfg = TrainConfig(
        **{**TINY_RUN, "memory": "fifo", "eval_freq": 60, "checkpoint_every": 100, "tensorboard": True}
    )
    original = _Run._evaluate

    def evaluate_then_crash(self: Any) -> None:
        original(self)
        if self.t == 240:
            raise _Crash

    monkeypatch.setattr(_Run, "_evaluate", evaluate_then_crash)
    with pytest.raises(_Crash):
        train(cfg, tmp_path / "run")
    monkeypatch.undo()
    run = tmp_path / "run"
    assert [s for s, _ in scalars(run)["eval_return_mean"]] == [0, 60, 120, 180, 240]
    resume(run)
    assert len(list(run.glob("events.out.tfevents.*"))) == 2
    assert [int(r["timestep"]) for r in read_metrics(run)] == [0, 60, 120, 180, 240, 300]
    assert_scalars_are_the_metrics(run)
    # and the run is the one it would have been without TensorBoard
    plain = train(TrainConfig(**{**TINY_RUN, "memory": "fifo", "eval_freq": 60}), tmp_path / "plain")
    wall = {"wall_s", "steps_per_s", "env_s", "act_s", "update_s", "mem_add_s", "mem_sample_s", "eval_s"}

    def result(r: Path) -> list[list[float]]:
        return [[str(v) for k, v in row.items() if k not in wall] for row in read_metrics(r)]

    assert result(run) == result(plain)


def test_without_the_tensorboard_package_it_is_one_line(
    tmp_path: Path, monkeypatch: Any, capsys: Any
) -> None:
    monkeypatch.setitem(sys.modules, "tensorboard", None)  # as if not installed
    assert main(["train", "--tensorboard", "--runs-dir", str(tmp_path), *FLAGS]) == 2
    assert capsys.readouterr().err == (
        "mapreplay: error: tensorboard (--tensorboard) needs the "
        "tensorboard package: pip install 'mapreplay[tensorboard]'\n"
    )
    assert not any(tmp_path.iterdir())


def test_tensorboard_is_not_a_setting(tmp_path: Path) -> None:
    """Turning it on changes no result: plot groups such runs with the others, a sweep reuses a
    finished run whatever it said, and train continues a run with its own."""
    from mapreplay.experiments import sweep as sw
    from mapreplay.experiments.results import signature

    base = TrainConfig(memory="fifo").to_dict()
    assert signature(base) == signature({**base, "tensorboard": True})
    grid = {"seeds": [0], "base": {"max_timesteps": 100}, "settings": [{"name": "fifo", "memory": "fifo"}]}
    sw.run_sweep(
        sw.build_sweep(grid, tmp_path),
        sw.LocalBackend(1),
        runner="run_fixtures:fake_train",
        log=lambda _: None,
    )
    grid["base"]["tensorboard"] = True
    report = sw.run_sweep(
        sw.build_sweep(grid, tmp_path),
        sw.LocalBackend(1),
        runner="run_fixtures:fake_train",
        log=lambda _: None,
    )
    assert report.ok and report.done_before == ["fifo/InvertedPendulum-v5__fifo__0"]
    run = train(TrainConfig(**{**TINY_RUN, "memory": "fifo"}), tmp_path / "run")
    assert train(TrainConfig(**{**TINY_RUN, "memory": "fifo", "tensorboard": True}), run) == run
