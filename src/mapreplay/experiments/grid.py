"""A sweep file, read and expanded into its trials (the format: :mod:`mapreplay.experiments.sweep`'s
docstring). Each trial's settings are checked as ``train`` will check them, before anything
runs."""

from __future__ import annotations

import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mapreplay.training.rundir import env_slug

DEFAULT_STORAGE = "sweeps"
MATCH_PREFIX = "match:"
MATCH_BYTES_PREFIX = "match-bytes:"
PER_SEED = "per-seed"
CAPACITY_PER_SEED = "capacity_per_seed"
CAPACITY_LABEL = "capacity_label"
# settings the sweep decides: where each run goes, how it runs
SWEEP_OWNED = ("seed", "runs_dir", "run_name")
_NAME = re.compile(r"^[A-Za-z0-9._-]+$")


# the memories a matched capacity may size: by node count (False) or by bytes (True)
MATCHED_MEMORIES = {False: ("fifo",), True: ("fifo", "reservoir")}
MAX_CAPACITY = 2**62  # a row memory's capacity is below it (row numbers are saved as int64)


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
    given_label: str | None = None  # capacity_per_seed: what the given capacities match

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
    """TrainConfig's settings (flat: the GWR-R ones are GWRParams's) and their defaults."""
    from mapreplay.training.config import flat_defaults

    return flat_defaults()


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


def _given_capacities(s: dict[str, Any], seeds: list[int], where: str) -> dict[int, int] | None:
    """``capacity_per_seed = [c0, c1, ...]``: one buffer capacity for each of the setting's seeds,
    in their order (popped from the setting). For buffers sized from runs that are no longer on
    disk (their final sizes written down, e.g. from a committed ``runs.csv``); ``match:`` reads
    them from the runs themselves."""
    if CAPACITY_PER_SEED not in s:
        return None
    value = s.pop(CAPACITY_PER_SEED)
    if "capacity" in s:
        raise SweepError(f"{where}: give capacity or capacity_per_seed, not both")
    if (
        not isinstance(value, list)
        or len(value) != len(seeds)
        or not all(isinstance(c, int) and not isinstance(c, bool) and 1 <= c < MAX_CAPACITY for c in value)
    ):
        raise SweepError(f"{where}: capacity_per_seed must list one positive integer for each of the "
                         f"seeds {seeds}, each below 2**62; got {value!r}")  # fmt: skip
    return dict(zip(seeds, value, strict=True))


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
    from mapreplay.training.config import default_sampling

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
        given = _given_capacities(s, s_seeds, f"{where}: {what}")
        given_label = s.pop(CAPACITY_LABEL, None)
        if given_label is not None and (given is None or not isinstance(given_label, str) or not given_label):
            raise SweepError(
                f"{where}: {what}: {CAPACITY_LABEL} names what capacity_per_seed matches "
                f"(a non-empty string, beside capacity_per_seed); got {given_label!r}"
            )
        check_keys(s, what, set())
        merged = {**base, **s}
        if given is not None:
            merged.pop("capacity", None)  # [base]'s, if any: the given ones replace it
            merged.setdefault("memory", "fifo")
            if merged["memory"] not in MATCHED_MEMORIES[True]:
                raise SweepError(
                    f"{where}: {what}: capacity_per_seed is for memory = 'fifo' or "
                    f"'reservoir'; got {merged['memory']!r}"
                )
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
            raise SweepError(f"{where}: {what}: env must be an environment id or a list of ids; got {envs!r}")
        if given is not None and len(env_list) != 1:
            raise SweepError(
                f"{where}: {what}: capacity_per_seed gives one capacity per seed of one "
                f"environment; env = {envs!r} names {len(env_list)}"
            )
        for env in env_list:
            for seed in s_seeds:
                cfg = {**fields, **merged, "env": env, "seed": seed, "progress": False,
                       "torch_threads": 1}  # fmt: skip
                if given is not None:
                    cfg["capacity"] = given[seed]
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
                label = (given_label or sname) if given is not None else None
                trials.append(Trial(sname, env, seed, cfg, run_dir, match, given_label=label))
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
            _check_sources(t, target, where)
    _check_labels(trials, where)
    return Sweep(name, results, trials, source, names)


def _check_sources(t: Trial, target: list[Trial], where: str) -> None:
    """A matched trial needs a run of its source setting in its environment (and of its seed,
    matched per seed): one that can never come would leave it waiting in every sweep."""
    assert t.match is not None
    capacity = f"{MATCH_BYTES_PREFIX if t.match.bytes else MATCH_PREFIX}{t.match.setting}"
    if t.match.per_seed and not t.match.bytes:
        capacity += f":{PER_SEED}"
    same_env = [u for u in target if u.env == t.env]
    if not same_env:
        envs = ", ".join(sorted({u.env for u in target}))
        raise SweepError(f"{where}: {t.setting}: capacity = {capacity!r} matches {t.match.setting}, "
                         f"which runs no {t.env} (only {envs}): give them the same env")  # fmt: skip
    if t.match.per_seed and not any(u.seed == t.seed for u in same_env):
        seeds = sorted(u.seed for u in same_env)
        raise SweepError(f"{where}: {t.setting}: capacity = {capacity!r} matches {t.match.setting} seed by "
                         f"seed, and it has no seed {t.seed} of {t.env} (its seeds: {seeds})")  # fmt: skip


def display_label(t: Trial, trials: list[Trial]) -> str | None:
    """The label ``plot`` gives a matched or given-capacity trial (``FIFO ≡ a_T = 0.92``, as
    :func:`~mapreplay.experiments.results.setting_of` makes it from its sweep.json), or None
    for a plain one."""
    from mapreplay.experiments.results import setting_of

    memory = "FIFO" if t.config["memory"] == "fifo" else str(t.config["memory"])
    if t.given_label is not None:
        return f"{memory} ≡ {t.given_label}"
    if t.match is None:
        return None
    src = next(u for u in trials if u.setting == t.match.setting and u.env == t.env)
    label = setting_of(src.config).label
    return f"{memory} ≡ {'bytes of ' if t.match.bytes else ''}{label}"


def _check_labels(trials: list[Trial], where: str) -> None:
    """A capacity_label that ``plot`` would show as another setting's label (another
    capacity_label, or a ``match:`` setting's) would be averaged with it into one row: refused.
    (Two ``match:`` settings of one source are told apart by plot, by their sweep setting.)"""
    seen: dict[tuple[str, str], Trial] = {}
    for t in trials:
        label = display_label(t, trials)
        if label is None:
            continue
        other = seen.setdefault((t.env, label), t)
        given = t.given_label is not None or other.given_label is not None
        if other.setting != t.setting and given:
            raise SweepError(f"{where}: settings {other.setting!r} and {t.setting!r} would both be plotted "
                             f"as {label!r} ({t.env}); give each its own {CAPACITY_LABEL}")  # fmt: skip


def _check_config(cfg: dict[str, Any], where: str) -> None:
    """A trial's whole configuration, checked as ``train`` will check it (all but the
    environment, which is made only when the trial runs): ``SweepError`` before anything runs."""
    from mapreplay.training.config import TrainConfig

    try:
        TrainConfig.from_dict(cfg).validate(check_env=False)
    except (TypeError, ValueError) as exc:
        raise SweepError(f"{where}: {exc}") from exc
