"""Algorithm 1 of the paper: train an agent on a Gymnasium task from a replay memory, evaluate it,
and keep everything in one run folder (:mod:`mapreplay.training.rundir`) that survives a crash
(checkpoints, :mod:`mapreplay.training.checkpoint`) and a Ctrl-C. SIGTERM (a cluster scheduler's, or a
sweep being stopped) is handled like a first Ctrl-C. The loop follows Fujimoto's TD3
``main.py``; the evaluation is :mod:`mapreplay.training.evaluation`'s.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import shutil
import sys
import time
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, cast

import numpy as np

from mapreplay.common.threads import limit_threads
from mapreplay.envs.switching import TASKS, is_task_switching
from mapreplay.memory import ReplayMemory
from mapreplay.training import checkpoint, failures, rundir
from mapreplay.training.config import TrainConfig, check_spaces, make_memory
from mapreplay.training.evaluation import evaluation_row
from mapreplay.training.plumbing import (
    StopFlag,
    Timer,
    library_versions,
    make_agent,
    new_run_dir,
    remove_if_unused,
)
from mapreplay.training.rundir import (
    AGENT_FILE,
    CONFIG_FILE,
    CSV_COLUMNS,
    DIVERSITY_COLUMN,
    MEMORY_FILE,
    METRIC_COLUMNS,
    SWITCH_MEMORY_FILE,
    TASK_COLUMNS,
    TIME_KEYS,
    WALL_CLOCK_COLUMNS,
    read_metrics,
)
from mapreplay.training.runlock import RunLockedError, run_lock
from mapreplay.training.tensorboard_log import tensorboard_log


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during training: a checkpoint was saved in ``run_dir`` before this was raised."""

    def __init__(self, run_dir: Path, timestep: int):
        super().__init__(f"interrupted at step {timestep}; checkpoint saved in {run_dir}")
        self.run_dir, self.timestep = run_dir, timestep

    def __reduce__(self) -> tuple[Any, ...]:  # so that it crosses a process boundary intact
        return (type(self), (self.run_dir, self.timestep))


def train(cfg: TrainConfig, run_dir: str | os.PathLike[str] | None = None) -> Path:
    """Run ``cfg`` (Algorithm 1) and return the run folder. With ``run_dir`` naming a folder that
    holds a run, continue it from its checkpoint (its own ``config.json`` decides; ``cfg`` must
    agree with it on every setting that changes results); a finished run is returned as is."""
    cfg.validate(check_env=False)
    if run_dir is not None and (Path(run_dir) / CONFIG_FILE).exists():
        saved = load_config(run_dir)
        diff = rundir.changed_settings(saved.to_dict(), cfg.to_dict())
        if diff:
            raise ValueError(
                f"{run_dir} was run with other settings ({', '.join(diff)}); "
                "resume it with resume(run_dir) or pass its own config"
            )
        saved.progress = cfg.progress
        return _Run(saved, Path(run_dir), resume=True).run()
    cfg.validate(check_env=True)
    existed = run_dir is not None and Path(run_dir).exists()
    path = new_run_dir(cfg, run_dir)
    try:
        return _Run(cfg, path, resume=False).run()
    except BaseException:
        if not existed:  # a run refused at its start leaves no folder (its .lock alone)
            remove_if_unused(path)
        raise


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
        if not isinstance(data["config"], dict):
            raise TypeError(f"its config must be an object; got {type(data['config']).__name__}")
        # settings added since the run was recorded get the value the code that ran it used
        return TrainConfig.from_dict(rundir.run_config(data)).validate(check_env=False)
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{str(path)!r} is not a valid run config ({exc})") from exc


# ------------------------------------------------------------------------------------------------
# the run


class _Run:
    def __init__(
        self, cfg: TrainConfig, run_dir: Path, resume: bool, log: Callable[[str], None] | None = None
    ):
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
        self.memory: ReplayMemory = make_memory(cfg, self.state_dim, self.action_dim)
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
        self.timer = Timer()
        self.last_eval = math.nan
        self.checkpoint_name: str | None = None  # the checkpoint state.json names

    def _fresh_start(self) -> None:
        self.state, _ = self.env.reset(seed=self.cfg.seed)
        cfg = self.cfg
        config = {
            "config": cfg.to_dict(),
            "mapreplay_version": library_versions()["mapreplay"],
            "versions": library_versions(),
            "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
            "fused_adam": bool(getattr(self.agent, "fused", False)),
            "torch_threads": cfg.torch_threads,
            "started": datetime.now(UTC).isoformat(timespec="seconds"),
            "command": sys.argv,
            "metrics_columns": list(self.columns),
            "wall_clock_columns": list(WALL_CLOCK_COLUMNS),
        }
        rundir.write_json(self.run_dir / CONFIG_FILE, config)
        rundir.write_metrics(self.run_dir, self.columns, self.rows)
        checkpoint.write_state(self, "running", None)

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
                status = checkpoint.read_state(self.run_dir)
                if status["status"] == "finished":  # returned as it is (the caller says so)
                    return self.run_dir
                ckpt = status.get("checkpoint")
                if ckpt:
                    checkpoint.load(self, ckpt)
                    self.log(f"resuming {self.run_dir} from {ckpt} (step {self.t})")
                else:  # crashed before its first checkpoint: start again
                    self._fresh_start()
                    self.log(f"resuming {self.run_dir} from the start (it has no checkpoint)")
            else:
                self._fresh_start()
            with tensorboard_log(
                self.cfg.tensorboard, self.run_dir, self.columns, self.rows if self.resume else None
            ) as self.tb:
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
        with StopFlag() as stop, bar:
            while self.t < cfg.max_timesteps:
                t = self.t
                # Algorithm 1 lines 3-7: random actions for the start steps, then the policy
                # with Gaussian noise (std expl_noise * max_action), clipped to the bounds
                if t < cfg.start_timesteps:
                    action = env.action_space.sample()
                elif getattr(agent, "samples_actions", False):  # SAC explores with its own policy
                    with timer("act_s"):
                        action = cast(Any, agent).select_action(self.state, deterministic=False)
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
                    try:
                        memory.add(self.state, action, next_state, float(reward), float(terminated))
                    except ValueError as exc:  # a NaN observation, say: state.json says failed
                        raise failures.refused_transition(self, t + 1, exc) from None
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
        with self.timer("mem_add_s"):  # the map ends its chain (FIFO and reservoir keep none)
            self.memory.end_chain()
        with self.timer("env_s"):
            self.episode_start = {"rng": checkpoint.rng_state(self.env.unwrapped.np_random)}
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

    # --------------------------------------------------------------------------- evaluation

    def _evaluate(self) -> None:
        """Evaluate the policy (:func:`mapreplay.training.evaluation.evaluation_row`) and log the row."""
        row = evaluation_row(self)
        task = row.get("task")
        if task == "b" and self.rows and self.rows[-1].get("task") == "a":
            self.memory.save(self.run_dir / SWITCH_MEMORY_FILE)  # the first evaluation of B
        self.rows.append(row)
        self.last_eval = row["eval_return_mean"]
        rundir.append_metrics_row(self.run_dir, self.columns, row)
        self.tb.write(row)  # --tensorboard: the row's scalars; otherwise nothing

    def _checkpoint(self, status: str = "running") -> None:
        checkpoint.save(self, status)  # mapreplay.training.checkpoint

    # ------------------------------------------------------------------------------- the end

    def _finish(self) -> None:
        import torch

        torch.save(self.agent.state_dict(), self.run_dir / AGENT_FILE)
        self.memory.save(self.run_dir / MEMORY_FILE)
        rundir.write_metrics(self.run_dir, self.columns, self.rows)  # as the rows say, whatever was appended
        rundir.write_summary(
            self.run_dir,
            self.rows,
            env=self.cfg.env,
            memory=self.cfg.memory,
            seed=self.cfg.seed,
            timesteps=self.t,
            episodes=self.episode_num,
        )
        old = self.checkpoint_name
        checkpoint.write_state(self, "finished", None)
        if old:
            shutil.rmtree(self.run_dir / old, ignore_errors=True)


__all__ = [
    "CSV_COLUMNS",
    "DIVERSITY_COLUMN",
    "METRIC_COLUMNS",
    "TASK_COLUMNS",
    "TIME_KEYS",
    "WALL_CLOCK_COLUMNS",
    "TrainConfig",
    "TrainingInterrupted",
    "load_config",
    "make_agent",
    "read_metrics",
    "resume",
    "train",
]
