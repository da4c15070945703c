"""Reading run folders: what ``sweep`` needs to skip finished trials, and ``plot`` to group them.

A run folder (written by :func:`mapreplay.train.train`) holds ``config.json`` (every
:class:`~mapreplay.config.TrainConfig` setting under ``"config"``, with versions beside it),
``metrics.csv`` (one row per evaluation: ``timestep, eval_return_mean, eval_return_std,
memory_size, memory_bytes, wall_s, steps_per_s``, then more) and ``state.json`` (``running`` /
``interrupted`` / ``finished``). A run started by ``mapreplay sweep`` also holds ``sweep.json``:
the sweep and setting it belongs to.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
SWEEP_META_FILE = "sweep.json"
STATE_FILE = "state.json"

# the columns every metrics.csv starts with (mapreplay.train.METRIC_COLUMNS)
METRIC_COLUMNS = ("timestep", "eval_return_mean", "eval_return_std", "memory_size", "memory_bytes",
                  "wall_s", "steps_per_s")

# A FIFO whose capacity is at least the run's length never drops a row: the paper's baseline
# (capacity 1,000,000 against 100,000 steps, Section 5.1).
BASELINE = "baseline"


class RunFolderError(ValueError):
    """A run folder whose ``config.json``, ``metrics.csv`` or ``sweep.json`` cannot be read as
    one (damaged, truncated, not what ``train`` writes); the message names the file."""


def read_json(path: Path) -> dict[str, Any]:
    with open(path) as f:
        data = json.load(f)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object")
    return data


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    """Write ``data`` to ``path`` so that a reader never sees half a file."""
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2, sort_keys=True)
        f.write("\n")
    os.replace(tmp, path)


def run_config(data: dict[str, Any]) -> dict[str, Any]:
    """The TrainConfig settings in a ``config.json``: its ``"config"`` entry (what ``train``
    writes), or the whole object for a flat file."""
    inner = data.get("config")
    config = dict(inner if isinstance(inner, dict) else data)
    for key, value in WRITTEN_BEFORE.items():  # settings added later: what older code did
        config.setdefault(key, value)
    return config


# Settings added after runs were recorded without them, with the value the code that wrote those
# runs used: an old run is the same setting as a new one that names that value.
WRITTEN_BEFORE = {"context_dtype": "float32", "switch_at": None, "variant": "paper"}


def env_slug(env: str) -> str:
    """An environment id as part of a folder name: ``mapreplay/ReacherSwitch-v0`` becomes
    ``mapreplay-ReacherSwitch-v0`` (a namespace's ``/``, a module's ``:``, are not folder names)."""
    return env.replace("/", "-").replace(":", "-")


def last_timestep(run_dir: Path) -> int | None:
    """The timestep of the last row of ``metrics.csv``, or None when there is no row yet."""
    path = run_dir / METRICS_FILE
    if not path.is_file():
        return None
    last = None
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            if row.get("timestep"):
                last = row["timestep"]
    return None if last is None else int(float(last))


def is_complete(run_dir: str | os.PathLike[str], max_timesteps: int | None = None) -> bool:
    """Whether the run in ``run_dir`` has finished: its ``state.json`` says ``finished`` (what
    ``train`` writes once the agent and memory are saved). A folder without ``state.json`` (not
    written by ``train``) is finished when its metrics reach ``max_timesteps`` (read from
    ``config.json`` when not given)."""
    run_dir = Path(run_dir)
    if not (run_dir / CONFIG_FILE).is_file():
        return False
    state_path = run_dir / STATE_FILE
    if state_path.is_file():
        try:
            return read_json(state_path).get("status") == "finished"
        except ValueError:  # damaged or half-written: not finished
            return False
    if max_timesteps is None:
        max_timesteps = int(run_config(read_json(run_dir / CONFIG_FILE))["max_timesteps"])
    last = last_timestep(run_dir)
    return last is not None and last >= max_timesteps


def find_run_dirs(root: str | os.PathLike[str]) -> list[Path]:
    """Every folder under ``root`` (any depth, ``root`` included) holding a ``config.json`` and a
    ``metrics.csv``, sorted. Folders whose name starts with ``_`` or ``.`` (Ray Tune's own
    ``_tune``, hidden files) are not searched."""
    root = Path(root)
    found = []
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames[:] = sorted(d for d in dirnames if not d.startswith(("_", ".")))
        if CONFIG_FILE in filenames and METRICS_FILE in filenames:
            found.append(Path(dirpath))
    return sorted(found)


def _num(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _fmt(x: float) -> str:
    """A threshold as people write it: 0.98, 1, 0.3."""
    return f"{x:g}"


@dataclass(frozen=True)
class Setting:
    """Where a run belongs on the figures: its ``group`` (``baseline``, ``a_T``, ``h_T``, ``fifo``
    for a smaller FIFO, ``gwr`` for GWR-R with both thresholds below 1), a display ``label``, and
    the threshold ``value`` it sweeps (NaN when none)."""

    group: str
    label: str
    value: float = math.nan


def setting_of(config: dict[str, Any], meta: dict[str, Any] | None = None) -> Setting:
    """The setting a run belongs to, read from its ``config.json`` (and ``sweep.json``, if any).

    The label comes from the settings that define the paper's trials, so a single ``mapreplay
    train`` run lands beside the sweep runs with the same thresholds.
    """
    meta = meta or {}
    memory = str(config.get("memory", "gwr"))
    if memory == "fifo":
        capacity = int(config.get("capacity", 1_000_000))
        match = meta.get("match")
        if isinstance(match, dict) and match.get("label"):  # even one that never fills
            return Setting("fifo", f"FIFO ≡ {_matched(match)}", math.nan)
        if capacity >= int(config.get("max_timesteps", 0)):
            return Setting(BASELINE, BASELINE)
        return Setting("fifo", f"FIFO {capacity}", float(capacity))
    if memory == "reservoir":
        capacity = int(config.get("capacity", 1_000_000))
        match = meta.get("match")
        if isinstance(match, dict) and match.get("label"):
            return Setting("reservoir", f"reservoir ≡ {_matched(match)}", math.nan)
        return Setting("reservoir", f"reservoir {capacity}", float(capacity))
    a_t = _num(config.get("activation_threshold"))
    h_t = _num(config.get("habituation_threshold"))
    if config.get("variant", "paper") == "authors-code":  # a group of its own: not the paper's trials
        return Setting("authors", f"a_T = {_fmt(a_t)}, h_T = {_fmt(h_t)}, authors' code", a_t)
    # Section 5.2: each trial lowers one threshold and holds the other at 1.
    if h_t >= 1 and a_t < 1:
        return Setting("a_T", f"a_T = {_fmt(a_t)}", a_t)
    if a_t >= 1 and h_t < 1:
        return Setting("h_T", f"h_T = {_fmt(h_t)}", h_t)
    return Setting("gwr", f"a_T = {_fmt(a_t)}, h_T = {_fmt(h_t)}", a_t)


def _matched(match: dict[str, Any]) -> str:
    """What a matched buffer matches: ``a_T = 0.92`` (its node count) or ``bytes of a_T = 0.92``
    (``capacity = "match-bytes:..."``, whose sweep.json records the bytes)."""
    return f"bytes of {match['label']}" if "bytes" in match else str(match["label"])


# Settings that say how a run is executed or named, not what it computes: runs that differ only in
# these are seeds of the same setting.
NOT_A_SETTING = {
    "seed", "runs_dir", "run_name", "progress", "torch_threads", "checkpoint_every", "tensorboard",
    "versions", "version", "mapreplay_version", "torch_version", "numpy_version", "gymnasium_version",
    "mujoco_version", "python_version", "git_commit", "started", "host", "hostname",
}  # fmt: skip


# Settings a FIFO run ignores (mapreplay.config.GWR_KEYS): two baselines differing only in these
# are the same baseline.
GWR_ONLY = {
    "activation_threshold", "habituation_threshold", "tau_b", "tau_n", "kappa", "phi",
    "context_depth", "beta", "max_edge_age", "eps_b", "eps_n", "remove_isolated_nodes", "sampling",
    "strict_habituation", "context_dtype", "variant",
}  # fmt: skip


def ignored_keys(config: dict[str, Any]) -> set[str]:
    """The config entries that do not change what a run computes: run plumbing, and the GWR-R
    settings of a FIFO run."""
    return NOT_A_SETTING | (GWR_ONLY if config.get("memory", "gwr") != "gwr" else set())


def signature(config: dict[str, Any]) -> tuple[tuple[str, str], ...]:
    """What makes two runs the same setting: every config entry but the seed and run plumbing
    (and, for a FIFO, the GWR-R settings)."""
    skip = ignored_keys(config)
    return tuple(sorted((k, json.dumps(v, sort_keys=True)) for k, v in config.items() if k not in skip))


@dataclass
class Run:
    """One run folder, read."""

    path: Path
    config: dict[str, Any]
    rows: list[dict[str, float]]
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def env(self) -> str:
        return str(self.config.get("env", "?"))

    @property
    def seed(self) -> int:
        return int(self.config.get("seed", 0))

    @property
    def setting(self) -> Setting:
        return setting_of(self.config, self.meta)

    @property
    def max_timesteps(self) -> int:
        return int(self.config.get("max_timesteps", 0))

    @property
    def last_timestep(self) -> float:
        """The step of the last row of ``metrics.csv`` (NaN when it has none)."""
        return self.rows[-1]["timestep"] if self.rows else math.nan

    @property
    def complete(self) -> bool:
        """Finished (:func:`is_complete`) and its metrics reach ``max_timesteps``: a run whose
        ``state.json`` says finished but whose ``metrics.csv`` stops early is not complete."""
        return self.last_timestep >= self.max_timesteps and is_complete(self.path, self.max_timesteps)


def load_run(run_dir: str | os.PathLike[str]) -> Run:
    """Read a run folder; :class:`RunFolderError` naming the file when its ``config.json``,
    ``metrics.csv`` or ``sweep.json`` is damaged (``metrics.csv`` truncated in a row included)."""
    run_dir = Path(run_dir)
    config_path, meta_path = run_dir / CONFIG_FILE, run_dir / SWEEP_META_FILE
    config = run_config(_read_json_file(config_path))
    meta = _read_json_file(meta_path) if meta_path.is_file() else {}
    run = Run(run_dir, config, [], meta)
    try:  # what plot reads of the config, so that a bad value stops here, naming the file
        _ = (run.setting, run.env, run.seed, run.max_timesteps)
    except (TypeError, ValueError) as exc:
        raise RunFolderError(f"{config_path}: not a readable run config ({_one_line(exc)})") from exc
    run.rows = _read_metrics(run_dir / METRICS_FILE)
    return run


def _read_json_file(path: Path) -> dict[str, Any]:
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, ValueError) as exc:  # JSONDecodeError and UnicodeDecodeError among them
        raise RunFolderError(f"{path}: not readable JSON ({_one_line(exc)})") from exc
    if not isinstance(data, dict):
        raise RunFolderError(f"{path}: expected a JSON object; got {type(data).__name__}")
    return data


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _read_metrics(path: Path) -> list[dict[str, float]]:
    """The rows of a ``metrics.csv`` as floats; :class:`RunFolderError` unless every row is
    whole (as many numbers as the header has columns, and the file ends with its line end)."""
    try:
        with open(path, newline="") as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as exc:
        raise RunFolderError(f"{path}: not readable ({_one_line(exc)})") from exc
    if text and not text.endswith("\n"):
        raise RunFolderError(f"{path}: ends in the middle of a row (a truncated file?)")
    reader = csv.reader(text.splitlines())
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
            raise RunFolderError(f"{path}: line {line} has {len(values)} values for the "
                                 f"{len(header)} columns of the header")
        row = {}
        for col, value in zip(header, values, strict=True):
            try:
                row[col] = float(value)
            except ValueError:
                raise RunFolderError(f"{path}: line {line}: {col} = {value!r} is not a number") from None
        rows.append(row)
    return rows


def iter_runs(root: str | os.PathLike[str]) -> Iterator[Run]:
    for d in find_run_dirs(root):
        yield load_run(d)
