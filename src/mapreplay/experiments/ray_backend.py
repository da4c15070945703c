"""The sweep's Ray Tune backend: a Ray of the sweep's own (or an existing cluster), one CPU and one
torch thread per trial."""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from mapreplay.experiments.grid import Sweep, SweepError
from mapreplay.experiments.local_backend import Outcome
from mapreplay.experiments.results import is_complete

# Ray's socket paths: {temp}/session_YYYY-MM-DD_HH-MM-SS_ffffff_PID/sockets/plasma_store must
# stay under 107 characters (AF_UNIX)
MAX_RAY_TEMP_LEN = 40


def _ray_trial(params: dict[str, Any], payloads: dict[str, dict[str, Any]]) -> None:
    """The Ray Tune function trainable: one trial (``params["trial"]``, its id), reported once at
    its end."""
    from ray import tune

    from mapreplay.experiments.trial import execute_trial

    tune.report(execute_trial(payloads[params["trial"]]))


def ray_temp_dir(results: Path, pid: int | None = None) -> Path:
    """A short temp dir of this sweep's own Ray: one per results folder and driver process, in
    the temporary folder (``TMPDIR``) when its path is short enough for Ray's sockets, else in
    ``/tmp``. Ray makes it itself: nothing an earlier run left is needed."""
    tag = hashlib.sha1(f"{results}:{pid or os.getpid()}".encode()).hexdigest()[:8]
    name = f"mr-{tag}"
    base = Path(tempfile.gettempdir())
    if len(str(base / name)) > MAX_RAY_TEMP_LEN:
        base = Path("/tmp") if Path("/tmp").is_dir() else Path(os.path.realpath(os.sep))
    return base / name


def _require_ray() -> Any:
    try:
        import ray
        from ray import tune  # noqa: F401
    except ImportError as exc:
        raise SweepError(
            "this needs Ray Tune: pip install 'mapreplay[sweep]' (or run with --local to go without Ray)"
        ) from exc
    return ray


class RayBackend:
    def __init__(
        self,
        address: str | None,
        num_cpus: int | None,
        temp_dir: Path,
        max_failures: int,
        verbose: int,
    ):
        self.address, self.num_cpus, self.temp_dir = address, num_cpus, temp_dir
        self.max_failures, self.verbose = max_failures, verbose
        self.started_here = False

    def __enter__(self) -> RayBackend:
        ray = _require_ray()
        if ray.is_initialized():  # a caller's Ray (the tests start one per module)
            return self
        if self.address:
            ray.init(address=self.address, log_to_driver=self.verbose > 0)
        else:
            if len(str(self.temp_dir)) > MAX_RAY_TEMP_LEN:
                raise SweepError(
                    f"Ray temp dir {self.temp_dir} is longer than {MAX_RAY_TEMP_LEN} characters; "
                    "Ray's socket paths would pass the 107-character limit"
                )
            ray.init(
                address="local",  # never join another Ray on this machine
                num_cpus=self.num_cpus or os.cpu_count(),
                _temp_dir=str(self.temp_dir),
                include_dashboard=False,
                log_to_driver=self.verbose > 0,
            )
        self.started_here = True
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.started_here:
            import ray

            ray.shutdown()
            if not self.address and exc[0] is None:
                shutil.rmtree(self.temp_dir, ignore_errors=True)  # kept for a post-mortem

    def run(self, sweep: Sweep, payloads: list[dict[str, Any]], phase: int) -> Outcome:
        from ray import tune

        stamp = time.strftime("%Y%m%d-%H%M%S")
        by_id = {p["id"]: p for p in payloads}
        tuner = tune.Tuner(
            tune.with_resources(tune.with_parameters(_ray_trial, payloads=by_id), {"cpu": 1}),
            # the grid is the trial ids (what Tune's tables show); the payloads travel beside
            param_space={"trial": tune.grid_search(list(by_id))},
            tune_config=tune.TuneConfig(
                num_samples=1,
                trial_name_creator=lambda tr: _trial_name(tr.config["trial"]),
                trial_dirname_creator=lambda tr: f"{_trial_name(tr.config['trial'])}_{tr.trial_id}",
            ),
            run_config=tune.RunConfig(
                name=f"{sweep.name}-phase{phase}-{stamp}",
                storage_path=str(sweep.results / "_tune"),
                failure_config=tune.FailureConfig(max_failures=self.max_failures),
                verbose=self.verbose,
            ),
        )
        grid = tuner.fit()
        out = Outcome()
        for i in range(len(grid)):
            res = grid[i]
            tid = res.config["trial"] if res.config else "?"
            if res.error is not None:
                out.failed[tid] = f"{type(res.error).__name__}: {res.error}".splitlines()[0]
        for tid, p in by_id.items():
            if is_complete(Path(p["run_dir"])):
                out.ran.append(tid)
            elif tid not in out.failed:
                # Tune stops its trials on Ctrl-C and returns; their folders are simply unfinished
                out.interrupted = True
        return out


def _trial_name(trial_id: str) -> str:
    return trial_id.replace("/", "__")
