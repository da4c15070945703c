"""Task sequences for the forgetting test (docs/FORGETTING.md), registered with Gymnasium when
``mapreplay`` is imported:

- ``mapreplay/ReacherSwitch-v0``: Reacher-v5, the target in one half of the arena, then the other;
- ``mapreplay/HalfCheetahDirSwitch-v0``: HalfCheetah-v5 forward, then backward, a task flag in
  the observation.

``gymnasium.make(ID, switch_at=N)`` switches from task A to task B after ``N`` steps of its own;
``task="a"`` or ``task="b"`` fixes one task (evaluation environments must). Without ``import
mapreplay`` first, ``gymnasium.make("mapreplay:" + ID)`` imports it.
"""

from __future__ import annotations

from mapreplay.envs.switching import TASKS, TaskSwitching, current_task, is_task_switching, restore_steps

REACHER_SWITCH = "mapreplay/ReacherSwitch-v0"
HALFCHEETAH_DIR_SWITCH = "mapreplay/HalfCheetahDirSwitch-v0"
# steps of task A when `switch_at` is not given
DEFAULT_SWITCH_AT = {REACHER_SWITCH: 50_000, HALFCHEETAH_DIR_SWITCH: 60_000}
# id: (entry point, episode length); the modules load (with MuJoCo) only when one is made
SWITCHING_ENVS = {
    REACHER_SWITCH: ("mapreplay.envs.reacher_switch:ReacherSwitchEnv", 50),
    HALFCHEETAH_DIR_SWITCH: ("mapreplay.envs.halfcheetah_switch:HalfCheetahDirSwitchEnv", 1000),
}


def register() -> None:
    """Register the environments with Gymnasium (once; a second call changes nothing)."""
    import gymnasium

    for env_id, (entry_point, steps) in SWITCHING_ENVS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point, max_episode_steps=steps)


__all__ = [
    "DEFAULT_SWITCH_AT",
    "HALFCHEETAH_DIR_SWITCH",
    "REACHER_SWITCH",
    "SWITCHING_ENVS",
    "TASKS",
    "TaskSwitching",
    "current_task",
    "is_task_switching",
    "register",
    "restore_steps",
]
