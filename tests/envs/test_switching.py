"""The task-switching environments: ReacherSwitch-v0's target halves before and after the switch,
deterministic resets, HalfCheetahDirSwitch-v0's reward sign and task flag, fixed tasks."""

import gymnasium as gym
import numpy as np
import pytest

import mapreplay  # noqa: F401 (registers the environments)
from mapreplay.envs import current_task, is_task_switching, restore_steps

REACHER, CHEETAH = "mapreplay/ReacherSwitch-v0", "mapreplay/HalfCheetahDirSwitch-v0"


def episode_targets(env, episodes, seed=0):
    """The target (obs[4:6]) and task of each of ``episodes`` 50-step episodes, zero actions."""
    out = []
    obs, info = env.reset(seed=seed)
    for _ in range(episodes):
        out.append((obs[4], obs[5], info["task"]))
        truncated = False
        while not truncated:
            obs, _, _, truncated, step_info = env.step(np.zeros(2))
            assert step_info["task"] == out[-1][2]  # an episode keeps its task
        obs, info = env.reset()
    return out


def test_reacher_targets_come_from_x_gt_0_then_from_x_lt_0():
    env = gym.make(REACHER, switch_at=500)  # 10 episodes of task A, then task B
    got = episode_targets(env, 20)
    assert [task for *_, task in got] == ["a"] * 10 + ["b"] * 10
    assert all(x > 0 for x, _, _ in got[:10]) and all(x < 0 for x, _, _ in got[10:])
    assert all(x * x + y * y < 0.2**2 for x, y, _ in got)  # Reacher-v5's disc
    assert env.unwrapped.steps == 1000 and current_task(env) == "b"


def test_reacher_defaults_to_50k_steps_of_task_a():
    env = gym.make(REACHER)
    assert (env.unwrapped.switch_at, env.unwrapped.fixed_task, current_task(env)) == (50_000, None, "a")
    assert env.observation_space.shape == (10,) and env.spec.max_episode_steps == 50
    assert is_task_switching(env) and not is_task_switching(gym.make("Reacher-v5"))


def test_reacher_reset_with_a_seed_is_deterministic():
    a, b = gym.make(REACHER), gym.make(REACHER)
    first, _ = a.reset(seed=3)
    np.testing.assert_array_equal(b.reset(seed=3)[0], first)
    a.step(np.ones(2))
    np.testing.assert_array_equal(a.reset(seed=3)[0], first)  # the same env again
    assert not np.array_equal(a.reset(seed=4)[0], first)
    # a whole sequence, seeded once, is the same sequence
    assert episode_targets(gym.make(REACHER, switch_at=150), 6, seed=7) == episode_targets(
        gym.make(REACHER, switch_at=150), 6, seed=7
    )


@pytest.mark.parametrize("task, sign", [("a", 1), ("b", -1)])
def test_a_fixed_task_never_switches(task, sign):
    env = gym.make(REACHER, switch_at=50, task=task)  # would switch after one episode
    got = episode_targets(env, 4)
    assert [t for *_, t in got] == [task] * 4 and all(sign * x > 0 for x, _, _ in got)


def test_restore_steps_sets_the_count_the_next_reset_reads():
    env = gym.make(REACHER, switch_at=100)
    restore_steps(env, 100)
    assert env.reset(seed=0)[1]["task"] == "b" and env.unwrapped.steps == 100
    restore_steps(gym.make("Reacher-v5"), 5)  # any other environment: nothing happens


@pytest.mark.parametrize(
    "kwargs, message",
    [({"task": "c"}, "task must be 'a', 'b' or None (switch after switch_at steps); got 'c'"),
     ({"switch_at": -1}, "switch_at must be a non-negative integer (steps of task A); got -1"),
     ({"switch_at": 2.5}, "switch_at must be a non-negative integer (steps of task A); got 2.5")],
)  # fmt: skip
def test_bad_arguments_are_refused(kwargs, message):
    with pytest.raises(ValueError, match=f"^{message.replace('(', '[(]').replace(')', '[)]')}$"):
        gym.make(REACHER, **kwargs)


def test_halfcheetah_reward_sign_and_flag_before_and_after_the_switch():
    env = gym.make(CHEETAH, switch_at=1000)  # one episode of task A
    assert env.observation_space.shape == (18,) and env.spec.max_episode_steps == 1000
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=0)
    for task, flag, sign in (("a", 0.0, 1.0), ("b", 1.0, -1.0)):
        assert (info["task"], obs[-1]) == (task, flag)
        truncated = False
        while not truncated:
            action = rng.uniform(-1, 1, 6).astype(np.float32)
            obs, reward, _, truncated, info = env.step(action)
            ctrl = 0.1 * np.sum(np.square(action))
            assert (obs[-1], info["task"]) == (flag, task)
            assert reward == sign * info["x_velocity"] - ctrl  # forward weight 1, ctrl weight 0.1
            assert info["reward_forward"] == sign * info["x_velocity"]
        obs, info = env.reset()
    assert env.unwrapped.steps == 2000


def test_halfcheetah_tasks_share_the_dynamics():
    """The same seed and actions: the same 17 body values; only the flag and the reward differ."""
    a, b = gym.make(CHEETAH, task="a"), gym.make(CHEETAH, task="b")
    oa, _ = a.reset(seed=5)
    ob, _ = b.reset(seed=5)
    np.testing.assert_array_equal(oa[:17], ob[:17])
    assert (oa[17], ob[17]) == (0.0, 1.0)
    for _ in range(20):
        act = np.full(6, 0.5, np.float32)
        oa, ra, *_, ia = a.step(act)
        ob, rb, *_, ib = b.step(act)
        np.testing.assert_array_equal(oa[:17], ob[:17])
        assert ra + rb == pytest.approx(-2 * 0.1 * np.sum(np.square(act)), abs=1e-12)  # +v-c, -v-c
