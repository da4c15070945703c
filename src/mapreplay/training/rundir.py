"""The run folder, in one place: its file names, the one atomic writer, ``metrics.csv`` (its
columns; appending, rewriting and reading it), ``config.json``'s settings, ``state.json``, the
summary, and :func:`changes_results`, which says which settings change what a run computes.

A run folder (``{runs_dir}/{env}__{memory}__{seed}__{time}/``, written by
:func:`mapreplay.training.loop.train`) holds

- ``config.json``   every setting under ``"config"`` (flat), the package version, library
  versions, the machine;
- ``metrics.csv``   one row per evaluation (step 0, every ``eval_freq`` steps, the last step):
  :data:`METRIC_COLUMNS`, then the time split :data:`TIME_KEYS` (cumulative seconds), then
  ``batch_diversity`` (:mod:`mapreplay.training.diversity`; NaN while the memory holds no transition); on a
  task-switching environment (:mod:`mapreplay.envs`) also :data:`TASK_COLUMNS`, each task
  evaluated on an environment of its own with its task fixed, ``eval_return_mean`` and ``_std``
  being the training environment's current task's; the :data:`WALL_CLOCK_COLUMNS` are the only
  ones that differ between two runs of one seed;
- ``state.json``    ``running`` / ``interrupted`` / ``finished``, and the current checkpoint;
- ``checkpoint-NNNNNNNNN/`` the latest checkpoint (:mod:`mapreplay.training.checkpoint`);
- at the end ``agent.pt`` (networks and optimisers), ``memory.npz`` and ``summary.json``;
- on a task-switching environment, ``memory_at_switch.npz``: the memory at the first evaluation
  of task B (what it kept of task A, for ``mapreplay show``);
- ``sweep.json``    for a run started by ``mapreplay sweep``: the sweep and setting it belongs to;
- ``.lock``         held while a process trains the folder (:mod:`mapreplay.training.runlock`).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mapreplay.common.files import naming_target, new_file_mode
from mapreplay.envs.switching import TASKS
from mapreplay.memory.map.params import GWR_KEYS

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
STATE_FILE = "state.json"
SUMMARY_FILE = "summary.json"
SWEEP_META_FILE = "sweep.json"
AGENT_FILE = "agent.pt"
MEMORY_FILE = "memory.npz"
SWITCH_MEMORY_FILE = "memory_at_switch.npz"
STATUSES = ("running", "interrupted", "finished", "failed")  # failed: mapreplay.training.failures

METRIC_COLUMNS = (
    "timestep",
    "eval_return_mean",
    "eval_return_std",
    "memory_size",
    "memory_bytes",
    "wall_s",
    "steps_per_s",
)
TIME_KEYS = ("env_s", "act_s", "update_s", "mem_add_s", "mem_sample_s", "eval_s")
DIVERSITY_COLUMN = "batch_diversity"
CSV_COLUMNS = METRIC_COLUMNS + TIME_KEYS + (DIVERSITY_COLUMN,)
# after CSV_COLUMNS, on a task-switching environment only
TASK_COLUMNS = tuple(f"eval_return_task_{task}" for task in TASKS)
# columns that measure this machine's speed, not the run's result (left out of comparisons)
WALL_CLOCK_COLUMNS = ("wall_s", "steps_per_s") + TIME_KEYS


class RunFolderError(ValueError):
    """A run folder whose ``config.json``, ``metrics.csv`` or ``sweep.json`` cannot be read as
    one (damaged, truncated, not what ``train`` writes); the message names the file."""


def env_slug(env: str) -> str:
    """An environment id as part of a folder name: ``mapreplay/ReacherSwitch-v0`` becomes
    ``mapreplay-ReacherSwitch-v0`` (a namespace's ``/``, a module's ``:``, are not folder names)."""
    return env.replace("/", "-").replace(":", "-")


# ------------------------------------------------------------------------------------------------
# which settings change results


# Entries of a run's config that say how it is executed, shown, stored or named, or what
# machine and library versions ran it: they never change what it computes (torch_threads and
# flush_denormals change floating-point rounding only, as fused Adam does).
PLUMBING = frozenset({
    "runs_dir", "run_name", "progress", "checkpoint_every", "torch_threads", "tensorboard",
    "flush_denormals",  # rounding below 1.2e-38 only, as torch_threads and fused Adam
    "versions", "version", "mapreplay_version", "torch_version", "numpy_version", "gymnasium_version",
    "mujoco_version", "python_version", "git_commit", "started", "host", "hostname",
})  # fmt: skip


# settings of the coverage memory only, and of the row memories only (GWR-R ignores them)
COVERAGE_KEYS = frozenset({"coverage_sampling", "coverage_max_nodes"})
ROW_KEYS = frozenset({"capacity_bytes", "storage_dtype"})


def changes_results(key: str, config: Mapping[str, Any]) -> bool:
    """Whether the setting ``key`` of the flat run config ``config`` changes what the run
    computes: every setting but :data:`PLUMBING`, and for a memory other than GWR-R, every one
    but the GWR-R keywords (:data:`~mapreplay.memory.map.params.GWR_KEYS`), which it ignores; the
    coverage settings only for the coverage memory, the row settings (budget, storage dtype) not
    for GWR-R. The seed changes results (two seeds of one setting are two runs)."""
    if key in PLUMBING:
        return False
    memory = config.get("memory", "gwr")
    if key in COVERAGE_KEYS:
        return memory == "coverage"
    if key in ROW_KEYS:
        return memory != "gwr"
    return not (key in GWR_KEYS and memory != "gwr")


def result_settings(config: Mapping[str, Any]) -> dict[str, Any]:
    """The entries of ``config`` that change results (:func:`changes_results`)."""
    return {k: v for k, v in config.items() if changes_results(k, config)}


def changed_settings(before: Mapping[str, Any], after: Mapping[str, Any]) -> list[str]:
    """The settings that change results in either config and differ between them (one missing
    from a config differs), in ``after``'s order: ``[]`` when a run of one is a run of the other."""
    a, b = result_settings(before), result_settings(after)
    return [k for k in dict.fromkeys([*b, *a]) if a.get(k, _MISSING) != b.get(k, _MISSING)]


_MISSING = object()


def settings_diff(before: Any, after: Mapping[str, Any]) -> str:
    """:func:`changed_settings` in words (``seed: 0 there, 1 now``); ``""`` when none changed
    or ``before`` is not a config (a checkpoint written before they recorded theirs)."""
    if not isinstance(before, dict):
        return ""
    keys = changed_settings(before, after)
    return ", ".join(f"{k}: {before.get(k)!r} there, {after.get(k)!r} now" for k in keys)


# ------------------------------------------------------------------------------------------------
# writing: one atomic writer


def write_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` so that a reader, or a crash, never leaves half a file: a
    temporary file in the same folder, flushed to disk, renamed over ``path``, then the folder
    synced. The file gets the mode the umask gives any new file; an ``OSError`` names ``path``,
    not the temporary file."""
    path = Path(path)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w", newline="") as fh:
            if hasattr(os, "fchmod"):  # mkstemp's 0o600 otherwise
                os.fchmod(fh.fileno(), new_file_mode())
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        tmp = None
        sync_dir(path.parent)
    except BaseException as exc:
        if tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        if isinstance(exc, OSError) and naming_target(exc, path) is not exc:
            raise naming_target(exc, path) from exc
        raise


def write_json(path: str | os.PathLike[str], data: Any, sort_keys: bool = False) -> None:
    """``data`` as indented JSON, atomically (:func:`write_atomic`)."""
    write_atomic(path, json.dumps(data, indent=2, sort_keys=sort_keys) + "\n")


def sync_dir(folder: str | os.PathLike[str]) -> None:
    """fsync a folder, so that a rename in it survives a power cut (where the OS allows it)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


# ------------------------------------------------------------------------------------------------
# metrics.csv


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _csv_line(values: Sequence[Any]) -> str:
    buf = io.StringIO()
    csv.writer(buf).writerow([_fmt(v) for v in values])
    return buf.getvalue()


def append_metrics_row(run_dir: Path, columns: Sequence[str], row: Mapping[str, Any]) -> None:
    """Append one row (its ``columns``, in order) to the run's ``metrics.csv``."""
    with open(Path(run_dir) / METRICS_FILE, "a", newline="") as fh:
        fh.write(_csv_line([row[c] for c in columns]))


def write_metrics(run_dir: Path, columns: Sequence[str], rows: Sequence[Mapping[str, Any]]) -> None:
    """The run's whole ``metrics.csv``, header and ``rows``, atomically."""
    write_atomic(
        Path(run_dir) / METRICS_FILE,
        "".join([_csv_line(columns)] + [_csv_line([r[c] for c in columns]) for r in rows]),
    )


def read_metrics(run_dir: str | os.PathLike[str], partial: bool = False) -> list[dict[str, float]]:
    """The rows of a run's ``metrics.csv`` as floats. :class:`RunFolderError` unless every row is
    whole (as many numbers as the header has columns, and the file ends with its line end);
    ``partial``: a last row still being written is left out instead (a run being trained)."""
    path = Path(run_dir) / METRICS_FILE
    try:
        with open(path, newline="") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise RunFolderError(f"{path}: not readable ({_one_line(exc)})") from exc
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        if not partial:
            raise RunFolderError(f"{path}: ends in the middle of a row (a truncated file?)")
        lines.pop()
    reader = csv.reader(lines)
    header = next(reader, None)
    missing = [c for c in METRIC_COLUMNS if c not in (header or [])]
    if missing:
        raise RunFolderError(f"{path}: the header lacks the column(s) {', '.join(missing)}")
    assert header is not None
    rows = []
    for line, values in enumerate(reader, start=2):
        if not values:
            continue
        if len(values) != len(header):
            raise RunFolderError(
                f"{path}: line {line} has {len(values)} values for the {len(header)} columns of the header"
            )
        row = {}
        for col, value in zip(header, values, strict=True):
            try:
                row[col] = float(value)
            except ValueError:
                raise RunFolderError(f"{path}: line {line}: {col} = {value!r} is not a number") from None
        rows.append(row)
    return rows


def metrics_rows_logged(run_dir: Path) -> int | None:
    """How many rows ``metrics.csv`` holds (None when it cannot be read; 0 when it is missing)."""
    if not (Path(run_dir) / METRICS_FILE).exists():
        return 0
    try:
        return len(read_metrics(run_dir, partial=True))
    except RunFolderError:
        return None


def last_timestep(run_dir: Path) -> int | None:
    """The timestep of the last whole row of ``metrics.csv``, or None when there is none."""
    if not (Path(run_dir) / METRICS_FILE).is_file():
        return None
    rows = read_metrics(run_dir, partial=True)
    return int(rows[-1]["timestep"]) if rows else None


# ------------------------------------------------------------------------------------------------
# config.json, state.json, summary.json


def read_json(path: Path) -> dict[str, Any]:
    """A JSON object from ``path``; ``ValueError`` (or ``OSError``) when it is not one."""
    with open(path) as f:
        data = json.load(f)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object")
    return data


def read_json_file(path: Path) -> dict[str, Any]:
    """:func:`read_json` whose every failure is a :class:`RunFolderError` naming ``path``."""
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, ValueError) as exc:  # JSONDecodeError and UnicodeDecodeError among them
        raise RunFolderError(f"{path}: not readable JSON ({_one_line(exc)})") from exc
    if not isinstance(data, dict):
        raise RunFolderError(f"{path}: expected a JSON object; got {type(data).__name__}")
    return data


# Settings added after runs were recorded without them, with the value the code that wrote those
# runs used: an old run is the same setting as a new one that names that value.
WRITTEN_BEFORE = {"context_dtype": "float32", "switch_at": None, "variant": "paper",
                  "flush_denormals": False, "capacity_bytes": None, "storage_dtype": "float32",
                  "coverage_sampling": "row", "coverage_max_nodes": None}  # fmt: skip


def run_config(data: dict[str, Any]) -> dict[str, Any]:
    """The TrainConfig settings (flat) in a ``config.json``: its ``"config"`` entry (what
    ``train`` writes), or the whole object for a flat file."""
    inner = data.get("config")
    config = dict(inner if isinstance(inner, dict) else data)
    for key, value in WRITTEN_BEFORE.items():  # settings added later: what older code did
        config.setdefault(key, value)
    return config


def state_problem(data: Any, checkpoint_name: Any = None) -> str | None:
    """What is wrong with the contents of a ``state.json`` (None: nothing); ``checkpoint_name``
    is a compiled pattern a checkpoint folder's name must match."""
    if not isinstance(data, dict):
        return f"expected a JSON object, got {type(data).__name__} {_short(data)}"
    if data.get("status") not in STATUSES:
        return f"status must be one of {', '.join(STATUSES)}; got {_short(data.get('status'))}"
    ckpt = data.get("checkpoint")
    if ckpt is not None and not (
        isinstance(ckpt, str) and (checkpoint_name is None or checkpoint_name.match(ckpt))
    ):
        return f"checkpoint must be null or a folder name checkpoint-NNNNNNNNN; got {_short(ckpt)}"
    return None


def write_state(run_dir: Path, status: str, checkpoint: str | None, timestep: int) -> None:
    write_json(Path(run_dir) / STATE_FILE, {"status": status, "checkpoint": checkpoint, "timestep": timestep})


def state_of(run_dir: Path) -> dict[str, Any]:
    """``state.json`` of a run folder, leniently: ``{}`` when it is missing or damaged."""
    try:
        return read_json(Path(run_dir) / STATE_FILE)
    except (OSError, ValueError):
        return {}


def is_finished(run_dir: Path) -> bool | None:
    """Whether ``state.json`` says ``finished`` (None: the folder has no ``state.json``)."""
    if not (Path(run_dir) / STATE_FILE).is_file():
        return None
    return state_of(run_dir).get("status") == "finished"


def write_summary(
    run_dir: Path,
    rows: Sequence[Mapping[str, Any]],
    *,
    env: str,
    memory: str,
    seed: int,
    timesteps: int,
    episodes: int,
) -> None:
    """``summary.json`` of a finished run whose evaluations were ``rows``."""
    last = rows[-1]
    returns = [float(r["eval_return_mean"]) for r in rows]
    summary = {
        "env": env,
        "memory": memory,
        "seed": seed,
        "timesteps": timesteps,
        "episodes": episodes,
        "final_return": last["eval_return_mean"],
        "mean_return": float(np.mean(returns)),
        "memory_size": last["memory_size"],
        "memory_bytes": last["memory_bytes"],
        "wall_s": last["wall_s"],
        "time_split_s": {k: last[k] for k in TIME_KEYS},
    }
    write_json(Path(run_dir) / SUMMARY_FILE, summary)


def read_summary(run_dir: Path) -> dict[str, Any]:
    return read_json(Path(run_dir) / SUMMARY_FILE)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
