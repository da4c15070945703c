"""One trial of a sweep, wherever it runs (a Ray worker, a local process, or the sweep's own):
run its runner (by default :func:`run_train`) in its run folder and return its final figures."""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mapreplay.experiments.grid import Trial
from mapreplay.experiments.results import is_complete, load_run
from mapreplay.training.rundir import SWEEP_META_FILE, write_json

DEFAULT_RUNNER = "mapreplay.experiments.trial:run_train"


def run_train(config: dict[str, Any], run_dir: str) -> None:
    """The default runner: :func:`mapreplay.training.loop.train` on ``config``, in ``run_dir`` (it
    resumes a run found there)."""
    from mapreplay.training.config import TrainConfig
    from mapreplay.training.loop import train

    train(TrainConfig.from_dict(config), run_dir)


def load_runner(spec: str) -> Callable[[dict[str, Any], str], Any]:
    module, _, name = spec.partition(":")
    fn: Callable[[dict[str, Any], str], Any] = getattr(importlib.import_module(module), name)
    return fn


def execute_trial(payload: dict[str, Any]) -> dict[str, Any]:
    """Run one trial to its end and return its final figures. ``payload``: ``config``,
    ``run_dir``, ``meta`` (written as ``sweep.json``; ``None``: none, as for ``mapreplay
    compare``'s runs) and ``runner`` (``module:function``, called ``fn(config, run_dir)``)."""
    run_dir = Path(payload["run_dir"])
    if not is_complete(run_dir):
        try:
            import torch

            torch.set_num_threads(int(payload["config"].get("torch_threads", 1)))
        except ImportError:  # pragma: no cover - torch is a dependency
            pass
        run_dir.mkdir(parents=True, exist_ok=True)
        if payload["meta"] is not None:
            write_json(run_dir / SWEEP_META_FILE, payload["meta"], sort_keys=True)
        load_runner(payload["runner"])(payload["config"], str(run_dir))
        if not is_complete(run_dir):
            raise RuntimeError(f"{run_dir}: the runner returned but the run is not finished")
    elif payload["meta"] is not None and not (run_dir / SWEEP_META_FILE).exists():
        write_json(run_dir / SWEEP_META_FILE, payload["meta"], sort_keys=True)
    rows = load_run(run_dir).rows
    last = rows[-1] if rows else {}
    return {
        "timestep": last.get("timestep", math.nan),
        "final_return": last.get("eval_return_mean", math.nan),
        "memory_size": last.get("memory_size", math.nan),
        "wall_s": last.get("wall_s", math.nan),
    }


def trial_payload(t: Trial, meta: dict[str, Any] | None, runner: str = DEFAULT_RUNNER) -> dict[str, Any]:
    """What a backend hands :func:`execute_trial` for trial ``t``."""
    return {"id": t.id, "config": t.config, "run_dir": str(t.run_dir), "meta": meta, "runner": runner}
