"""Reading run folders: what ``sweep`` needs to skip finished trials, and ``plot`` to group them
(which setting a run belongs to). The folder's files and their formats are
:mod:`mapreplay.training.rundir`'s.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mapreplay.memory.map.params import GWR_KEYS
from mapreplay.training.metrics import read_metrics_table
from mapreplay.training.rundir import (
    CONFIG_FILE,
    METRIC_COLUMNS,
    METRICS_FILE,
    PLUMBING,
    STATE_FILE,
    SWEEP_META_FILE,
    WRITTEN_BEFORE,
    RunFolderError,
    changes_results,
    env_slug,
    is_finished,
    last_timestep,
    read_json,
    read_json_file,
    run_config,
)

# A FIFO whose capacity is at least the run's length never drops a row: the paper's baseline
# (capacity 1,000,000 against 100,000 steps, Section 5.1).
BASELINE = "baseline"


def is_complete(run_dir: str | os.PathLike[str], max_timesteps: int | None = None) -> bool:
    """Whether the run in ``run_dir`` has finished: its ``state.json`` says ``finished`` (what
    ``train`` writes once the agent and memory are saved). A folder without ``state.json`` (not
    written by ``train``) is finished when its metrics reach ``max_timesteps`` (read from
    ``config.json`` when not given)."""
    run_dir = Path(run_dir)
    if not (run_dir / CONFIG_FILE).is_file():
        return False
    finished = is_finished(run_dir)  # damaged or half-written: not finished
    if finished is not None:
        return finished
    try:  # a folder not written by train: its config.json and metrics.csv say (damaged: not finished)
        if max_timesteps is None:
            max_timesteps = int(run_config(read_json(run_dir / CONFIG_FILE))["max_timesteps"])
        last = last_timestep(run_dir)
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return last is not None and last >= max_timesteps


def find_run_dirs(root: str | os.PathLike[str]) -> list[Path]:
    """Every folder under ``root`` (any depth, ``root`` included) holding a ``config.json`` and a
    ``metrics.csv``, sorted. Folders whose name starts with ``_`` or ``.`` (Ray Tune's own
    ``_tune``, hidden files) are not searched, nor links to folders, nor folders that cannot be
    read. The walk keeps its own stack (``os.walk`` recurses: 1,100 nested folders were a
    ``RecursionError``)."""
    found = []
    stack = [os.fspath(root)]
    while stack:
        top = stack.pop()
        try:
            with os.scandir(top) as it:
                entries = list(it)
        except OSError:
            continue
        files, folders = set(), []
        for e in entries:
            try:
                is_dir = e.is_dir()
                if is_dir and not e.is_symlink() and not e.name.startswith(("_", ".")):
                    folders.append(e.path)
                elif not is_dir:
                    files.add(e.name)
            except OSError:
                continue
        if CONFIG_FILE in files and METRICS_FILE in files:
            found.append(Path(top))
        stack.extend(sorted(folders, reverse=True))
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
    if memory in ("fifo", "reservoir", "coverage"):
        return _row_setting(memory, config, meta)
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


def _row_setting(memory: str, config: dict[str, Any], meta: dict[str, Any]) -> Setting:
    """A row memory's setting: its size (rows, or a byte budget), its storage dtype, and for the
    coverage memory its sampling. A float32 FIFO that never fills is the baseline."""
    budget = config.get("capacity_bytes")
    capacity = int(config.get("capacity", 1_000_000))
    dtype = " float16" if config.get("storage_dtype", "float32") == "float16" else ""
    size = _fmt_budget(budget) if budget is not None else str(capacity)
    name = {"fifo": "FIFO", "reservoir": "reservoir", "coverage": "coverage"}[memory]
    match = meta.get("match")
    if memory != "coverage" and isinstance(match, dict) and match.get("label"):  # even one that never fills
        return Setting(memory, f"{name} ≡ {_matched(match)}{dtype}", math.nan)
    if memory == "fifo" and budget is None and capacity >= int(config.get("max_timesteps", 0)):
        return Setting(BASELINE, BASELINE) if not dtype else Setting("fifo", f"baseline{dtype}", math.nan)
    if memory == "coverage" and config.get("coverage_sampling", "row") == "node":
        dtype += ", node sampling"
    value = float(capacity) if budget is None else float(_budget_bytes(budget))
    return Setting(memory, f"{name} {size}{dtype}", value)


def _budget_bytes(budget: Any) -> int:
    from mapreplay.memory.budget import parse_bytes

    try:
        return parse_bytes(budget)
    except ValueError:
        return 0


def _fmt_budget(budget: Any) -> str:
    """``3.52 MB``: a byte budget as its label shows it."""
    n = _budget_bytes(budget)
    return f"{n / 1e6:.3g} MB" if n else str(budget)


def _matched(match: dict[str, Any]) -> str:
    """What a matched buffer matches: ``a_T = 0.92`` (its node count) or ``bytes of a_T = 0.92``
    (``capacity = "match-bytes:..."``, whose sweep.json records the bytes)."""
    return f"bytes of {match['label']}" if "bytes" in match else str(match["label"])


# Settings a FIFO or reservoir run ignores: two baselines differing only in these are the same
# baseline (:func:`mapreplay.training.rundir.changes_results` says so).
GWR_ONLY = frozenset(GWR_KEYS)
# what is never part of a setting: run plumbing (mapreplay.training.rundir.PLUMBING) and the seed
NOT_A_SETTING = PLUMBING | {"seed"}


def ignored_keys(config: dict[str, Any]) -> set[str]:
    """The config entries that make no setting of their own: the seed, and those that do not
    change what a run computes (:func:`~mapreplay.training.rundir.changes_results`: run plumbing, and the
    GWR-R settings of a FIFO run)."""
    return {"seed"} | {k for k in config if not changes_results(k, config)}


def signature(config: dict[str, Any]) -> tuple[tuple[str, str], ...]:
    """What makes two runs the same setting: every config entry that changes results but the
    seed (:func:`ignored_keys`)."""
    skip = ignored_keys(config)
    return tuple(sorted((k, json.dumps(v, sort_keys=True)) for k, v in config.items() if k not in skip))


@dataclass
class Run:
    """One run folder, read."""

    path: Path
    config: dict[str, Any]
    rows: Sequence[dict[str, float]]  # metrics.csv: a typed table (training.metrics.Metrics)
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


def load_run(run_dir: str | os.PathLike[str], keep: Iterable[str] | None = None) -> Run:
    """Read a run folder; :class:`RunFolderError` naming the file when its ``config.json``,
    ``metrics.csv`` or ``sweep.json`` is damaged (``metrics.csv`` truncated in a row included).
    ``keep``: the columns of ``metrics.csv`` to keep (all: None); it is read into typed columns
    (:func:`~mapreplay.training.metrics.read_metrics_table`)."""
    run_dir = Path(run_dir)
    config_path, meta_path = run_dir / CONFIG_FILE, run_dir / SWEEP_META_FILE
    config = run_config(read_json_file(config_path))
    meta = read_json_file(meta_path) if meta_path.is_file() else {}
    run = Run(run_dir, config, [], meta)
    try:  # what plot reads of the config, so that a bad value stops here, naming the file
        _ = (run.setting, run.env, run.seed, run.max_timesteps)
    except (TypeError, ValueError) as exc:
        raise RunFolderError(f"{config_path}: not a readable run config ({_one_line(exc)})") from exc
    run.rows = read_metrics_table(run_dir, keep)
    return run


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def iter_runs(root: str | os.PathLike[str]) -> Iterator[Run]:
    for d in find_run_dirs(root):
        yield load_run(d)


__all__ = [
    "BASELINE", "CONFIG_FILE", "GWR_ONLY", "METRICS_FILE", "METRIC_COLUMNS", "NOT_A_SETTING",
    "STATE_FILE", "SWEEP_META_FILE", "WRITTEN_BEFORE", "Run", "RunFolderError", "Setting", "env_slug",
    "find_run_dirs", "ignored_keys", "is_complete", "iter_runs", "last_timestep", "load_run",
    "read_json", "run_config", "setting_of", "signature",
]  # fmt: skip
