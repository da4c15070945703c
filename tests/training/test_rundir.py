"""The run folder's one owner (mapreplay.training.rundir): which settings change results, as train's
resume check, the sweep's changed-config check and the grouping of results all read it; the
atomic writer; metrics.csv; and the protocols of what the loop trains with."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from mapreplay.experiments import sweep as sw
from mapreplay.experiments.results import load_run, signature
from mapreplay.memory.map.params import GWR_KEYS, GWRParams
from mapreplay.plots.tables import disambiguate
from mapreplay.training.rundir import (
    CSV_COLUMNS,
    RunFolderError,
    append_metrics_row,
    changes_results,
    read_metrics,
    write_json,
    write_metrics,
)
from run_fixtures import make_run

# a value other than the default, for every GWR-R keyword (from GWRParams, not a hand list)
OTHER = {"activation_threshold": 0.5, "habituation_threshold": 0.5, "tau_b": 0.2, "tau_n": 0.2,
         "kappa": 1.1, "phi": 0.5, "context_depth": 2, "beta": 0.5, "max_edge_age": 20, "eps_b": 0.2,
         "eps_n": 0.01, "remove_isolated_nodes": True, "sampling": "edge-count",
         "strict_habituation": True, "context_dtype": "float16", "variant": "authors-code"}  # fmt: skip


def test_other_covers_every_gwr_keyword():
    assert set(OTHER) == set(GWR_KEYS) and all(OTHER[k] != v for k, v in GWRParams().to_dict().items())


@pytest.mark.parametrize("memory", ["fifo", "reservoir"])
def test_the_gwr_keywords_change_no_result_but_gwr_runs(memory):
    for key in GWR_KEYS:
        assert not changes_results(key, {"memory": memory}), key
        assert changes_results(key, {"memory": "gwr"}), key
    for key in ("seed", "batch_size", "capacity", "env", "switch_at"):
        assert changes_results(key, {"memory": memory}), key
    for key in ("runs_dir", "run_name", "progress", "checkpoint_every", "torch_threads", "tensorboard",
                "flush_denormals"):  # fmt: skip
        assert not changes_results(key, {"memory": "gwr"}), key


def test_a_run_recorded_before_flush_denormals_ran_without_it():
    from mapreplay.training.rundir import run_config

    assert run_config({"config": {"env": "X-v5"}})["flush_denormals"] is False
    assert run_config({"config": {"env": "X-v5", "flush_denormals": True}})["flush_denormals"] is True


def _baseline_sweep(tmp_path: Path) -> sw.Sweep:
    grid = {"base": {"max_timesteps": 100}, "settings": [{"name": "baseline", "memory": "fifo"}]}
    return sw.build_sweep(grid, tmp_path)


@pytest.mark.parametrize("key", ["strict_habituation", "variant", "context_dtype", "sampling",
                                 "activation_threshold"])  # fmt: skip
def test_fifo_baselines_differing_only_in_a_gwr_key_are_one_setting(tmp_path, key):
    sweep = _baseline_sweep(tmp_path / "sweeps")
    (trial,) = sweep.trials
    # the sweep's check: a finished run with that key changed is this trial's run
    make_run(trial.run_dir, returns=[0, 1], sizes=[0, 100], wall_s=[0, 1], timesteps=[0, 100],
             **{**trial.config, key: OTHER[key]})  # fmt: skip
    sw.check_same_config(trial)
    # plot grouping: the same signature, one label, averaged together
    other = make_run(tmp_path / "runs" / "b", returns=[0, 2], sizes=[0, 100], wall_s=[0, 1],
                     timesteps=[0, 100], **{**trial.config, "seed": 1})  # fmt: skip
    runs = [load_run(trial.run_dir), load_run(other)]
    assert signature(runs[0].config) == signature(runs[1].config)
    labels = disambiguate(runs)
    assert labels[runs[0].path] == labels[runs[1].path] == "baseline"


def test_a_fifo_baseline_differing_in_a_result_setting_is_refused_by_the_sweep(tmp_path):
    sweep = _baseline_sweep(tmp_path / "sweeps")
    (trial,) = sweep.trials
    make_run(trial.run_dir, returns=[0, 1], sizes=[0, 100], wall_s=[0, 1], timesteps=[0, 100],
             **{**trial.config, "batch_size": 32})  # fmt: skip
    with pytest.raises(sw.SweepError, match="batch_size: 32 there, 64 here"):
        sw.check_same_config(trial)


def test_train_refuses_other_result_settings_but_not_plumbing(tmp_path):
    from mapreplay.training.config import TrainConfig
    from mapreplay.training.loop import train

    cfg = TrainConfig(memory="fifo", max_timesteps=60, start_timesteps=60, eval_freq=30, eval_episodes=1,
                      progress=False)  # fmt: skip
    run = train(cfg, tmp_path / "r")
    assert train(TrainConfig(**{**cfg.to_dict(), "strict_habituation": True, "torch_threads": 2}), run) == run
    with pytest.raises(ValueError, match=r"other settings \(batch_size\)"):
        train(TrainConfig(**{**cfg.to_dict(), "batch_size": 32}), run)


# ------------------------------------------------------------------------------------------------
# the files


def test_the_atomic_writer_replaces_whole_files_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "x.json"
    write_json(path, {"a": 1})
    write_json(path, {"b": [1, 2]}, sort_keys=True)
    assert path.read_text() == '{\n  "b": [\n    1,\n    2\n  ]\n}\n'
    assert [p.name for p in tmp_path.iterdir()] == ["x.json"]
    assert path.stat().st_mode & 0o777 == 0o666 & ~_umask()


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def test_metrics_are_appended_rewritten_and_read_back(tmp_path):
    cols = list(CSV_COLUMNS)
    rows = [dict.fromkeys(cols, 0.5) | {"timestep": t} for t in (0, 10)]
    write_metrics(tmp_path, cols, rows[:1])
    append_metrics_row(tmp_path, cols, rows[1])
    assert read_metrics(tmp_path) == [{c: float(r[c]) for c in cols} for r in rows]
    with open(tmp_path / "metrics.csv", "a") as fh:
        fh.write("20,0.5")  # a row being written
    with pytest.raises(RunFolderError, match="ends in the middle of a row"):
        read_metrics(tmp_path)
    assert len(read_metrics(tmp_path, partial=True)) == 2
    write_metrics(tmp_path, cols, rows[:1])  # rewritten as the rows say
    assert [r["timestep"] for r in read_metrics(tmp_path)] == [0.0]


# ------------------------------------------------------------------------------------------------
# protocols


def test_the_memories_are_replay_memories():
    from mapreplay.memory import FIFOReplay, GWRReplay, ReplayMemory, ReservoirReplay
    from mapreplay.training.config import TrainConfig, make_memory

    for mem in (FIFOReplay(3, 1, capacity=10), ReservoirReplay(3, 1, capacity=10), GWRReplay(3, 1)):
        assert isinstance(mem, ReplayMemory), type(mem).__name__
    for memory in ("gwr", "fifo", "reservoir"):
        assert isinstance(make_memory(TrainConfig(memory=memory, capacity=10), 3, 1), ReplayMemory)


def test_the_ddpg_agent_is_an_agent():
    import numpy as np

    from mapreplay.agents import DDPG, Agent
    from mapreplay.training.config import TrainConfig
    from mapreplay.training.plumbing import make_agent

    assert isinstance(DDPG(3, 1, np.array([-1.0]), np.array([1.0])), Agent)
    assert isinstance(make_agent(TrainConfig(), 3, 1, np.array([-1.0]), np.array([1.0])), Agent)
