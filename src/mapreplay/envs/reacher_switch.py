"""``mapreplay/ReacherSwitch-v0``: Reacher-v5 whose target is drawn from the half of the arena
with x > 0 (task A) for the first ``switch_at`` steps, then from the half with x < 0 (task B).

The target is in the observation (``obs[4:6]``, its x and y), so one policy can serve both
tasks if its memory still holds task A. Observations, actions and rewards are Reacher-v5's; the
target is drawn as Reacher-v5 draws it (uniform in the disc of radius 0.2), kept only in the
task's half. ``info["task"]`` names the episode's task.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import utils
from gymnasium.envs.mujoco.reacher_v5 import ReacherEnv

from mapreplay.envs import DEFAULT_SWITCH_AT as _DEFAULTS
from mapreplay.envs import REACHER_SWITCH
from mapreplay.envs.switching import TaskSwitching

DEFAULT_SWITCH_AT = _DEFAULTS[REACHER_SWITCH]


class ReacherSwitchEnv(TaskSwitching, ReacherEnv):
    def __init__(self, switch_at: int = DEFAULT_SWITCH_AT, task: str | None = None, **kwargs: Any):
        self._init_tasks(switch_at, task)
        ReacherEnv.__init__(self, **kwargs)
        utils.EzPickle.__init__(self, switch_at=switch_at, task=task, **kwargs)

    def reset_model(self) -> np.ndarray:
        self._begin_episode()
        qpos = self.np_random.uniform(low=-0.1, high=0.1, size=self.model.nq) + self.init_qpos
        sign = 1.0 if self.task == "a" else -1.0
        while True:  # Reacher-v5's draw, kept in the task's half
            self.goal = self.np_random.uniform(low=-0.2, high=0.2, size=2)
            if np.linalg.norm(self.goal) < 0.2 and sign * self.goal[0] > 0:
                break
        qpos[-2:] = self.goal
        qvel = self.init_qvel + self.np_random.uniform(low=-0.005, high=0.005, size=self.model.nv)
        qvel[-2:] = 0
        self.set_state(qpos, qvel)
        return self._get_obs()

    def _get_reset_info(self) -> dict[str, Any]:
        return {**super()._get_reset_info(), "task": self.task}
