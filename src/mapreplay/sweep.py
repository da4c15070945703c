"""Grids of ``train`` runs on Ray Tune: ``mapreplay sweep configs/<name>.toml``.

A sweep file (TOML) names the settings of a grid and the seeds each runs with::

    name = "invertedpendulum_at"   # optional; default: the file name
    results = "paper"              # folder under --storage for the run folders; default: name
    seeds = 10                     # 0..9; or a list, [0, 3, 7]

    [base]                         # TrainConfig fields every setting shares
    env = "InvertedPendulum-v5"
    habituation_threshold = 1.0

    [[settings]]
    name = "baseline"              # [A-Za-z0-9._-]+; the folder of its runs
    memory = "fifo"

    [[settings]]
    name = "aT0.98"
    activation_threshold = 0.98    # any TrainConfig field; `env` may be a list; `seeds` too

Each trial (setting × env × seed) is an ordinary run folder,
``{storage}/{results}/{setting}/{env}__{memory}__{seed}``, written by :func:`mapreplay.train.train`
plus a ``sweep.json`` naming its sweep and setting; so ``mapreplay plot`` reads sweeps and single
runs alike, and sweeps sharing ``results`` share their runs (the baseline runs once for the a_T and
the h_T file of one environment).

Resuming: a sweep skips, before it launches anything, every trial whose folder holds a finished
run; a trial whose folder holds an unfinished one continues from its checkpoint (``train`` resumes
it). So an interrupted sweep resumes with the same command: nothing finished is lost or repeated.

Memory-matched FIFO: ``capacity = "match:<setting>"`` gives the setting (a FIFO; ``memory`` defaults
to ``"fifo"``) the final memory size of ``<setting>`` in the same sweep and environment, averaged
over that setting's seeds and rounded; ``"match:<setting>:per-seed"`` uses the size reached by the
same seed. Such settings run in a second phase, once what they match has finished.

Byte-matched FIFO or reservoir: ``capacity = "match-bytes:<setting>"`` (``memory`` "fifo", the
default, or "reservoir") gives each seed the largest capacity whose full buffer holds no more
bytes than the final ``memory_bytes`` of the same seed's run of ``<setting>``
(:meth:`mapreplay.memory.FIFOReplay.rows_for_bytes`, exact for the buffer's layout).

Ray: one CPU and one torch thread per trial. Locally ``ray.init(num_cpus=N)`` starts a Ray of its
own, with a short temp dir of its own (``/tmp/mr-ray-<hash>``: Ray's sockets live there and their
paths may not exceed 107 characters), so a sweep never joins or disturbs another Ray on the
machine. ``--address auto`` (or ``ray://…``, ``host:port``) runs on an existing cluster; then
``--storage`` must be a folder every node sees (NFS). ``--local`` runs without Ray.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import importlib
import math
import os
import re
import shutil
import sys
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mapreplay.results import (
    CONFIG_FILE,
    GWR_ONLY,
    STATE_FILE,
    SWEEP_META_FILE,
    env_slug,
    is_complete,
    last_timestep,
    load_run,
    read_json,
    run_config,
    setting_of,
    write_json_atomic,
)
from mapreplay.sweep_local import LocalBackend, Outcome

DEFAULT_RUNNER = "mapreplay.sweep:run_train"
DEFAULT_STORAGE = "sweeps"
MATCH_PREFIX = "match:"
MATCH_BYTES_PREFIX = "match-bytes:"
PER_SEED = "per-seed"
# settings the sweep decides: where each run goes, how it runs
SWEEP_OWNED = ("seed", "runs_dir", "run_name")
# settings that may differ between a finished run and the sweep that would run it again
PLUMBING = {"runs_dir", "run_name", "progress", "checkpoint_every", "torch_threads", "tensorboard"}
_NAME = re.compile(r"^[A-Za-z0-9._-]+$")
# Ray's socket paths: {temp}/session_YYYY-MM-DD_HH-MM-SS_ffffff_PID/sockets/plasma_store must
# stay under 107 characters (AF_UNIX)
MAX_RAY_TEMP_LEN = 40


# the memories a matched capacity may size: by node count (False) or by bytes (True)
MATCHED_MEMORIES = {False: ("fifo",), True: ("fifo", "reservoir")}


class SweepError(ValueError):
    """A sweep that cannot be run as written, or not here (the message says where and why)."""


# ---------------------------------------------------------------------------------------------
# the grid


@dataclass(frozen=True)
class Match:
    """A capacity to be read from the final memory sizes of ``setting`` (``bytes``: from its
    final bytes, always per seed)."""

    setting: str
    per_seed: bool = False
    bytes: bool = False


@dataclass
class Trial:
    """One run of the grid: its folder, and the TrainConfig settings it runs with."""

    setting: str
    env: str
    seed: int
    config: dict[str, Any]
    run_dir: Path
    match: Match | None = None
    matched_bytes: int | None = None  # a byte-matched trial's budget, once resolved

    @property
    def id(self) -> str:
        return f"{self.setting}/{self.run_dir.name}"

    def meta(self, sweep: str) -> dict[str, Any]:
        return {"sweep": sweep, "setting": self.setting, "env": self.env, "seed": self.seed}


@dataclass
class Sweep:
    name: str
    results: Path
    trials: list[Trial]
    source: Path | None = None
    settings: list[str] = field(default_factory=list)

    def phases(self) -> list[list[Trial]]:
        """Plain trials first, then those whose capacity matches another setting."""
        first = [t for t in self.trials if t.match is None]
        second = [t for t in self.trials if t.match is not None]
        return [p for p in (first, second) if p]


def _config_fields() -> dict[str, Any]:
    """TrainConfig's fields and their defaults."""
    from mapreplay.config import TrainConfig

    return {
        f.name: (f.default if f.default is not dataclasses.MISSING else None)
        for f in dataclasses.fields(TrainConfig)
    }


def _seeds(value: Any, where: str) -> list[int]:
    if isinstance(value, bool):
        raise SweepError(f"{where}: seeds must be a count or a list of integers; got {value!r}")
    if isinstance(value, int):
        if value < 1:
            raise SweepError(f"{where}: seeds = {value}; need at least one")
        return list(range(value))
    if isinstance(value, list) and value and all(isinstance(s, int) and s >= 0 for s in value):
        if len(set(value)) != len(value):
            raise SweepError(f"{where}: seeds {value} repeat a seed")
        return list(value)
    raise SweepError(f"{where}: seeds must be a count or a list of integers; got {value!r}")


def _parse_match(value: Any, where: str) -> Match | None:
    if isinstance(value, str) and value.startswith(MATCH_BYTES_PREFIX):
        name = value[len(MATCH_BYTES_PREFIX) :]
        if not _NAME.match(name):
            raise SweepError(
                f"{where}: capacity = {value!r}; expected 'match-bytes:<setting>' (always per seed)"
            )
        return Match(name, per_seed=True, bytes=True)
    if not (isinstance(value, str) and value.startswith(MATCH_PREFIX)):
        return None
    rest = value[len(MATCH_PREFIX) :]
    per_seed = rest.endswith(":" + PER_SEED)
    name = rest[: -len(PER_SEED) - 1] if per_seed else rest
    if not _NAME.match(name):
        raise SweepError(f"{where}: capacity = {value!r}; expected 'match:<setting>[:per-seed]'")
    return Match(name, per_seed)


def load_sweep(path: str | os.PathLike[str], storage: str | os.PathLike[str] = DEFAULT_STORAGE) -> Sweep:
    """Read a sweep file and expand its grid (results under ``storage``, made absolute)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except OSError as exc:
        raise SweepError(f"cannot read the sweep file {path}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise SweepError(f"{path}: not a text file in UTF-8, as TOML must be ({exc})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{path}: not valid TOML ({exc})") from exc
    return build_sweep(data, storage, name=path.stem, source=path)


def build_sweep(
    data: dict[str, Any],
    storage: str | os.PathLike[str] = DEFAULT_STORAGE,
    name: str = "sweep",
    source: Path | None = None,
) -> Sweep:
    """Expand the grid of a parsed sweep file (see the module docstring for the format)."""
    from mapreplay.config import default_sampling

    where = str(source or name)
    known = {"name", "results", "seeds", "base", "settings", "description"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise SweepError(f"{where}: unknown top-level keys {unknown}; expected {sorted(known)}")
    name = str(data.get("name", name))
    results_name = str(data.get("results", name))
    if not _NAME.match(name) or not all(_NAME.match(p) for p in Path(results_name).parts):
        raise SweepError(f"{where}: name and results may use only letters, digits, . _ -")
    results = (Path(storage) / results_name).resolve()
    fields = _config_fields()
    base = data.get("base", {})
    if not isinstance(base, dict):
        raise SweepError(f"{where}: base must be a table of TrainConfig settings ([base]); got {base!r}")
    base = dict(base)
    seeds = _seeds(data.get("seeds", 1), where)

    def check_keys(table: dict[str, Any], what: str, extra: set[str]) -> None:
        bad = sorted(set(table) - set(fields) - extra)
        if bad:
            raise SweepError(f"{where}: {what}: {bad} are not TrainConfig settings")
        owned = sorted(set(table) & set(SWEEP_OWNED))
        if owned:
            raise SweepError(f"{where}: {what}: {owned} are set by the sweep (use `seeds`)")

    check_keys(base, "[base]", set())
    settings = data.get("settings")
    if not isinstance(settings, list) or not settings:
        raise SweepError(f"{where}: no [[settings]]; a sweep needs at least one")
    trials: list[Trial] = []
    names: list[str] = []
    seen: set[Path] = set()
    for i, raw in enumerate(settings):
        if not isinstance(raw, dict):
            raise SweepError(f"{where}: settings[{i}] must be a table ([[settings]]); got {raw!r}")
        s = dict(raw)
        sname = s.pop("name", None)
        what = f"settings[{i}]" + (f" ({sname})" if sname else "")
        if not isinstance(sname, str) or not _NAME.match(sname):
            raise SweepError(f"{where}: {what}: needs a name of letters, digits, . _ -")
        s_seeds = _seeds(s.pop("seeds"), f"{where}: {what}") if "seeds" in s else seeds
        check_keys(s, what, set())
        merged = {**base, **s}
        match = _parse_match(merged.get("capacity"), f"{where}: {what}")
        if match is not None:
            merged.setdefault("memory", "fifo")
            allowed = MATCHED_MEMORIES[match.bytes]
            if merged["memory"] not in allowed:
                raise SweepError(
                    f"{where}: {what}: capacity = {merged['capacity']!r} is for memory = "
                    f"{' or '.join(repr(m) for m in allowed)}; got {merged['memory']!r}"
                )
            merged["capacity"] = fields["capacity"]  # a placeholder until it is resolved
        envs = merged.pop("env", fields["env"])
        env_list = envs if isinstance(envs, list) else [envs]
        if not env_list:
            raise SweepError(f"{where}: {what}: env = [] names no environment; give an id or a list of ids")
        bad_env = [e for e in env_list if not isinstance(e, str) or not e]
        if bad_env:
            raise SweepError(f"{where}: {what}: env must be an environment id or a list of ids; "
                             f"got {envs!r}")
        for env in env_list:
            for seed in s_seeds:
                cfg = {**fields, **merged, "env": env, "seed": seed, "progress": False,
                       "torch_threads": 1}  # fmt: skip
                if cfg["sampling"] is None:  # what the run will record (TrainConfig resolves it)
                    cfg["sampling"] = default_sampling(cfg["variant"])
                memory = cfg["memory"]
                run_name = f"{env_slug(env)}__{memory}__{seed}"
                cfg["runs_dir"] = str(results / sname)
                cfg["run_name"] = run_name
                _check_config(cfg, f"{where}: {what}")
                run_dir = results / sname / run_name
                if run_dir in seen:
                    raise SweepError(f"{where}: {what}: {sname}/{run_name} appears twice")
                seen.add(run_dir)
                trials.append(Trial(sname, env, seed, cfg, run_dir, match))
        names.append(sname)
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise SweepError(f"{where}: setting names {dup} are used twice")
    for t in trials:
        if t.match is not None:
            target = [u for u in trials if u.setting == t.match.setting]
            if not target:
                raise SweepError(f"{where}: {t.setting}: matches {t.match.setting!r}, not a setting")
            if target[0].match is not None:
                raise SweepError(f"{where}: {t.setting}: matches another matched setting")
    return Sweep(name, results, trials, source, names)


def _check_config(cfg: dict[str, Any], where: str) -> None:
    """A trial's whole configuration, checked as ``train`` will check it (all but the
    environment, which is made only when the trial runs): ``SweepError`` before anything runs."""
    from mapreplay.config import TrainConfig

    try:
        TrainConfig.from_dict(cfg).validate(check_env=False)
    except (TypeError, ValueError) as exc:
        raise SweepError(f"{where}: {exc}") from exc


# ---------------------------------------------------------------------------------------------
# state of the trials


def final_memory_size(run_dir: Path) -> int:
    try:
        rows = load_run(run_dir).rows
    except ValueError as exc:  # RunFolderError: a damaged config.json or metrics.csv
        raise SweepError(f"cannot read the final memory size of {run_dir}: {exc}") from exc
    if not rows:
        raise SweepError(f"{run_dir / 'metrics.csv'}: no rows, so no final memory size to match")
    return int(rows[-1]["memory_size"])


def final_memory_bytes(run_dir: Path) -> int:
    rows = load_run(run_dir).rows
    return int(rows[-1]["memory_bytes"])


def bytes_capacity(memory: str, env: str, nbytes: int) -> int:
    """The capacity of a ``memory`` ("fifo" or "reservoir") of ``env``'s shapes that holds as many
    bytes as it can, full, without passing ``nbytes``."""
    from mapreplay.config import env_spaces
    from mapreplay.memory import FIFOReplay, ReservoirReplay

    cls: Any = {"fifo": FIFOReplay, "reservoir": ReservoirReplay}[memory]
    try:
        state_dim, action_dim = env_spaces(env)
        return cls.rows_for_bytes(state_dim, action_dim, nbytes)
    except ValueError as exc:
        raise SweepError(f"match-bytes for {env}: {exc}") from exc


def resolve_matches(sweep: Sweep) -> tuple[list[Trial], list[tuple[Trial, str]]]:
    """Give each matched trial its capacity from the finished runs it matches. Returns the
    resolved trials and, for the others, why not yet."""
    ready, waiting = [], []
    for t in sweep.trials:
        if t.match is None:
            continue
        sources = [
            u
            for u in sweep.trials
            if u.setting == t.match.setting and u.env == t.env and (not t.match.per_seed or u.seed == t.seed)
        ]
        if not sources:
            waiting.append((t, f"{t.match.setting} has no run of {t.env}, seed {t.seed}"))
            continue
        unfinished = [u.id for u in sources if not is_complete(u.run_dir)]
        if unfinished:
            waiting.append((t, f"waits for {', '.join(unfinished)}"))
            continue
        if t.match.bytes:
            t.matched_bytes = final_memory_bytes(sources[0].run_dir)
            t.config["capacity"] = bytes_capacity(t.config["memory"], t.env, t.matched_bytes)
        else:
            sizes = [final_memory_size(u.run_dir) for u in sources]
            t.config["capacity"] = max(1, int(round(sum(sizes) / len(sizes))))
        ready.append(t)
    return ready, waiting


def capacity_note(t: Trial) -> str:
    """How a matched trial is sized, for the sweep's log: the capacity, the byte budget, and a
    warning when the buffer can hold every step of the run (then it never drops a transition: the
    same run as an unbounded buffer's)."""
    cap = t.config["capacity"]
    note = f" capacity {cap}"
    if t.matched_bytes is not None:
        note += f" (from {t.matched_bytes} bytes)"
    if cap >= t.config["max_timesteps"]:
        note += f"; holds all {t.config['max_timesteps']} steps: an unbounded buffer's run"
    return note


def trial_meta(sweep: Sweep, t: Trial) -> dict[str, Any]:
    meta = t.meta(sweep.name)
    if t.match is not None:
        src = next(u for u in sweep.trials if u.setting == t.match.setting and u.env == t.env)
        meta["match"] = {
            "setting": t.match.setting,
            "label": setting_of(src.config).label,
            "per_seed": t.match.per_seed,
            "capacity": t.config["capacity"],
        }
        if t.match.bytes:
            meta["match"]["bytes"] = t.matched_bytes
    return meta


def check_same_config(t: Trial) -> None:
    """A finished run in the trial's folder must have been run with the trial's settings: a
    changed sweep file (or two sweeps sharing ``results`` but not their meaning) is an error, not
    a silent reuse."""
    saved = run_config(read_json(t.run_dir / CONFIG_FILE))
    skip = PLUMBING | (GWR_ONLY if t.config.get("memory", "gwr") != "gwr" else set())
    diff = [
        k
        for k, v in t.config.items()
        if k not in skip and k in saved and not (k == "capacity" and t.match is not None) and saved[k] != v
    ]
    if diff:
        raise SweepError(
            f"{t.run_dir} holds a finished run with other settings "
            f"({', '.join(f'{k}: {saved[k]!r} there, {t.config[k]!r} here' for k in diff)}); "
            "give this sweep another `results` folder or --storage"
        )


# ---------------------------------------------------------------------------------------------
# one trial (runs in a Ray worker, a local process, or here)


def run_train(config: dict[str, Any], run_dir: str) -> None:
    """The default runner: :func:`mapreplay.train.train` on ``config``, in ``run_dir`` (it
    resumes a run found there)."""
    from mapreplay.config import TrainConfig
    from mapreplay.train import train

    train(TrainConfig.from_dict(config), run_dir)


def _load_runner(spec: str) -> Callable[[dict[str, Any], str], Any]:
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
            write_json_atomic(run_dir / SWEEP_META_FILE, payload["meta"])
        _load_runner(payload["runner"])(payload["config"], str(run_dir))
        if not is_complete(run_dir):
            raise RuntimeError(f"{run_dir}: the runner returned but the run is not finished")
    elif payload["meta"] is not None and not (run_dir / SWEEP_META_FILE).exists():
        write_json_atomic(run_dir / SWEEP_META_FILE, payload["meta"])
    rows = load_run(run_dir).rows
    last = rows[-1] if rows else {}
    return {
        "timestep": last.get("timestep", math.nan),
        "final_return": last.get("eval_return_mean", math.nan),
        "memory_size": last.get("memory_size", math.nan),
        "wall_s": last.get("wall_s", math.nan),
    }


def _ray_trial(params: dict[str, Any], payloads: dict[str, dict[str, Any]]) -> None:
    """The Ray Tune function trainable: one trial (``params["trial"]``, its id), reported once at
    its end."""
    from ray import tune

    tune.report(execute_trial(payloads[params["trial"]]))


# ---------------------------------------------------------------------------------------------
# backends


def ray_temp_dir(results: Path, pid: int | None = None) -> Path:
    """A short temp dir of this sweep's own Ray: one per results folder and driver process."""
    tag = hashlib.sha1(f"{results}:{pid or os.getpid()}".encode()).hexdigest()[:8]
    base = Path("/tmp") if Path("/tmp").is_dir() else Path(os.path.realpath(os.sep))
    return base / f"mr-ray-{tag}"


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


# ---------------------------------------------------------------------------------------------
# the sweep


@dataclass
class SweepReport:
    total: int
    done_before: list[str]
    ran: list[str]
    failed: dict[str, str]
    waiting: dict[str, str]
    interrupted: bool = False

    @property
    def ok(self) -> bool:
        return not (self.failed or self.waiting or self.interrupted)


def _resume_note(run_dir: Path) -> str:
    """What ``train`` will do with the folder: start, continue from a checkpoint, or start
    again."""
    if not (run_dir / CONFIG_FILE).exists():
        return "new"
    try:
        ckpt = read_json(run_dir / STATE_FILE).get("checkpoint")
    except (OSError, ValueError):
        ckpt = None
    if ckpt:
        return f"continues from {ckpt}"
    return f"starts again: no checkpoint (had logged step {last_timestep(run_dir)})"


def trial_payload(t: Trial, meta: dict[str, Any] | None, runner: str = DEFAULT_RUNNER) -> dict[str, Any]:
    """What a backend hands :func:`execute_trial` for trial ``t``."""
    return {"id": t.id, "config": t.config, "run_dir": str(t.run_dir), "meta": meta, "runner": runner}


def run_sweep(
    sweep: Sweep,
    backend: RayBackend | LocalBackend,
    runner: str = DEFAULT_RUNNER,
    only: Sequence[str] = (),
    dry_run: bool = False,
    log: Callable[[str], None] = print,
) -> SweepReport:
    """Run every unfinished trial of ``sweep`` (those of the settings in ``only``, if given),
    phase by phase. Finished trials are skipped; unfinished ones resume."""
    trials = [t for t in sweep.trials if not only or t.setting in only]
    unknown = sorted(set(only) - set(sweep.settings))
    if unknown:
        raise SweepError(f"--only {unknown}: no such settings (there are {sweep.settings})")
    selected = {id(t) for t in trials}
    done_before = []
    for t in trials:
        if is_complete(t.run_dir):
            check_same_config(t)
            done_before.append(t.id)
    report = SweepReport(len(trials), done_before, [], {}, {})
    log(f"sweep {sweep.name}: {len(trials)} trials in {sweep.results}; {len(done_before)} finished")
    with contextlib.nullcontext() if dry_run else backend:
        for phase, phase_trials in enumerate(sweep.phases(), start=1):
            if phase_trials[0].match is not None:
                _, waiting = resolve_matches(sweep)
                for t, why in waiting:
                    if id(t) in selected and t.id not in done_before:
                        report.waiting[t.id] = why
            todo = [
                t
                for t in phase_trials
                if id(t) in selected and t.id not in done_before and t.id not in report.waiting
            ]
            for t in todo:
                state = _resume_note(t.run_dir)
                cap = capacity_note(t) if t.match else ""
                log(f"  phase {phase}: {t.id} ({state}){cap}")
            if dry_run or not todo:
                continue
            payloads = [trial_payload(t, trial_meta(sweep, t), runner) for t in todo]
            out = backend.run(sweep, payloads, phase)
            report.ran += out.ran
            report.failed.update(out.failed)
            if out.interrupted:
                report.interrupted = True
                break
    return report


def main(argv: Sequence[str] | None = None) -> int:
    """``mapreplay sweep``'s command line (:class:`mapreplay.cli.experiments.Sweep`): its exit
    status (0 all finished, 1 some failed or wait, 2 bad arguments or sweep file, 130 stopped)."""
    from mapreplay.cli import run_command

    return run_command("sweep", sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    raise SystemExit(main())
