"""Algorithm 1 of the paper: train an agent on a Gymnasium task from a replay memory, evaluate it,
and keep everything in one run folder that survives a crash (checkpoints) and a Ctrl-C.

The run folder ``{runs_dir}/{env}__{memory}__{seed}__{time}/`` holds

- ``config.json``   every setting, the package version, library versions, the machine;
- ``metrics.csv``   one row per evaluation (step 0, every ``eval_freq`` steps, the last step):
  ``timestep, eval_return_mean, eval_return_std, memory_size, memory_bytes, wall_s, steps_per_s``
  then the time split ``env_s, act_s, update_s, mem_add_s, mem_sample_s, eval_s`` (cumulative
  seconds), then ``batch_diversity`` (:mod:`mapreplay.diversity`; NaN while the memory holds
  no transition); on a task-switching environment (:mod:`mapreplay.envs`) also
  ``eval_return_task_a, eval_return_task_b``, each task evaluated on an environment of its own
  with its task fixed, ``eval_return_mean`` and ``_std`` being the training environment's current
  task's; the wall-clock columns are the only ones that differ between two runs of one seed;
- ``state.json``    ``running`` / ``interrupted`` / ``finished``, and the current checkpoint;
- ``checkpoint-NNNNNNNNN/`` the latest checkpoint (agent + optimisers + torch RNG, the memory
  in its own file format, the loop's position, RNG states and the current episode);
- at the end ``agent.pt`` (networks and optimisers), ``memory.npz`` and ``summary.json``;
- on a task-switching environment, ``memory_at_switch.npz``: the memory at the first evaluation
  of task B (what it kept of task A, for ``mapreplay show``);
- ``.lock``         held while a process trains the folder (:mod:`mapreplay.runlock`): a second
  process on the same folder stops with :class:`~mapreplay.runlock.RunLockedError`.

SIGTERM (a cluster scheduler's, or a sweep being stopped) is handled like a first Ctrl-C.

A checkpoint restores the training environment without pickling it: it keeps the state of the
environment's generator from before the episode's reset and the actions taken since, and replays
them (MuJoCo is deterministic), then checks that the observation is the one saved.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import platform
import re
import shutil
import signal
import sys
import tempfile
import threading
import time
import zipfile
from collections.abc import Callable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from mapreplay._files import naming_target, new_file_mode
from mapreplay.config import NON_RESULT_KEYS, TrainConfig, check_spaces, make_memory
from mapreplay.diversity import batch_diversity
from mapreplay.envs.switching import TASKS, current_task, is_task_switching, restore_steps
from mapreplay.results import env_slug
from mapreplay.runlock import LOCK_FILE, RunLockedError, run_lock
from mapreplay.tensorboard_log import tensorboard_log
from mapreplay.threads import limit_threads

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

STATE_FILE = "state.json"
CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
SUMMARY_FILE = "summary.json"
STATUSES = ("running", "interrupted", "finished")
CHECKPOINT_NAME = re.compile(r"^checkpoint-\d{9}$")
CHECKPOINT_FILES = ("agent.pt", "memory.npz", "episode.npz", "loop.json")
SWITCH_MEMORY_FILE = "memory_at_switch.npz"


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during training: a checkpoint was saved in ``run_dir`` before this was raised."""

    def __init__(self, run_dir: Path, timestep: int):
        super().__init__(f"interrupted at step {timestep}; checkpoint saved in {run_dir}")
        self.run_dir, self.timestep = run_dir, timestep

    def __reduce__(self) -> tuple[Any, ...]:  # so that it crosses a process boundary intact
        return (type(self), (self.run_dir, self.timestep))


# ------------------------------------------------------------------------------------------------
# public API


def train(cfg: TrainConfig, run_dir: str | os.PathLike[str] | None = None) -> Path:
    """Run ``cfg`` (Algorithm 1) and return the run folder. With ``run_dir`` naming a folder that
    holds a run, continue it from its checkpoint (its own ``config.json`` decides; ``cfg`` must
    agree with it on every setting that changes results); a finished run is returned as is."""
    cfg.validate(check_env=False)
    if run_dir is not None and (Path(run_dir) / CONFIG_FILE).exists():
        saved = load_config(run_dir)
        diff = [
            k for k in cfg.to_dict()
            if k not in NON_RESULT_KEYS and getattr(cfg, k) != getattr(saved, k)
        ]
        if diff:
            raise ValueError(
                f"{run_dir} was run with other settings ({', '.join(diff)}); "
                "resume it with resume(run_dir) or pass its own config"
            )
        saved.progress = cfg.progress
        return _Run(saved, Path(run_dir), resume=True).run()
    cfg.validate(check_env=True)
    return _Run(cfg, _new_run_dir(cfg, run_dir), resume=False).run()


def resume(
    run_dir: str | os.PathLike[str],
    progress: bool | None = None,
    log: Callable[[str], None] | None = None,
) -> Path:
    """Continue the run in ``run_dir`` from its latest checkpoint (from the start when it has
    none); ``ValueError`` (one line, naming the file) when ``run_dir`` is not a run folder or its
    ``state.json`` or checkpoint is missing or damaged, and then nothing in it has changed.
    ``log`` is called with one line saying where the run continues from, once that is known."""
    cfg = load_config(run_dir)
    if progress is not None:
        cfg.progress = progress
    return _Run(cfg, Path(run_dir), resume=True, log=log).run()


def load_config(run_dir: str | os.PathLike[str]) -> TrainConfig:
    """The :class:`TrainConfig` a run folder was started with."""
    path = Path(run_dir) / CONFIG_FILE
    if not Path(run_dir).is_dir():
        raise ValueError(f"{str(run_dir)!r} is not a run folder (no such directory)")
    if not path.is_file():
        raise ValueError(f"{str(run_dir)!r} is not a mapreplay run folder (no {CONFIG_FILE})")
    try:
        data = json.loads(path.read_text())
        return TrainConfig.from_dict(data["config"]).validate(check_env=False)
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{str(path)!r} is not a valid run config ({exc})") from exc


def read_metrics(run_dir: str | os.PathLike[str]) -> list[dict[str, float]]:
    """The rows of a run's ``metrics.csv`` as floats."""
    with open(Path(run_dir) / METRICS_FILE, newline="") as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]


# ------------------------------------------------------------------------------------------------
# the run


def make_agent(cfg: TrainConfig, state_dim: int, action_dim: int, low: Any, high: Any) -> Any:
    """The learner ``cfg.agent`` names: the paper's DDPG, or an SB3 learner (``sb3-*``)."""
    if cfg.agent == "ddpg":
        from mapreplay.agents import DDPG

        return DDPG(
            state_dim,
            action_dim,
            low,
            high,
            discount=cfg.discount,
            tau=cfg.tau,
            actor_lr=cfg.actor_lr,
            critic_lr=cfg.critic_lr,
            critic_weight_decay=cfg.critic_weight_decay,
        )
    if cfg.agent.startswith("sb3-"):  # SB3's learner in this loop, memory and run folder
        from mapreplay.integrations.sb3_agent import SB3Agent

        return SB3Agent(cfg.agent, state_dim, action_dim, low, high, seed=cfg.seed,
                        discount=cfg.discount, tau=cfg.tau)
    raise ValueError(f"agent {cfg.agent!r} is not available")


def _new_run_dir(cfg: TrainConfig, run_dir: str | os.PathLike[str] | None) -> Path:
    if run_dir is not None:
        path = Path(run_dir)
        path.mkdir(parents=True, exist_ok=True)
        return path
    name = cfg.run_name or f"{env_slug(cfg.env)}__{cfg.memory}__{cfg.seed}__{int(time.time())}"
    base = Path(cfg.runs_dir)
    base.mkdir(parents=True, exist_ok=True)
    for i in range(1000):  # two runs started in the same second: -1, -2, ...
        path = base / (name if i == 0 else f"{name}-{i}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            if cfg.run_name is not None and all(p.name == LOCK_FILE for p in path.iterdir()):
                return path  # an empty folder named on purpose (or one a failed start left)
    raise ValueError(f"cannot create a run folder for {name!r} in {str(base)!r}")


def _versions() -> dict[str, str]:
    from importlib import metadata

    out = {"python": platform.python_version()}
    for pkg in ("mapreplay", "numpy", "torch", "gymnasium", "mujoco", "tyro", "tqdm"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


def _write_json(path: Path, data: Any) -> None:
    """Atomically: a temporary file in the same folder, then a rename. The file gets the mode
    the umask gives any new file; an ``OSError`` names ``path``, not the temporary file."""
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w") as fh:
            if hasattr(os, "fchmod"):  # mkstemp's 0o600 otherwise
                os.fchmod(fh.fileno(), new_file_mode())
            json.dump(data, fh, indent=2)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        if tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        if isinstance(exc, OSError) and naming_target(exc, path) is not exc:
            raise naming_target(exc, path) from exc
        raise


def _bitgen_state(gen: np.random.Generator) -> dict[str, Any]:
    return dict(gen.bit_generator.state)


def _generator_from(state: dict[str, Any]) -> np.random.Generator:
    bit_gen = getattr(np.random, state["bit_generator"])()
    bit_gen.state = state
    return np.random.Generator(bit_gen)


class _Timer:
    """Cumulative seconds per named part of the loop."""

    def __init__(self, totals: dict[str, float] | None = None):
        self.totals = dict.fromkeys(TIME_KEYS, 0.0) | (totals or {})

    @contextlib.contextmanager
    def __call__(self, key: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.totals[key] += time.perf_counter() - t0


class _StopFlag:
    """First Ctrl-C (SIGINT) or SIGTERM (a scheduler's, a sweep's): finish the current step,
    checkpoint, stop. A second Ctrl-C stops at once; a second SIGTERM changes nothing (a sweep
    passes one on to workers that the terminal's Ctrl-C already reached)."""

    def __init__(self) -> None:
        self.set = False
        self._old: dict[int, Any] = {}

    def __enter__(self) -> _StopFlag:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.set:
            if signum == signal.SIGINT:
                raise KeyboardInterrupt
            return
        self.set = True
        what = "Ctrl-C" if signum == signal.SIGINT else "SIGTERM"
        print(f"\nmapreplay: {what}: saving a checkpoint (Ctrl-C again to stop at once)",
              file=sys.stderr, flush=True)

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


class _Run:
    def __init__(self, cfg: TrainConfig, run_dir: Path, resume: bool,
                 log: Callable[[str], None] | None = None):
        self.cfg, self.run_dir, self.resume = cfg, run_dir, resume
        self.log = log or (lambda msg: None)

    # -------------------------------------------------------------------------------- set-up

    def _setup(self) -> None:
        import gymnasium as gym
        import torch

        cfg = self.cfg
        limit_threads(cfg.torch_threads)  # torch and numpy's BLAS (the GWR-R search) alike
        torch.manual_seed(cfg.seed)
        np.random.seed(cfg.seed)  # noqa: NPY002 (for library code that still draws from it)
        if cfg.switch_at is None:
            self.env = gym.make(cfg.env)
        else:  # a task-switching env (TrainConfig.validate checked)
            self.env = gym.make(cfg.env, switch_at=cfg.switch_at)
        # a task-switching env is evaluated on each task, on envs whose task is fixed (one that
        # counted its own steps would switch by itself)
        self.task_envs = {t: gym.make(cfg.env, task=t) for t in TASKS} if is_task_switching(self.env) else {}
        self.eval_env = self.task_envs["a"] if self.task_envs else gym.make(cfg.env)
        self.columns = self._metrics_columns()
        self.state_dim, self.action_dim = check_spaces(
            cfg.env, self.env.observation_space, self.env.action_space
        )
        space: Any = self.env.action_space
        self.low, self.high = space.low, space.high
        self.act_dtype = space.dtype
        self.noise_std = cfg.expl_noise * (self.high - self.low) / 2  # = expl_noise * max_action
        self.env.action_space.seed(cfg.seed)
        self.agent = make_agent(cfg, self.state_dim, self.action_dim, self.low, self.high)
        self.memory = make_memory(cfg, self.state_dim, self.action_dim)
        self.noise_rng = np.random.default_rng([cfg.seed, 1])  # exploration noise only

        # loop position and the current episode
        self.t = 0
        self.episode_num = 0
        self.episode_timesteps = 0
        self.episode_return = 0.0
        self.episode_start: dict[str, Any] = {"seed": cfg.seed}
        self.episode_actions: list[np.ndarray] = []
        self.rows: list[dict[str, float]] = []
        self.wall_before = 0.0  # seconds spent in earlier sessions of this run
        self.timer = _Timer()
        self.last_eval = math.nan
        self.checkpoint_name: str | None = None  # the checkpoint state.json names

    def _fresh_start(self) -> None:
        self.state, _ = self.env.reset(seed=self.cfg.seed)
        cfg = self.cfg
        config = {
            "config": cfg.to_dict(),
            "mapreplay_version": _versions()["mapreplay"],
            "versions": _versions(),
            "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
            "fused_adam": bool(getattr(self.agent, "fused", False)),
            "torch_threads": cfg.torch_threads,
            "started": datetime.now(UTC).isoformat(timespec="seconds"),
            "command": sys.argv,
            "metrics_columns": list(self.columns),
            "wall_clock_columns": list(WALL_CLOCK_COLUMNS),
        }
        _write_json(self.run_dir / CONFIG_FILE, config)
        self._write_metrics()
        self._write_state("running", None)

    # ------------------------------------------------------------------------------ the loop

    def run(self) -> Path:
        with run_lock(self.run_dir):  # one process per run folder, or their rows interleave
            return self._run_locked()

    def _run_locked(self) -> Path:
        if not self.resume and (self.run_dir / CONFIG_FILE).exists():
            raise RunLockedError(  # another process started a run here since train() looked
                f"{str(self.run_dir)!r} already holds a run; continue it with resume()"
            )
        self._setup()
        try:
            if self.resume:
                status = self._read_state()
                if status["status"] == "finished":  # returned as it is (the caller says so)
                    return self.run_dir
                ckpt = status.get("checkpoint")
                if ckpt:
                    self._load_checkpoint(ckpt)
                    self.log(f"resuming {self.run_dir} from {ckpt} (step {self.t})")
                else:  # crashed before its first checkpoint: start again
                    self._fresh_start()
                    self.log(f"resuming {self.run_dir} from the start (it has no checkpoint)")
            else:
                self._fresh_start()
            with tensorboard_log(self.cfg.tensorboard, self.run_dir, self.columns,
                                 self.rows if self.resume else None) as self.tb:
                self._loop()
        finally:
            self.env.close()
            self.eval_env.close()
            for env in self.task_envs.values():
                if env is not self.eval_env:
                    env.close()
        return self.run_dir

    def _loop(self) -> None:
        from tqdm import tqdm

        cfg, env, agent, memory, timer = self.cfg, self.env, self.agent, self.memory, self.timer
        session_start = time.perf_counter()
        self.wall = lambda: self.wall_before + time.perf_counter() - session_start
        if not self.rows:  # evaluation at step 0 (Algorithm 1 / Fujimoto's main.py)
            self._evaluate()
        bar = tqdm(
            total=cfg.max_timesteps,
            initial=self.t,
            desc=f"{cfg.env} {cfg.memory}",
            unit="step",
            disable=not cfg.progress,
            dynamic_ncols=True,
            mininterval=0.5,
        )
        self._postfix(bar)
        with _StopFlag() as stop, bar:
            while self.t < cfg.max_timesteps:
                t = self.t
                # Algorithm 1 lines 3-7: random actions for the start steps, then the policy
                # with Gaussian noise (std expl_noise * max_action), clipped to the bounds
                if t < cfg.start_timesteps:
                    action = env.action_space.sample()
                elif getattr(agent, "samples_actions", False):  # SAC explores with its own policy
                    with timer("act_s"):
                        action = agent.select_action(self.state, deterministic=False)
                else:
                    with timer("act_s"):
                        action = agent.select_action(self.state)
                    noise = self.noise_rng.normal(0.0, self.noise_std)
                    action = np.clip(action + noise, self.low, self.high)
                action = np.asarray(action, dtype=self.act_dtype)
                with timer("env_s"):  # line 8
                    next_state, reward, terminated, truncated, _ = env.step(action)
                self.episode_actions.append(action)
                # line 9: the memory's done is `terminated`; a time-limit truncation only ends
                # the episode (docs/algorithm.md, "episode boundaries"; SB3 buffers.py on timeouts)
                with timer("mem_add_s"):
                    memory.add(self.state, action, next_state, float(reward), float(terminated))
                if t >= cfg.start_timesteps:  # lines 10-13: one gradient step per env step
                    with timer("mem_sample_s"):
                        batch = memory.sample(cfg.batch_size)
                    with timer("update_s"):
                        agent.update(batch)
                self.state = next_state  # line 14
                self.episode_timesteps += 1
                self.episode_return += float(reward)
                if terminated or truncated:  # lines 15-17; the memory inputs the new episode's
                    self._new_episode()  # first state, unlinked, in its next add()
                self.t = t + 1
                bar.update(1)
                if self.t % cfg.eval_freq == 0 or self.t == cfg.max_timesteps:
                    self._evaluate()
                    self._postfix(bar)
                elif self.t % 1000 == 0:
                    self._postfix(bar)
                every = cfg.checkpoint_every
                if every and self.t % every == 0 and self.t < cfg.max_timesteps:
                    self._checkpoint()
                if stop.set:
                    self._checkpoint(status="interrupted")
                    raise TrainingInterrupted(self.run_dir, self.t)
        self._finish()

    def _new_episode(self) -> None:
        end_chain = getattr(self.memory, "end_chain", None)
        if end_chain is not None:  # GWR-R: say so rather than rely on its state comparison
            with self.timer("mem_add_s"):
                end_chain()
        with self.timer("env_s"):
            self.episode_start = {"rng": _bitgen_state(self.env.unwrapped.np_random)}
            self.state, _ = self.env.reset()
        self.episode_actions = []
        self.episode_num += 1
        self.episode_timesteps = 0
        self.episode_return = 0.0

    def _postfix(self, bar: Any) -> None:
        bar.set_postfix(eval=f"{self.last_eval:.1f}", memory=len(self.memory), refresh=False)

    # --------------------------------------------------------------------------- evaluation

    def _metrics_columns(self) -> tuple[str, ...]:
        """This run's ``metrics.csv`` columns: :data:`CSV_COLUMNS`, then :data:`TASK_COLUMNS` on
        a task-switching environment. A resumed run keeps the columns its ``config.json``
        recorded (one started before a column existed goes on without it)."""
        if self.resume and (self.run_dir / CONFIG_FILE).is_file():
            with contextlib.suppress(OSError, ValueError, AttributeError):
                saved = json.loads((self.run_dir / CONFIG_FILE).read_text()).get("metrics_columns")
                if isinstance(saved, list) and saved:
                    return tuple(saved)
        return CSV_COLUMNS + (TASK_COLUMNS if self.task_envs else ())

    def _episodes(self, env: Any) -> list[float]:
        """``eval_episodes`` noise-free episodes on ``env``, reseeded with ``seed + 100`` every
        time (as Fujimoto's eval_policy makes a fresh one), so every evaluation sees the same
        start states. Their returns."""
        cfg = self.cfg
        returns = []
        for ep in range(cfg.eval_episodes):
            state, _ = env.reset(seed=cfg.seed + 100 if ep == 0 else None)
            total, done = 0.0, False
            while not done:
                action = np.clip(self.agent.select_action(state), self.low, self.high)
                action = action.astype(self.act_dtype)
                state, reward, terminated, truncated, _ = env.step(action)
                total += float(reward)
                done = terminated or truncated
            returns.append(total)
        return returns

    def _evaluate(self) -> None:
        """Evaluate the policy (:meth:`_episodes`): on the evaluation environment, or on each
        task's, the current task's returns giving ``eval_return_mean`` and ``_std``; and
        measure the memory's batch diversity."""
        cfg = self.cfg
        task = current_task(self.env)
        with self.timer("eval_s"):
            per_task = {t: self._episodes(env) for t, env in self.task_envs.items()}
            returns = per_task[task] if per_task and task else self._episodes(self.eval_env)
            diversity = math.nan
            if DIVERSITY_COLUMN in self.columns:
                diversity = batch_diversity(self.memory, cfg.batch_size)
        mean = float(np.mean(returns)) if returns else math.nan
        std = float(np.std(returns)) if returns else math.nan
        wall = self.wall()
        prev = self.rows[-1] if self.rows else None
        dt = wall - prev["wall_s"] if prev else 0.0
        rate = (self.t - prev["timestep"]) / dt if prev and dt > 0 else 0.0
        row: dict[str, Any] = {
            "timestep": self.t,
            "eval_return_mean": mean,
            "eval_return_std": std,
            "memory_size": len(self.memory),
            "memory_bytes": int(self.memory.nbytes),
            "wall_s": round(wall, 3),
            "steps_per_s": round(rate, 2),
        } | {k: round(v, 3) for k, v in self.timer.totals.items()}
        row[DIVERSITY_COLUMN] = diversity
        for t, rets in per_task.items():
            row[f"eval_return_task_{t}"] = float(np.mean(rets)) if rets else math.nan
        if task is not None:
            row["task"] = task  # not a column: what the next evaluation compares with
            if task == "b" and self.rows and self.rows[-1].get("task") == "a":
                self.memory.save(self.run_dir / SWITCH_MEMORY_FILE)  # the first evaluation of B
        self.rows.append(row)
        self.last_eval = mean
        with open(self.run_dir / METRICS_FILE, "a", newline="") as fh:
            csv.writer(fh).writerow([_fmt(row[c]) for c in self.columns])
        self.tb.write(row)  # --tensorboard: the row's scalars; otherwise nothing

    def _write_metrics(self) -> None:
        """``metrics.csv`` as ``self.rows`` say, atomically (a temporary file, then a rename)."""
        path = self.run_dir / METRICS_FILE
        tmp = path.with_name(path.name + ".tmp")
        try:
            with open(tmp, "w", newline="") as fh:
                writer = csv.writer(fh)
                writer.writerow(self.columns)
                for row in self.rows:
                    writer.writerow([_fmt(row[c]) for c in self.columns])
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
            raise

    # --------------------------------------------------------------------------- checkpoints

    def _read_state(self) -> dict[str, Any]:
        """``state.json`` of the run being resumed, checked: ``ValueError`` (one line: the file,
        what is wrong, how to recover) when it is missing, damaged or names no checkpoint folder.
        Nothing is written either way."""
        path = self.run_dir / STATE_FILE
        if not path.exists():
            if self._nothing_to_lose():  # died between config.json and state.json: start again
                return {"status": "running", "checkpoint": None}
            raise ValueError(f"{str(path)!r} is missing, so where the run stands is unknown; "
                             f"nothing was changed; {self._recovery_hint()}")
        try:
            data = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{str(path)!r} is damaged ({_first_line(exc)}); nothing was changed; "
                             f"{self._recovery_hint()}") from exc
        problem = None
        if not isinstance(data, dict):
            problem = f"expected a JSON object, got {type(data).__name__} {_short(data)}"
        elif data.get("status") not in STATUSES:
            problem = f"status must be one of {', '.join(STATUSES)}; got {_short(data.get('status'))}"
        elif data.get("checkpoint") is not None and not (
            isinstance(data["checkpoint"], str) and CHECKPOINT_NAME.match(data["checkpoint"])
        ):
            problem = ("checkpoint must be null or a folder name checkpoint-NNNNNNNNN; got "
                       f"{_short(data['checkpoint'])}")
        if problem is not None:
            raise ValueError(f"{str(path)!r} is damaged ({problem}); nothing was changed; "
                             f"{self._recovery_hint()}")
        return data

    def _nothing_to_lose(self) -> bool:
        """No evaluation logged, no checkpoint, no final files: starting again loses nothing."""
        if (self.run_dir / SUMMARY_FILE).exists() or list(self.run_dir.glob("checkpoint-*")):
            return False
        if list(self.run_dir.glob(".checkpoint-*.tmp")):
            return False
        try:
            with open(self.run_dir / METRICS_FILE, newline="") as fh:
                return sum(1 for row in csv.reader(fh) if row) <= 1  # the header at most
        except FileNotFoundError:
            return True
        except (OSError, UnicodeDecodeError, csv.Error):
            return False

    def _recovery_hint(self) -> str:
        """How to get the run going again, for a message about a missing or damaged state.json."""
        path = self.run_dir / STATE_FILE
        summary = self.run_dir / SUMMARY_FILE
        if summary.exists():
            return (f"{SUMMARY_FILE} is there, so the run probably finished: if it did, write "
                    f'{{"status": "finished", "checkpoint": null}} into {str(path)!r}')
        found = _complete_checkpoints(self.run_dir)
        if found:
            return (f"to continue from its newest complete checkpoint, {found[-1]}, write "
                    f'{{"status": "interrupted", "checkpoint": "{found[-1]}"}} into {str(path)!r}')
        copies = _complete_checkpoints(self.run_dir, temporary=True)
        if copies:  # what a kill in the middle of a checkpoint's rename leaves
            name = copies[-1][1:-4]
            return (f"its newest complete checkpoint is the temporary copy {copies[-1]}: to continue "
                    f'from it, write {{"status": "interrupted", "checkpoint": "{name}"}} into '
                    f"{str(path)!r}")
        return "it holds no complete checkpoint to continue from: start the run again in another folder"

    def _write_state(self, status: str, checkpoint: str | None) -> None:
        _write_json(
            self.run_dir / STATE_FILE,
            {"status": status, "checkpoint": checkpoint, "timestep": self.t},
        )
        self.checkpoint_name = checkpoint

    def _checkpoint(self, status: str = "running") -> None:
        """Write a complete checkpoint folder, then point ``state.json`` at it (the atomic
        step), then delete the previous one: a crash at any moment leaves one good checkpoint,
        and the one ``state.json`` names is never deleted before another has taken its place."""
        import torch

        name = f"checkpoint-{self.t:09d}"
        final = self.run_dir / name
        if name == self.checkpoint_name and final.is_dir():
            # this step is saved already (a SIGTERM at a checkpoint step): only the status changes
            self._write_state(status, name)
            return
        tmp = self.run_dir / f".{name}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        torch.save(
            {"agent": self.agent.state_dict(), "torch_rng": torch.get_rng_state()},
            tmp / "agent.pt",
        )
        self.memory.save(tmp / "memory.npz")
        np.savez(
            tmp / "episode.npz",
            state=np.asarray(self.state),
            actions=np.asarray(self.episode_actions, self.act_dtype).reshape(-1, self.action_dim),
        )
        np_global = np.random.get_state(legacy=False)  # noqa: NPY002
        loop = {
            "timestep": self.t,
            "episode_num": self.episode_num,
            "episode_timesteps": self.episode_timesteps,
            "episode_return": self.episode_return,
            "episode_start": self.episode_start,
            "action_space_rng": _bitgen_state(self.env.action_space.np_random),
            "noise_rng": _bitgen_state(self.noise_rng),
            "numpy_global_rng": np_global,
            "rows": self.rows,
            "timer": self.timer.totals,
            "wall_s": self.wall(),
            "last_eval": self.last_eval,
        }
        (tmp / "loop.json").write_text(json.dumps(loop, default=_json_default))  # the last file
        for f in tmp.iterdir():
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        if final.exists():  # a leftover of a crash after its rename: state.json never named it
            shutil.rmtree(final)
        os.replace(tmp, final)
        old = self.checkpoint_name
        self._write_state(status, name)
        if old and old != name:
            shutil.rmtree(self.run_dir / old, ignore_errors=True)

    def _load_checkpoint(self, name: str) -> None:
        """Continue from checkpoint ``name`` (what ``state.json`` names) or, when a kill left
        only that, from its complete temporary copy ``.name.tmp`` (renamed into place once it
        has loaded). Every file is read and checked before the run folder is written to:
        ``ValueError`` naming the file otherwise, and nothing changed."""
        import torch

        final, tmp = self.run_dir / name, self.run_dir / f".{name}.tmp"
        path = final if final.is_dir() else tmp
        if not path.is_dir() or any(not (path / f).is_file() for f in CHECKPOINT_FILES):
            missing = [f for f in CHECKPOINT_FILES if not (path / f).is_file()]
            what = (f"{str(final)!r}, which state.json names, is missing" if path == tmp
                    else f"{str(final)!r} is incomplete")
            if path == tmp and tmp.is_dir():
                what += f", and its temporary copy {tmp.name} lacks {', '.join(missing)}"
            elif path == final:
                what += f" (no {', '.join(missing)})"
            raise ValueError(f"{what}; the run cannot continue from it (nothing was changed): "
                             "restore it, or start the run again in another folder")

        def damaged(file: str, exc: BaseException | str) -> ValueError:
            why = exc if isinstance(exc, str) else _first_line(exc)
            return ValueError(f"{str(path / file)!r} is damaged or not from this run ({why}); the "
                              "run cannot continue from it (nothing was changed): restore it, or "
                              "start the run again in another folder")

        try:
            loop = json.loads((path / "loop.json").read_text())
            _check_loop(loop)
        except (OSError, UnicodeDecodeError, ValueError) as exc:
            raise damaged("loop.json", exc) from exc
        step = int(name.split("-")[1])
        if loop["timestep"] != step:
            raise damaged("loop.json", f"timestep {loop['timestep']} in a checkpoint of step {step}")
        if step > self.cfg.max_timesteps:
            raise ValueError(
                f"{str(path)!r} is at step {step}, past max_timesteps = {self.cfg.max_timesteps} in "
                f"{str(self.run_dir / CONFIG_FILE)!r}; the run cannot end there (nothing was changed): "
                f"set max_timesteps to {step} or more"
            )
        try:
            saved = torch.load(path / "agent.pt", weights_only=True)
            self.agent.load_state_dict(saved["agent"])
            torch.set_rng_state(saved["torch_rng"])
        except Exception as exc:  # noqa: BLE001 - a damaged pickle raises nearly anything
            raise damaged("agent.pt", exc) from exc
        try:
            memory = type(self.memory).load(path / "memory.npz")
        except (OSError, ValueError) as exc:
            raise damaged("memory.npz", exc) from exc
        if (memory.state_dim, memory.action_dim) != (self.state_dim, self.action_dim):
            raise damaged("memory.npz", f"a memory of {memory.state_dim}-d states and "
                          f"{memory.action_dim}-d actions; {self.cfg.env} has {self.state_dim} and "
                          f"{self.action_dim}")
        try:
            with np.load(path / "episode.npz") as ep:
                state = np.asarray(ep["state"])
                actions = np.asarray(ep["actions"], self.act_dtype)
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
            raise damaged("episode.npz", exc) from exc
        if (state.shape != (self.state_dim,) or actions.ndim != 2
                or actions.shape != (loop["episode_timesteps"], self.action_dim)):
            raise damaged("episode.npz", f"state {state.shape} and actions {actions.shape}, "
                          f"expected ({self.state_dim},) and "
                          f"({loop['episode_timesteps']}, {self.action_dim})")

        # the training environment: the episode's reset, then its actions again (a task-switching
        # one first gets back the steps it had taken when the episode began, which decide its task)
        restore_steps(self.env, int(loop["timestep"]) - int(loop["episode_timesteps"]))
        start = loop["episode_start"]
        try:
            if "seed" in start:
                obs, _ = self.env.reset(seed=start["seed"])
            else:
                self.env.reset(seed=self.cfg.seed)  # any seed: the generator is replaced next
                self.env.unwrapped.np_random = _generator_from(start["rng"])
                obs, _ = self.env.reset()
            for action in actions:
                obs, *_ = self.env.step(action)
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            raise damaged("loop.json", f"episode_start: {_first_line(exc)}") from exc
        if not np.array_equal(np.asarray(obs), state):
            raise ValueError(
                f"{str(path)!r}: replaying the episode did not reproduce the saved state "
                f"({self.cfg.env} is not deterministic here, or the checkpoint is from another run)"
            )
        try:
            self.env.action_space.np_random.bit_generator.state = loop["action_space_rng"]
            noise_rng = _generator_from(loop["noise_rng"])
            np.random.set_state(loop["numpy_global_rng"])  # noqa: NPY002
        except (AttributeError, KeyError, TypeError, ValueError) as exc:
            raise damaged("loop.json", f"random state: {_first_line(exc)}") from exc
        self.memory = memory
        self.state = obs
        self.episode_actions = list(actions)
        self.noise_rng = noise_rng
        self.t = step
        self.episode_num = loop["episode_num"]
        self.episode_timesteps = loop["episode_timesteps"]
        self.episode_return = float(loop["episode_return"])
        self.episode_start = start
        self.rows = loop["rows"]
        self.timer = _Timer(loop["timer"])
        self.wall_before = float(loop["wall_s"])
        self.last_eval = float(loop["last_eval"])
        if path == tmp:  # recovered: the complete copy takes the name state.json gives it
            os.replace(tmp, final)
        self._write_metrics()  # drop rows written after the checkpoint; they come again
        self._write_state("running", name)

    # ------------------------------------------------------------------------------- the end

    def _finish(self) -> None:
        import torch

        torch.save(self.agent.state_dict(), self.run_dir / "agent.pt")
        self.memory.save(self.run_dir / "memory.npz")
        self._write_metrics()  # the file as the rows say, whatever was appended to it
        returns = [r["eval_return_mean"] for r in self.rows]
        last = self.rows[-1]
        summary = {
            "env": self.cfg.env,
            "memory": self.cfg.memory,
            "seed": self.cfg.seed,
            "timesteps": self.t,
            "episodes": self.episode_num,
            "final_return": last["eval_return_mean"],
            "mean_return": float(np.mean(returns)),
            "memory_size": last["memory_size"],
            "memory_bytes": last["memory_bytes"],
            "wall_s": last["wall_s"],
            "time_split_s": {k: last[k] for k in TIME_KEYS},
        }
        _write_json(self.run_dir / SUMMARY_FILE, summary)
        old = self.checkpoint_name
        self._write_state("finished", None)
        if old:
            shutil.rmtree(self.run_dir / old, ignore_errors=True)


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


def _check_loop(loop: Any) -> None:
    """``ValueError`` naming the first entry of a checkpoint's ``loop.json`` that is missing or
    of the wrong type (checked before anything of it is used)."""
    if not isinstance(loop, dict):
        raise ValueError(f"expected a JSON object, got {type(loop).__name__}")
    kinds: dict[str, tuple[Any, str]] = {
        "timestep": (_is_int, "an integer"),
        "episode_num": (_is_int, "an integer"),
        "episode_timesteps": (_is_int, "an integer"),
        "episode_return": (_is_num, "a number"),
        "episode_start": (lambda x: isinstance(x, dict) and ("seed" in x or "rng" in x),
                          "an object with seed or rng"),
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
        for col in CSV_COLUMNS:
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
        p.name for p in run_dir.glob(pattern)
        if CHECKPOINT_NAME.match(p.name[1:-4] if temporary else p.name)
        and all((p / f).is_file() for f in CHECKPOINT_FILES)
    )


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot store {type(obj).__name__} in a checkpoint")


__all__ = [
    "CSV_COLUMNS",
    "DIVERSITY_COLUMN",
    "METRIC_COLUMNS",
    "TASK_COLUMNS",
    "WALL_CLOCK_COLUMNS",
    "TrainConfig",
    "TrainingInterrupted",
    "load_config",
    "read_metrics",
    "resume",
    "train",
]
