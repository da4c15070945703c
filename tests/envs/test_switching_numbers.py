"""The switching environments and the training config take numpy integers wherever they take
Python's (issue 25, item 5: ``switch_at=np.int64(5)`` was refused, "got np.int64(5)")."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

import mapreplay  # noqa: F401  (registers the environments)
from mapreplay.envs import REACHER_SWITCH
from mapreplay.training.config import TrainConfig


@pytest.mark.parametrize("value", [np.int64(5), np.int32(5), np.uint16(5)])
def test_a_numpy_switch_at_switches_after_as_many_steps(value):
    env = gym.make(REACHER_SWITCH, switch_at=value)
    inner = env.unwrapped
    assert inner.switch_at == 5 and type(inner.switch_at) is int
    env.reset(seed=0)
    tasks = []
    for _ in range(8):
        _, _, _, _, info = env.step(env.action_space.sample())
        tasks.append(info["task"])
    assert tasks == ["a"] * 8  # an episode keeps its task; the next one begins with task B
    env.reset()
    assert inner.task == "b"
    env.close()


@pytest.mark.parametrize(
    "value, message",
    [
        (np.bool_(True), "got np.True_"),
        (np.float64(5.0), "got np.float64(5.0)"),
        (np.int64(-1), "got np.int64(-1)"),
    ],
)
def test_what_is_not_a_non_negative_integer_is_still_refused(value, message):
    with pytest.raises(ValueError) as err:
        gym.make(REACHER_SWITCH, switch_at=value)
    assert str(err.value) == f"switch_at must be a non-negative integer (steps of task A); {message}"


def test_the_config_takes_numpy_integers_and_records_them_as_integers():
    cfg = TrainConfig(
        env=REACHER_SWITCH,
        switch_at=np.int64(5),
        seed=np.int64(3),
        max_timesteps=np.int32(900),
        expl_noise=np.float32(0.25),
    ).validate(check_env=False)
    data = cfg.to_dict()
    assert (data["switch_at"], data["seed"], data["max_timesteps"], data["expl_noise"]) == (5, 3, 900, 0.25)
    assert [type(data[k]) for k in ("switch_at", "seed", "max_timesteps", "expl_noise")] == [
        int,
        int,
        int,
        float,
    ]
    assert json.loads(json.dumps(data))["switch_at"] == 5  # config.json can hold it
