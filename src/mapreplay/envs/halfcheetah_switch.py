"""``mapreplay/HalfCheetahDirSwitch-v0``: HalfCheetah-v5 that runs forward (task A) for its first
``switch_at`` steps, then backward (task B), with a task flag appended to the observation.

- observation: HalfCheetah-v5's 17 values, then the flag (0.0 for A, 1.0 for B): 18 values;
- task A: HalfCheetah-v5's reward, ``forward_reward_weight * x_velocity - ctrl_cost``;
- task B: the forward reward negated, the control cost unchanged:
  ``-forward_reward_weight * x_velocity - ctrl_cost``.

This is the sequence in which a 20k-row FIFO forgot task A completely in the pilots
(docs/FORGETTING.md). ``info["reward_forward"]`` is the task's forward term, ``info["task"]``
the episode's task; ``info["x_velocity"]`` stays the true velocity.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import utils
from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv
from gymnasium.spaces import Box

from mapreplay.envs import DEFAULT_SWITCH_AT as _DEFAULTS
from mapreplay.envs import HALFCHEETAH_DIR_SWITCH
from mapreplay.envs.switching import TaskSwitching

DEFAULT_SWITCH_AT = _DEFAULTS[HALFCHEETAH_DIR_SWITCH]


class HalfCheetahDirSwitchEnv(TaskSwitching, HalfCheetahEnv):
    def __init__(self, switch_at: int = DEFAULT_SWITCH_AT, task: str | None = None, **kwargs: Any):
        self._init_tasks(switch_at, task)
        HalfCheetahEnv.__init__(self, **kwargs)
        utils.EzPickle.__init__(self, switch_at=switch_at, task=task, **kwargs)
        n = int(np.prod(self.observation_space.shape or (0,))) + 1
        self.observation_space = Box(low=-np.inf, high=np.inf, shape=(n,), dtype=np.float64)

    def reset_model(self) -> np.ndarray:
        self._begin_episode()
        return super().reset_model()

    def _get_obs(self) -> np.ndarray:
        return np.append(super()._get_obs(), 0.0 if self.task == "a" else 1.0)

    def _get_rew(self, x_velocity: float, action: Any) -> tuple[float, dict[str, float]]:
        # task B: -forward_reward_weight * x_velocity, the control cost as it is
        return super()._get_rew(x_velocity if self.task == "a" else -x_velocity, action)

    def _get_reset_info(self) -> dict[str, Any]:
        return {**super()._get_reset_info(), "task": self.task}
