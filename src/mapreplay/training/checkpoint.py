"""Checkpoints of a training run: write one, read one back, and what ``state.json`` must say.

A checkpoint folder ``checkpoint-NNNNNNNNN/`` holds the agent with its optimisers and torch's
random state (``agent.pt``), the memory in its own file format (``memory.npz``), the current
episode (``episode.npz``: its first state's generator or seed is in ``loop.json``, with the
actions taken since) and the loop's position, its random states and the rows logged so far
(``loop.json``, written last). It is written as ``.checkpoint-NNNNNNNNN.tmp`` and renamed into
place; then ``state.json`` names it; then the previous one is deleted.

A checkpoint restores the training environment without pickling it: it keeps the state of the
environment's generator from before the episode's reset and the actions taken since, and replays
them (MuJoCo is deterministic), then checks that the observation is the one saved.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np

from mapreplay.envs.switching import restore_steps
from mapreplay.memory.base import rng_from_json, rng_state_json
from mapreplay.training import failures, rundir
from mapreplay.training.rundir import (
    CONFIG_FILE,
    STATE_FILE,
    SUMMARY_FILE,
    TIME_KEYS,
    metrics_rows_logged,
    state_problem,
)

# the training run (mapreplay.training.loop's) is passed in: this module sits below the loop
TrainingRun = Any

CHECKPOINT_NAME = re.compile(r"^checkpoint-\d{9}$")
CHECKPOINT_FILES = ("agent.pt", "memory.npz", "episode.npz", "loop.json")


def rng_state(gen: np.random.Generator) -> dict[str, Any]:
    """A generator's state as a JSON object (the memories' codec, :mod:`mapreplay.memory.base`)."""
    state: dict[str, Any] = json.loads(rng_state_json(gen))
    return state


def rng_from_state(state: Any) -> np.random.Generator:
    """The generator :func:`rng_state` described; ``ValueError`` unless it is one."""
    return rng_from_json(json.dumps(state))


def read_state(run_dir: Path) -> dict[str, Any]:
    """``state.json`` of the run being resumed, checked: ``ValueError`` (one line: the file,
    what is wrong, how to recover) when it is missing, damaged or names no checkpoint folder.
    Nothing is written either way."""
    path = run_dir / STATE_FILE
    if not path.exists():
        if _nothing_to_lose(run_dir):  # died between config.json and state.json: start again
            return {"status": "running", "checkpoint": None}
        raise ValueError(
            f"{str(path)!r} is missing, so where the run stands is unknown; "
            f"nothing was changed; {_recovery_hint(run_dir)}"
        )
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(
            f"{str(path)!r} is damaged ({_first_line(exc)}); nothing was changed; {_recovery_hint(run_dir)}"
        ) from exc
    problem = state_problem(data, CHECKPOINT_NAME)
    if problem is not None:
        raise ValueError(
            f"{str(path)!r} is damaged ({problem}); nothing was changed; {_recovery_hint(run_dir)}"
        )
    return data


def _nothing_to_lose(run_dir: Path) -> bool:
    """No evaluation logged, no checkpoint, no final files: starting again loses nothing."""
    if (run_dir / SUMMARY_FILE).exists() or list(run_dir.glob("checkpoint-*")):
        return False
    if list(run_dir.glob(".checkpoint-*.tmp")):
        return False
    logged = metrics_rows_logged(run_dir)
    return logged is not None and logged == 0  # the header at most


def _recovery_hint(run_dir: Path) -> str:
    """How to get the run going again, for a message about a missing or damaged state.json."""
    path = run_dir / STATE_FILE
    summary = run_dir / SUMMARY_FILE
    if summary.exists():
        return (
            f"{SUMMARY_FILE} is there, so the run probably finished: if it did, write "
            f'{{"status": "finished", "checkpoint": null}} into {str(path)!r}'
        )
    found = _complete_checkpoints(run_dir)
    if found:
        return (
            f"to continue from its newest complete checkpoint, {found[-1]}, write "
            f'{{"status": "interrupted", "checkpoint": "{found[-1]}"}} into {str(path)!r}'
        )
    copies = _complete_checkpoints(run_dir, temporary=True)
    if copies:  # what a kill in the middle of a checkpoint's rename leaves
        name = copies[-1][1:-4]
        return (
            f"its newest complete checkpoint is the temporary copy {copies[-1]}: to continue "
            f'from it, write {{"status": "interrupted", "checkpoint": "{name}"}} into '
            f"{str(path)!r}"
        )
    return "it holds no complete checkpoint to continue from: start the run again in another folder"


def write_state(run: TrainingRun, status: str, checkpoint: str | None) -> None:
    """``state.json``: ``status``, and the checkpoint it names (remembered as the run's)."""
    rundir.write_state(run.run_dir, status, checkpoint, run.t)
    run.checkpoint_name = checkpoint


def save(run: TrainingRun, status: str = "running") -> None:
    """Write a complete checkpoint folder, then point ``state.json`` at it (the atomic
    step), then delete the previous one: a crash at any moment leaves one good checkpoint,
    and the one ``state.json`` names is never deleted before another has taken its place."""
    name = f"checkpoint-{run.t:09d}"
    final = run.run_dir / name
    if name == run.checkpoint_name and final.is_dir():
        # this step is saved already (a SIGTERM at a checkpoint step): only the status changes
        write_state(run, status, name)
        return
    tmp, old = run.run_dir / f".{name}.tmp", run.checkpoint_name
    with failures.writing(run, f"the checkpoint of step {run.t:,}", cleanup=tmp) as file:  # a full disk
        shutil.rmtree(tmp, ignore_errors=True)
        file(tmp).mkdir()
        _write_files(run, tmp, file)
        if final.exists():  # a leftover of a crash after its rename: state.json never named it
            shutil.rmtree(final)
        os.replace(tmp, final)  # the whole folder at once
        rundir.sync_dir(run.run_dir)
        file(run.run_dir / STATE_FILE)
        write_state(run, status, name)  # (fails: the previous checkpoint stays the run's)
    if old and old != name:
        shutil.rmtree(run.run_dir / old, ignore_errors=True)


def _write_files(run: TrainingRun, tmp: Path, file: Any) -> None:
    """The checkpoint's files, into ``tmp``: ``file(path)`` names each before it is written."""
    import torch

    agent = {"agent": run.agent.state_dict(), "torch_rng": torch.get_rng_state()}
    torch.save(agent, file(tmp / "agent.pt"))
    run.memory.save(file(tmp / "memory.npz"))
    np.savez(
        file(tmp / "episode.npz"),
        state=np.asarray(run.state),
        actions=np.asarray(run.episode_actions, run.act_dtype).reshape(-1, run.action_dim),
    )
    np_global = np.random.get_state(legacy=False)  # noqa: NPY002
    loop = {
        "config": run.cfg.to_dict(),  # what it was written under: a resume must run the same
        "timestep": run.t,
        "episode_num": run.episode_num,
        "episode_timesteps": run.episode_timesteps,
        "episode_return": run.episode_return,
        "episode_start": run.episode_start,
        "action_space_rng": rng_state(run.env.action_space.np_random),
        "noise_rng": rng_state(run.noise_rng),
        "numpy_global_rng": np_global,
        "rows": run.rows,
        "timer": run.timer.totals,
        "wall_s": run.wall(),
        "last_eval": run.last_eval,
    }
    file(tmp / "loop.json").write_text(json.dumps(loop, default=_json_default))  # the last file
    for f in tmp.iterdir():
        with open(file(f), "rb") as fh:
            os.fsync(fh.fileno())


def load(run: TrainingRun, name: str) -> None:
    """Continue from checkpoint ``name`` (what ``state.json`` names) or, when a kill left
    only that, from its complete temporary copy ``.name.tmp`` (renamed into place once it
    has loaded). Every file is read and checked before the run folder is written to:
    ``ValueError`` naming the file otherwise, and nothing changed."""
    import torch

    final, tmp = run.run_dir / name, run.run_dir / f".{name}.tmp"
    path = final if final.is_dir() else tmp
    if not path.is_dir() or any(not (path / f).is_file() for f in CHECKPOINT_FILES):
        missing = [f for f in CHECKPOINT_FILES if not (path / f).is_file()]
        what = (
            f"{str(final)!r}, which state.json names, is missing"
            if path == tmp
            else f"{str(final)!r} is incomplete"
        )
        if path == tmp and tmp.is_dir():
            what += f", and its temporary copy {tmp.name} lacks {', '.join(missing)}"
        elif path == final:
            what += f" (no {', '.join(missing)})"
        raise ValueError(
            f"{what}; the run cannot continue from it (nothing was changed): "
            "restore it, or start the run again in another folder"
        )

    def damaged(file: str, exc: BaseException | str) -> ValueError:
        why = exc if isinstance(exc, str) else _first_line(exc)
        return ValueError(
            f"{str(path / file)!r} is damaged or not from this run ({why}); the "
            "run cannot continue from it (nothing was changed): restore it, or "
            "start the run again in another folder"
        )

    try:
        loop = json.loads((path / "loop.json").read_text())
        _check_loop(loop, run.columns)
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise damaged("loop.json", exc) from exc
    step = int(name.split("-")[1])
    if loop["timestep"] != step:
        raise damaged("loop.json", f"timestep {loop['timestep']} in a checkpoint of step {step}")
    if step > run.cfg.max_timesteps:
        raise ValueError(
            f"{str(path)!r} is at step {step}, past max_timesteps = {run.cfg.max_timesteps} in "
            f"{str(run.run_dir / CONFIG_FILE)!r}; the run cannot end there (nothing was changed): "
            f"set max_timesteps to {step} or more"
        )
    changed = rundir.settings_diff(loop.get("config"), run.cfg.to_dict())  # (recorded since 0.2)
    if changed:
        raise ValueError(f"{str(run.run_dir / CONFIG_FILE)!r} differs from the settings {name} was written "
                         f"under ({changed}); the run cannot continue with them (nothing was changed): "
                         "restore them, or start a new run")  # fmt: skip
    try:
        saved = torch.load(path / "agent.pt", weights_only=True)
        run.agent.load_state_dict(saved["agent"])
        torch.set_rng_state(saved["torch_rng"])
    except Exception as exc:  # noqa: BLE001 - a damaged pickle raises nearly anything
        raise damaged("agent.pt", exc) from exc
    try:
        memory = cast(Any, type(run.memory)).load(path / "memory.npz")
    except (OSError, ValueError) as exc:
        raise damaged("memory.npz", exc) from exc
    if (memory.state_dim, memory.action_dim) != (run.state_dim, run.action_dim):
        raise damaged(
            "memory.npz",
            f"a memory of {memory.state_dim}-d states and "
            f"{memory.action_dim}-d actions; {run.cfg.env} has {run.state_dim} and "
            f"{run.action_dim}",
        )
    try:
        with np.load(path / "episode.npz") as ep:
            state = np.asarray(ep["state"])
            actions = np.asarray(ep["actions"], run.act_dtype)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise damaged("episode.npz", exc) from exc
    if (
        state.shape != (run.state_dim,)
        or actions.ndim != 2
        or actions.shape != (loop["episode_timesteps"], run.action_dim)
    ):
        raise damaged(
            "episode.npz",
            f"state {state.shape} and actions {actions.shape}, "
            f"expected ({run.state_dim},) and "
            f"({loop['episode_timesteps']}, {run.action_dim})",
        )

    # the training environment: the episode's reset, then its actions again (a task-switching
    # one first gets back the steps it had taken when the episode began, which decide its task)
    restore_steps(run.env, int(loop["timestep"]) - int(loop["episode_timesteps"]))
    start = loop["episode_start"]
    try:
        if "seed" in start:
            obs, _ = run.env.reset(seed=start["seed"])
        else:
            run.env.reset(seed=run.cfg.seed)  # any seed: the generator is replaced next
            run.env.unwrapped.np_random = rng_from_state(start["rng"])
            obs, _ = run.env.reset()
        for action in actions:
            obs, *_ = run.env.step(action)
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise damaged("loop.json", f"episode_start: {_first_line(exc)}") from exc
    if not np.array_equal(np.asarray(obs), state):
        raise ValueError(
            f"{str(path)!r}: replaying the episode did not reproduce the saved state "
            f"({run.cfg.env} is not deterministic here, or the checkpoint is from another run)"
        )
    try:
        run.env.action_space.np_random.bit_generator.state = loop["action_space_rng"]
        noise_rng = rng_from_state(loop["noise_rng"])
        np.random.set_state(loop["numpy_global_rng"])  # noqa: NPY002
    except (AttributeError, KeyError, TypeError, ValueError) as exc:
        raise damaged("loop.json", f"random state: {_first_line(exc)}") from exc
    run.memory = memory
    run.state = obs
    run.episode_actions = list(actions)
    run.noise_rng = noise_rng
    run.t = step
    run.episode_num = loop["episode_num"]
    run.episode_timesteps = loop["episode_timesteps"]
    run.episode_return = float(loop["episode_return"])
    run.episode_start = start
    run.rows = loop["rows"]
    run.timer.totals = dict.fromkeys(TIME_KEYS, 0.0) | loop["timer"]
    run.wall_before = float(loop["wall_s"])
    run.last_eval = float(loop["last_eval"])
    if path == tmp:  # recovered: the complete copy takes the name state.json gives it
        os.replace(tmp, final)
    # drop the rows written after the checkpoint: they come again
    rundir.write_metrics(run.run_dir, run.columns, run.rows)
    write_state(run, "running", name)


def _first_line(exc: BaseException, limit: int = 160) -> str:
    """An exception as one short line (torch's and pickle's messages run over many lines); its
    type named unless it is a ``ValueError``, whose messages here say what was wrong."""
    text = " ".join(ln.strip() for ln in str(exc).splitlines() if ln.strip())
    if not isinstance(exc, ValueError) or not text:
        text = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _is_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_num(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _check_loop(loop: Any, columns: Sequence[str]) -> None:
    """``ValueError`` naming the first entry of a checkpoint's ``loop.json`` that is missing or
    of the wrong type (checked before anything of it is used). Its rows must hold the run's own
    ``metrics.csv`` columns (``columns``): a run started before a column existed has none of it."""
    if not isinstance(loop, dict):
        raise ValueError(f"expected a JSON object, got {type(loop).__name__}")
    kinds: dict[str, tuple[Any, str]] = {
        "timestep": (_is_int, "an integer"),
        "episode_num": (_is_int, "an integer"),
        "episode_timesteps": (_is_int, "an integer"),
        "episode_return": (_is_num, "a number"),
        "episode_start": (
            lambda x: isinstance(x, dict) and ("seed" in x or "rng" in x),
            "an object with seed or rng",
        ),
        "action_space_rng": (lambda x: isinstance(x, dict), "an object"),
        "noise_rng": (lambda x: isinstance(x, dict), "an object"),
        "numpy_global_rng": (lambda x: isinstance(x, dict), "an object"),
        "rows": (lambda x: isinstance(x, list), "a list"),
        "timer": (lambda x: isinstance(x, dict), "an object"),
        "wall_s": (_is_num, "a number"),
        "last_eval": (_is_num, "a number"),
    }
    for key, (ok, what) in kinds.items():
        if key not in loop:
            raise ValueError(f"no {key!r}")
        if not ok(loop[key]):
            raise ValueError(f"{key!r} must be {what}; got {_short(loop[key])}")
    if loop["timestep"] < 0 or loop["episode_timesteps"] < 0 or loop["episode_num"] < 0:
        raise ValueError("timestep, episode_num and episode_timesteps must be >= 0")
    for i, row in enumerate(loop["rows"]):
        if not isinstance(row, dict):
            raise ValueError(f"'rows'[{i}] must be an object; got {_short(row)}")
        for col in columns:
            if not _is_num(row.get(col)):
                raise ValueError(f"'rows'[{i}][{col!r}] must be a number; got {_short(row.get(col))}")
    for key in TIME_KEYS:
        if not _is_num(loop["timer"].get(key)):
            raise ValueError(f"'timer'[{key!r}] must be a number; got {_short(loop['timer'].get(key))}")


def _complete_checkpoints(run_dir: Path, temporary: bool = False) -> list[str]:
    """The checkpoint folders of ``run_dir`` that hold every file, oldest first (``temporary``:
    the ``.checkpoint-NNNNNNNNN.tmp`` copies instead)."""
    pattern = ".checkpoint-*.tmp" if temporary else "checkpoint-*"
    return sorted(
        p.name
        for p in run_dir.glob(pattern)
        if CHECKPOINT_NAME.match(p.name[1:-4] if temporary else p.name)
        and all((p / f).is_file() for f in CHECKPOINT_FILES)
    )


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot store {type(obj).__name__} in a checkpoint")
