"""Hand-made run folders (``config.json`` + ``metrics.csv``, as :func:`mapreplay.training.loop.train`
writes them) for the tests of ``plot`` and ``sweep``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mapreplay.training import rundir

# The TrainConfig defaults (Table 1) that matter for grouping runs.
CONFIG_DEFAULTS: dict[str, Any] = {
    "env": "InvertedPendulum-v5",
    "memory": "gwr",
    "seed": 0,
    "max_timesteps": 100,
    "start_timesteps": 10,
    "eval_freq": 50,
    "eval_episodes": 6,
    "batch_size": 64,
    "activation_threshold": 0.95,
    "habituation_threshold": 0.8,
    "capacity": 1_000_000,
    "sampling": "uniform-node",
    "agent": "ddpg",
    "runs_dir": "runs",
    "run_name": None,
    "checkpoint_every": 0,
    "torch_threads": 1,
    "progress": False,
    "versions": {"mapreplay": "0.1.0"},
}

METRIC_COLUMNS = ["timestep", "eval_return_mean", "eval_return_std", "memory_size",
                  "memory_bytes", "wall_s", "steps_per_s"]  # fmt: skip


def make_run(
    run_dir: Path,
    *,
    returns: Sequence[float],
    sizes: Sequence[float],
    wall_s: Sequence[float],
    bytes_per_item: int = 40,
    timesteps: Sequence[int] | None = None,
    meta: dict[str, Any] | None = None,
    finished: bool | None = None,
    flat: bool = False,
    columns: dict[str, Sequence[float]] | None = None,
    **config: Any,
) -> Path:
    """A run folder at ``run_dir`` as ``train`` writes it (``flat``: a ``config.json`` without the
    ``"config"`` level and no ``state.json``), whose ``metrics.csv`` has one row per entry of
    ``returns`` (``sizes``: the memory size column; ``columns``: more columns, after those)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    cfg = {**CONFIG_DEFAULTS, **config}
    versions = cfg.pop("versions")
    data = {**cfg, "versions": versions} if flat else {"config": cfg, "versions": versions}
    rundir.write_json(run_dir / rundir.CONFIG_FILE, data)
    if timesteps is None:
        step = cfg["max_timesteps"] // max(1, len(returns) - 1)
        timesteps = [i * step for i in range(len(returns))]
    extra = columns or {}
    rows = [
        dict(zip(METRIC_COLUMNS, [t, r, 1.0, m, m * bytes_per_item, s, t / s if s else 0.0]))
        | {name: values[i] for name, values in extra.items()}
        for i, (t, r, m, s) in enumerate(zip(timesteps, returns, sizes, wall_s, strict=True))
    ]
    rundir.write_metrics(run_dir, METRIC_COLUMNS + list(extra), rows)
    if finished is None:  # as train writes it: finished once the last step is logged
        finished = timesteps[-1] >= cfg["max_timesteps"]
    if not flat:
        status = "finished" if finished else "interrupted"
        rundir.write_json(run_dir / rundir.STATE_FILE, {"status": status})
    if meta is not None:
        rundir.write_json(run_dir / rundir.SWEEP_META_FILE, meta)
    return run_dir


def at_run(run_dir: Path, a_t: float, **kw: Any) -> Path:
    return make_run(run_dir, activation_threshold=a_t, habituation_threshold=1.0, **kw)


def ht_run(run_dir: Path, h_t: float, **kw: Any) -> Path:
    return make_run(run_dir, activation_threshold=1.0, habituation_threshold=h_t, **kw)


def fifo_run(run_dir: Path, capacity: int = 1_000_000, **kw: Any) -> Path:
    return make_run(run_dir, memory="fifo", capacity=capacity, **kw)


def fake_train(config: dict[str, Any], run_dir: str) -> None:
    """A runner for ``mapreplay.experiments.sweep`` that trains nothing: it writes a finished run folder whose
    final memory size is ``100 + 10 * seed`` (a FIFO: ``min(capacity, 100)``) and counts its calls
    in ``calls.txt`` beside the sweep's results."""
    path = Path(run_dir)
    seed = int(config["seed"])
    size = min(int(config["capacity"]), 100) if config["memory"] == "fifo" else 100 + 10 * seed
    cfg = {k: v for k, v in config.items() if k != "versions"}
    make_run(path, returns=[0, seed], sizes=[0, size], wall_s=[0, 1],
             timesteps=[0, cfg["max_timesteps"]], **cfg)  # fmt: skip
    with open(path.parents[1] / "calls.txt", "a") as f:
        f.write(f"{path.parent.name}/{path.name}\n")


class _Crash(Exception):
    pass


def interrupted_run(run_dir: Path, at: int = 200, **config: Any) -> Path:
    """A real, tiny FIFO run (InvertedPendulum-v5, 300 steps, evaluations at 0/120/240/300, a
    checkpoint every 100 steps) that crashed right after its checkpoint at step ``at``: its
    ``state.json`` names ``checkpoint-000000200``, as a killed run's would."""
    from mapreplay.training.config import TrainConfig
    from mapreplay.training.loop import _Run, train

    cfg = TrainConfig(**{**TINY_RUN, "memory": "fifo", "checkpoint_every": 100, **config})
    original = _Run._checkpoint

    def checkpoint_then_crash(self: Any, status: str = "running") -> None:
        original(self, status)
        if self.t == at:
            raise _Crash

    _Run._checkpoint = checkpoint_then_crash  # type: ignore[method-assign]
    try:
        train(cfg, run_dir)
    except _Crash:
        pass
    finally:
        _Run._checkpoint = original  # type: ignore[method-assign]
    return run_dir


# the settings of tests/test_train.py's small runs (a few seconds each)
TINY_RUN: dict[str, Any] = dict(
    max_timesteps=300, start_timesteps=150, eval_freq=120, eval_episodes=2, progress=False
)
