"""What the task-switching environments share: task A for their first ``switch_at`` steps, then
task B; or one task fixed by ``task="a"`` / ``task="b"``, which is what evaluation environments
must use (one that counts its own steps would switch by itself: six 1000-step episodes an
evaluation pass 60k steps after ten evaluations).

An episode keeps the task it began with: the task is chosen at each reset, B once the
environment has taken ``switch_at`` steps. ``steps`` counts every ``step`` since the environment
was made; a training loop that restores an environment from a checkpoint sets it back
(:func:`restore_steps`) before replaying the episode.
"""

from __future__ import annotations

from typing import Any

import numpy as np

TASKS = ("a", "b")


class TaskSwitching:
    """Mixin of a Gymnasium environment with tasks ``a`` and ``b`` (see the module docstring)."""

    switch_at: int
    fixed_task: str | None
    task: str
    steps: int

    def _init_tasks(self, switch_at: Any, task: Any) -> None:
        integer = isinstance(switch_at, (int, np.integer)) and not isinstance(switch_at, (bool, np.bool_))
        if not integer or switch_at < 0:  # (a numpy integer is an integer: np.int64(5))
            raise ValueError(f"switch_at must be a non-negative integer (steps of task A); got {switch_at!r}")
        switch_at = int(switch_at)
        if task is not None and task not in TASKS:
            raise ValueError(f"task must be 'a', 'b' or None (switch after switch_at steps); got {task!r}")
        self.switch_at, self.fixed_task = switch_at, task
        self.steps = 0
        self.task = task or ("a" if switch_at > 0 else "b")

    def _begin_episode(self) -> None:
        """Choose the task of the episode a reset begins."""
        self.task = self.fixed_task or ("a" if self.steps < self.switch_at else "b")

    def step(self, action: Any) -> tuple[Any, ...]:
        """The environment's step, counted, with the current task in ``info["task"]``."""
        self.steps += 1
        obs, reward, terminated, truncated, info = super().step(action)  # type: ignore[misc]
        return obs, reward, terminated, truncated, {**info, "task": self.task}


def is_task_switching(env: Any) -> bool:
    """Whether ``env`` (wrapped or not) is one of the task-switching environments."""
    return isinstance(getattr(env, "unwrapped", env), TaskSwitching)


def current_task(env: Any) -> str | None:
    """The task of ``env``'s current episode (``None`` for any other environment)."""
    inner = getattr(env, "unwrapped", env)
    return inner.task if isinstance(inner, TaskSwitching) else None


def restore_steps(env: Any, steps: int) -> None:
    """Set a task-switching ``env``'s step count (a checkpoint's, before its episode's reset is
    replayed); any other environment is left alone."""
    inner = getattr(env, "unwrapped", env)
    if isinstance(inner, TaskSwitching):
        inner.steps = int(steps)
