"""Evaluating the policy during training: noise-free episodes (as Fujimoto's ``eval_policy``), on
each task of a task-switching environment, and the row of ``metrics.csv`` they give."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from mapreplay.envs.switching import current_task
from mapreplay.training.diversity import batch_diversity
from mapreplay.training.rundir import DIVERSITY_COLUMN


def episode_returns(
    agent: Any, env: Any, episodes: int, seed: int, low: Any, high: Any, act_dtype: Any
) -> list[float]:
    """``episodes`` noise-free episodes on ``env``, reseeded with ``seed`` every time (as
    Fujimoto's eval_policy makes a fresh one), so every evaluation sees the same start states.
    Their returns."""
    returns = []
    for ep in range(episodes):
        state, _ = env.reset(seed=seed if ep == 0 else None)
        total, done = 0.0, False
        while not done:
            action = np.clip(agent.select_action(state), low, high).astype(act_dtype)
            state, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return returns


def evaluation_row(run: Any) -> dict[str, Any]:
    """The ``metrics.csv`` row of an evaluation of ``run`` (a :class:`mapreplay.training.loop._Run`) at
    its current step: the policy on the evaluation environment, or on each task's (the training
    environment's current task giving ``eval_return_mean`` and ``_std``), the memory's size,
    bytes and batch diversity, the wall time and its split. A task-switching run's row also
    holds ``task`` (not a column)."""
    cfg = run.cfg

    def returns_on(env: Any) -> list[float]:
        return episode_returns(
            run.agent, env, cfg.eval_episodes, cfg.seed + 100, run.low, run.high, run.act_dtype
        )

    task = current_task(run.env)
    with run.timer("eval_s"):
        per_task = {t: returns_on(env) for t, env in run.task_envs.items()}
        returns = per_task[task] if per_task and task else returns_on(run.eval_env)
        diversity = math.nan
        if DIVERSITY_COLUMN in run.columns:
            diversity = batch_diversity(run.memory, cfg.batch_size)
    wall = run.wall()
    row: dict[str, Any] = {
        "timestep": run.t,
        "eval_return_mean": float(np.mean(returns)) if returns else math.nan,
        "eval_return_std": float(np.std(returns)) if returns else math.nan,
        "memory_size": len(run.memory),
        "memory_bytes": int(run.memory.nbytes),
        "wall_s": round(wall, 3),
        "steps_per_s": round(_rate(run.rows[-1] if run.rows else None, run.t, wall), 2),
    } | {k: round(v, 3) for k, v in run.timer.totals.items()}
    row[DIVERSITY_COLUMN] = diversity
    for t, rets in per_task.items():
        row[f"eval_return_task_{t}"] = float(np.mean(rets)) if rets else math.nan
    if task is not None:
        row["task"] = task  # not a column: what the next evaluation compares with
    return row


def _rate(prev: Mapping[str, Any] | None, t: int, wall: float) -> float:
    """Steps per second since the previous row."""
    dt = wall - prev["wall_s"] if prev else 0.0
    return (t - prev["timestep"]) / dt if prev and dt > 0 else 0.0
