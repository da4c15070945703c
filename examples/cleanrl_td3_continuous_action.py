"""TD3 in the shape of CleanRL's ``td3_continuous_action.py``, with this project's memories.

One file, an ``Args`` dataclass read by tyro, a ``gymnasium.vector.SyncVectorEnv``, and SB3's
``ReplayBuffer`` built by hand. Swapping the memory is one changed line: where the script builds
its buffer, ::

    rb = ReplayBuffer(
        args.buffer_size, envs.single_observation_space, envs.single_action_space, device,
        handle_timeout_termination=False)

becomes ``rb = CoverageReplayBuffer(`` (or ``GWRReplayBuffer(``, ``ReservoirReplayBuffer(``) with
the same arguments, imported from ``mapreplay.integrations.sb3``; ``rb.add(obs, real_next_obs,
actions, rewards, terminations, infos)`` and ``rb.sample(args.batch_size)`` stay as they are.
Here ``--memory {sb3,gwr,reservoir,coverage}`` picks the class, so the tests run each::

    python examples/cleanrl_td3_continuous_action.py --env-id InvertedPendulum-v5 --memory coverage

The environments autoreset in the same step (gymnasium's ``AutoresetMode.SAME_STEP``), so an
episode's true final observation is in ``infos["final_obs"]``, as CleanRL's scripts expect, and
the buffers read the end of every episode, truncated ones included, from ``infos``. TensorBoard
and Weights & Biases logging are left out: the script prints what CleanRL's logs.
"""

from __future__ import annotations

import os
import random
import time
from dataclasses import dataclass
from typing import Literal

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import torch.optim as optim
import tyro
from stable_baselines3.common.buffers import ReplayBuffer

from mapreplay.integrations.sb3 import CoverageReplayBuffer, GWRReplayBuffer, ReservoirReplayBuffer

BUFFERS = {
    "sb3": ReplayBuffer,
    "gwr": GWRReplayBuffer,
    "reservoir": ReservoirReplayBuffer,
    "coverage": CoverageReplayBuffer,
}


@dataclass
class Args:
    exp_name: str = os.path.basename(__file__)[: -len(".py")]
    """the name of this experiment"""
    seed: int = 1
    """seed of the experiment"""
    torch_deterministic: bool = True
    """if toggled, `torch.backends.cudnn.deterministic=False`"""
    cuda: bool = True
    """if toggled, cuda will be enabled by default"""
    memory: Literal["sb3", "gwr", "reservoir", "coverage"] = "sb3"
    """the replay buffer: SB3's own (sb3), the map (gwr), reservoir replay or the coverage memory"""

    # Algorithm specific arguments
    env_id: str = "HalfCheetah-v5"
    """the id of the environment"""
    total_timesteps: int = 1000000
    """total timesteps of the experiments"""
    learning_rate: float = 3e-4
    """the learning rate of the optimizer"""
    buffer_size: int = int(1e6)
    """the replay memory buffer size (the map grows with what it is shown and ignores it)"""
    gamma: float = 0.99
    """the discount factor gamma"""
    tau: float = 0.005
    """target smoothing coefficient"""
    batch_size: int = 256
    """the batch size of sample from the reply memory"""
    policy_noise: float = 0.2
    """the scale of policy noise"""
    exploration_noise: float = 0.1
    """the scale of exploration noise"""
    learning_starts: int = 25000
    """timestep to start learning"""
    policy_frequency: int = 2
    """the frequency of training policy (delayed)"""
    noise_clip: float = 0.5
    """noise clip parameter of the Target Policy Smoothing Regularization"""
    hidden: int = 256
    """width of the two hidden layers of each network"""


def make_env(env_id: str, seed: int):
    def thunk():
        env = gym.make(env_id)
        env = gym.wrappers.RecordEpisodeStatistics(env)
        env.action_space.seed(seed)
        return env

    return thunk


# ALGO LOGIC: initialize agent here:
class QNetwork(nn.Module):
    def __init__(self, env, hidden: int):
        super().__init__()
        n_in = int(np.prod(env.single_observation_space.shape) + np.prod(env.single_action_space.shape))
        self.fc1 = nn.Linear(n_in, hidden)
        self.fc2 = nn.Linear(hidden, hidden)
        self.fc3 = nn.Linear(hidden, 1)

    def forward(self, x, a):
        x = torch.cat([x, a], 1)
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        return self.fc3(x)


class Actor(nn.Module):
    def __init__(self, env, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(int(np.prod(env.single_observation_space.shape)), hidden)
        self.fc2 = nn.Linear(hidden, hidden)
        self.fc_mu = nn.Linear(hidden, int(np.prod(env.single_action_space.shape)))
        # action rescaling
        high, low = env.single_action_space.high, env.single_action_space.low
        self.register_buffer("action_scale", torch.tensor((high - low) / 2.0, dtype=torch.float32))
        self.register_buffer("action_bias", torch.tensor((high + low) / 2.0, dtype=torch.float32))

    def forward(self, x):
        x = F.relu(self.fc1(x))
        x = F.relu(self.fc2(x))
        x = torch.tanh(self.fc_mu(x))
        return x * self.action_scale + self.action_bias


def soft_update(net: nn.Module, target: nn.Module, tau: float) -> None:
    for param, target_param in zip(net.parameters(), target.parameters()):
        target_param.data.copy_(tau * param.data + (1 - tau) * target_param.data)


def main(args: Args) -> None:
    run_name = f"{args.env_id}__{args.exp_name}__{args.memory}__{args.seed}__{int(time.time())}"
    print(run_name)

    # TRY NOT TO MODIFY: seeding
    random.seed(args.seed)
    np.random.seed(args.seed)  # noqa: NPY002 - SB3's ReplayBuffer samples from numpy's global generator
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic

    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")

    # env setup
    envs = gym.vector.SyncVectorEnv(
        [make_env(args.env_id, args.seed)], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )
    assert isinstance(envs.single_action_space, gym.spaces.Box), "only continuous action space is supported"

    actor = Actor(envs, args.hidden).to(device)
    qf1 = QNetwork(envs, args.hidden).to(device)
    qf2 = QNetwork(envs, args.hidden).to(device)
    qf1_target = QNetwork(envs, args.hidden).to(device)
    qf2_target = QNetwork(envs, args.hidden).to(device)
    target_actor = Actor(envs, args.hidden).to(device)
    target_actor.load_state_dict(actor.state_dict())
    qf1_target.load_state_dict(qf1.state_dict())
    qf2_target.load_state_dict(qf2.state_dict())
    q_optimizer = optim.Adam(list(qf1.parameters()) + list(qf2.parameters()), lr=args.learning_rate)
    actor_optimizer = optim.Adam(list(actor.parameters()), lr=args.learning_rate)

    envs.single_observation_space.dtype = np.float32
    # the one line that changes: ReplayBuffer( -> CoverageReplayBuffer( (or GWRReplayBuffer, ...)
    rb = BUFFERS[args.memory](
        args.buffer_size,
        envs.single_observation_space,
        envs.single_action_space,
        device,
        handle_timeout_termination=False,
    )
    start_time = time.time()
    n_updates = 0

    # TRY NOT TO MODIFY: start the game
    obs, _ = envs.reset(seed=args.seed)
    for global_step in range(args.total_timesteps):
        # ALGO LOGIC: put action logic here
        if global_step < args.learning_starts:
            actions = np.array([envs.single_action_space.sample() for _ in range(envs.num_envs)])
        else:
            with torch.no_grad():
                actions = actor(torch.Tensor(obs).to(device))
                actions += torch.normal(0, actor.action_scale * args.exploration_noise)
                actions = (
                    actions.cpu().numpy().clip(envs.single_action_space.low, envs.single_action_space.high)
                )

        # TRY NOT TO MODIFY: execute the game and log data.
        next_obs, rewards, terminations, truncations, infos = envs.step(actions)

        # TRY NOT TO MODIFY: record rewards for plotting purposes
        if "final_info" in infos and "episode" in infos["final_info"]:
            episode = infos["final_info"]["episode"]
            for idx in np.flatnonzero(infos["final_info"]["_episode"]):
                print(f"global_step={global_step}, episodic_return={float(episode['r'][idx]):.1f}")

        # TRY NOT TO MODIFY: save data to reply buffer; handle `final_obs`
        real_next_obs = next_obs.copy()
        for idx, trunc in enumerate(truncations):
            if trunc:
                real_next_obs[idx] = infos["final_obs"][idx]
        rb.add(obs, real_next_obs, actions, rewards, terminations, infos)

        # TRY NOT TO MODIFY: CRUCIAL step easy to overlook
        obs = next_obs

        # ALGO LOGIC: training.
        if global_step > args.learning_starts:
            data = rb.sample(args.batch_size)
            with torch.no_grad():
                clipped_noise = (torch.randn_like(data.actions, device=device) * args.policy_noise).clamp(
                    -args.noise_clip, args.noise_clip
                ) * target_actor.action_scale
                next_state_actions = (target_actor(data.next_observations) + clipped_noise).clamp(
                    envs.single_action_space.low[0], envs.single_action_space.high[0]
                )
                qf1_next_target = qf1_target(data.next_observations, next_state_actions)
                qf2_next_target = qf2_target(data.next_observations, next_state_actions)
                min_qf_next_target = torch.min(qf1_next_target, qf2_next_target)
                next_q_value = data.rewards.flatten() + (1 - data.dones.flatten()) * args.gamma * (
                    min_qf_next_target
                ).view(-1)

            qf1_a_values = qf1(data.observations, data.actions).view(-1)
            qf2_a_values = qf2(data.observations, data.actions).view(-1)
            qf1_loss = F.mse_loss(qf1_a_values, next_q_value)
            qf2_loss = F.mse_loss(qf2_a_values, next_q_value)
            qf_loss = qf1_loss + qf2_loss

            # optimize the model
            q_optimizer.zero_grad()
            qf_loss.backward()
            q_optimizer.step()
            n_updates += 1

            if global_step % args.policy_frequency == 0:
                actor_loss = -qf1(data.observations, actor(data.observations)).mean()
                actor_optimizer.zero_grad()
                actor_loss.backward()
                actor_optimizer.step()

                # update the target network
                soft_update(actor, target_actor, args.tau)
                soft_update(qf1, qf1_target, args.tau)
                soft_update(qf2, qf2_target, args.tau)

            if global_step % 1000 == 0:
                sps = int(global_step / (time.time() - start_time))
                print(f"global_step={global_step}, qf_loss={qf_loss.item() / 2.0:.4f}, SPS={sps}")

    envs.close()
    # what the tests read: the buffer used and what it holds
    print(f"done: memory={args.memory} buffer={type(rb).__name__} size={rb.size()} updates={n_updates}")


if __name__ == "__main__":
    main(tyro.cli(Args))
