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
``{storage}/{results}/{setting}/{env}__{memory}__{seed}``, written by :func:`mapreplay.training.loop.train`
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

Given capacities: ``capacity_per_seed = [c0, c1, ...]`` (one per seed of the setting, in order; one
environment) with ``capacity_label = "a_T = 0.92"`` sizes a FIFO or reservoir from sizes written
down, for runs that are no longer on disk; ``plot`` labels it ``FIFO ≡ a_T = 0.92`` as a matched
one. The setting runs in the first phase.

Ray: one CPU and one torch thread per trial. Locally ``ray.init(num_cpus=N)`` starts a Ray of its
own, with a short temp dir of its own (``$TMPDIR/mr-<hash>``, or ``/tmp/mr-<hash>`` where that
path is too long: Ray's sockets live there and their
paths may not exceed 107 characters), so a sweep never joins or disturbs another Ray on the
machine. ``--address auto`` (or ``ray://…``, ``host:port``) runs on an existing cluster; then
``--storage`` must be a folder every node sees (NFS). ``--local`` runs without Ray.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mapreplay.experiments.grid import (
    DEFAULT_STORAGE,
    MATCH_BYTES_PREFIX,
    MATCH_PREFIX,
    MATCHED_MEMORIES,
    PER_SEED,
    SWEEP_OWNED,
    Match,
    Sweep,
    SweepError,
    Trial,
    build_sweep,
    load_sweep,
)
from mapreplay.experiments.local_backend import LocalBackend, Outcome
from mapreplay.experiments.ray_backend import MAX_RAY_TEMP_LEN, RayBackend, ray_temp_dir
from mapreplay.experiments.results import is_complete, load_run, setting_of
from mapreplay.experiments.trial import DEFAULT_RUNNER, execute_trial, run_train, trial_payload
from mapreplay.training.rundir import (
    CONFIG_FILE,
    changes_results,
    last_timestep,
    read_json_file,
    run_config,
    state_of,
)

__all__ = [
    "DEFAULT_RUNNER", "DEFAULT_STORAGE", "MATCHED_MEMORIES", "MATCH_BYTES_PREFIX", "MATCH_PREFIX",
    "MAX_RAY_TEMP_LEN", "PER_SEED", "SWEEP_OWNED", "LocalBackend", "Match", "Outcome", "RayBackend",
    "Sweep", "SweepError", "SweepReport", "Trial", "build_sweep", "capacity_note", "check_same_config",
    "execute_trial", "load_sweep", "ray_temp_dir", "resolve_matches", "run_sweep", "run_train",
    "trial_meta", "trial_payload",
]  # fmt: skip


# ---------------------------------------------------------------------------------------------
# state of the trials


def final_memory(run_dir: Path, column: str = "memory_size") -> int:
    """The last ``memory_size`` (or ``memory_bytes``) a finished source run logged;
    :class:`SweepError` naming the file when it cannot be read or holds no row."""
    what = "size" if column == "memory_size" else "bytes"
    try:
        rows = load_run(run_dir, keep=("timestep", column)).rows
    except ValueError as exc:  # RunFolderError: a damaged config.json or metrics.csv
        raise SweepError(f"cannot read the final memory {what} of {run_dir}: {exc}") from exc
    if not rows:
        raise SweepError(f"{run_dir / 'metrics.csv'}: no rows, so no final memory {what} to match")
    value = rows[-1][column]
    if not (value == value and 0 <= value < 2**62):
        raise SweepError(f"{run_dir / 'metrics.csv'}: its last {column} is {value}, not a memory {what}")
    return int(value)


def final_memory_size(run_dir: Path) -> int:
    return final_memory(run_dir, "memory_size")


def final_memory_bytes(run_dir: Path) -> int:
    return final_memory(run_dir, "memory_bytes")


def bytes_capacity(memory: str, env: str, nbytes: int) -> int:
    """The capacity of a ``memory`` ("fifo" or "reservoir") of ``env``'s shapes that holds as many
    bytes as it can, full, without passing ``nbytes``."""
    from mapreplay.memory import FIFOReplay, ReservoirReplay
    from mapreplay.training.config import env_spaces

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
    elif t.given_label is not None:  # capacity_per_seed: one setting, whatever each seed's capacity
        meta["match"] = {"label": t.given_label, "per_seed": True, "capacity": t.config["capacity"],
                         "given": True}  # fmt: skip
    return meta


def check_same_config(t: Trial) -> None:
    """A finished run in the trial's folder must have been run with the trial's settings: a
    changed sweep file (or two sweeps sharing ``results`` but not their meaning) is an error, not
    a silent reuse; a ``config.json`` that cannot be read is one too (naming it)."""
    try:
        saved = run_config(read_json_file(t.run_dir / CONFIG_FILE))
    except ValueError as exc:  # RunFolderError: damaged JSON, not an object
        raise SweepError(f"{t.id} is finished, but {exc}; repair or remove {t.run_dir}") from exc
    diff = [  # what changes results (mapreplay.training.rundir.changes_results); a matched capacity aside
        k
        for k, v in t.config.items()
        if changes_results(k, t.config)
        and k in saved
        and not (k == "capacity" and t.match is not None)
        and saved[k] != v
    ]
    if diff:
        raise SweepError(
            f"{t.run_dir} holds a finished run with other settings "
            f"({', '.join(f'{k}: {saved[k]!r} there, {t.config[k]!r} here' for k in diff)}); "
            "give this sweep another `results` folder or --storage"
        )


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
    ckpt = state_of(run_dir).get("checkpoint")
    if ckpt:
        return f"continues from {ckpt}"
    try:
        logged = last_timestep(run_dir)
    except ValueError as exc:  # RunFolderError: a metrics.csv train will rewrite
        return f"starts again: no checkpoint ({exc})"
    return f"starts again: no checkpoint (had logged step {logged})"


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
