"""TD3 with TorchRL's collector, ``TD3Loss`` and ``SoftUpdate`` on a Gymnasium MuJoCo task, from
this project's memories: TorchRL's ``sota-implementations/td3`` (its ``td3.py``, ``utils.py`` and
``config.yaml``) cut to one file, with ``--memory {tensordict,reservoir,coverage,gwr}``.

- ``tensordict``: TorchRL's own ``TensorDictReplayBuffer`` over a ``LazyTensorStorage``;
- ``reservoir`` / ``coverage``: the same buffer and storage, with ``writer=ReservoirWriter(seed)``
  or ``writer=CoverageWriter(seed)``: the one line that changes;
- ``gwr``: the map, ``GWRReplayBuffer(batch_size=..., activation_threshold=...)`` in its place.

::

    python examples/torchrl_td3.py --env-name HalfCheetah-v5 --memory gwr --activation-threshold 0.15

Logging is printed (the sota script's logger backends are left out); evaluation runs every
``eval_iter`` frames with the deterministic policy.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
import tyro
from tensordict.nn import TensorDictSequential
from torch import nn, optim
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    InitTracker,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.libs.gym import GymEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP, AdditiveGaussianModule, SafeModule, SafeSequential, TanhModule, ValueOperator
from torchrl.objectives import SoftUpdate
from torchrl.objectives.td3 import TD3Loss

from mapreplay.integrations.torchrl import CoverageWriter, GWRReplayBuffer, ReservoirWriter


@dataclass
class Config:
    # task and env
    env_name: str = "HalfCheetah-v5"
    seed: int = 42
    max_episode_steps: int = 1000
    # collector
    total_frames: int = 1_000_000
    init_random_frames: int = 25_000
    frames_per_batch: int = 1000
    env_per_collector: int = 1
    # replay buffer
    memory: Literal["tensordict", "reservoir", "coverage", "gwr"] = "tensordict"
    """tensordict: TorchRL's buffer; reservoir, coverage: it with this project's writer; gwr: the map"""
    size: int = 1_000_000
    """rows of the storage (not used by gwr: the map grows with what it is shown)"""
    prefetch: int = 3
    activation_threshold: float = 0.95
    """gwr: the map's insertion threshold a_T"""
    habituation_threshold: float = 1.0
    """gwr: the map's habituation threshold h_T. 1, as the paper's a_T sweeps hold it (and the
    project's HalfCheetah runs): at GWRReplay's default 0.8 TD3 did not learn (docs/torchrl.md)"""
    # optim
    utd_ratio: float = 1.0
    gamma: float = 0.99
    lr: float = 3.0e-4
    weight_decay: float = 0.0
    adam_eps: float = 1e-4
    batch_size: int = 256
    target_update_polyak: float = 0.995
    policy_update_delay: int = 2
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    # network
    hidden_sizes: tuple[int, ...] = (256, 256)
    device: str = "cpu"
    # logging
    eval_iter: int = 25_000


# ====================================================================
# Environment, collector and replay buffer


def make_environment(cfg: Config) -> tuple[TransformedEnv, TransformedEnv]:
    """Training and evaluation environments, ``env_per_collector`` of each."""

    def transformed(seed: int) -> TransformedEnv:
        env = SerialEnv(cfg.env_per_collector, lambda: GymEnv(cfg.env_name, device="cpu"))
        env.set_seed(seed)
        transforms = Compose(
            StepCounter(max_steps=cfg.max_episode_steps), InitTracker(), DoubleToFloat(), RewardSum()
        )
        return TransformedEnv(env, transforms)

    return transformed(cfg.seed), transformed(cfg.seed + 1)


def make_collector(cfg: Config, train_env: TransformedEnv, policy: TensorDictSequential) -> Collector:
    collector = Collector(
        train_env,
        policy,
        init_random_frames=cfg.init_random_frames,
        frames_per_batch=cfg.frames_per_batch,
        total_frames=cfg.total_frames,
        device=cfg.device,
    )
    collector.set_seed(cfg.seed)
    return collector


def make_replay_buffer(cfg: Config) -> TensorDictReplayBuffer | GWRReplayBuffer:
    """The replay buffer ``--memory`` names: in a user's script, the one line that changes."""
    if cfg.memory == "gwr":
        return GWRReplayBuffer(
            batch_size=cfg.batch_size,
            device=cfg.device,
            seed=cfg.seed,
            activation_threshold=cfg.activation_threshold,
            habituation_threshold=cfg.habituation_threshold,
        )
    writer = {
        "tensordict": None,
        "reservoir": ReservoirWriter(seed=cfg.seed),
        "coverage": CoverageWriter(seed=cfg.seed),
    }
    return TensorDictReplayBuffer(
        pin_memory=False,
        prefetch=cfg.prefetch or None,
        batch_size=cfg.batch_size,
        storage=LazyTensorStorage(cfg.size, device=cfg.device),
        writer=writer[cfg.memory],
    )


# ====================================================================
# Model, loss and optimisers


def make_td3_agent(
    cfg: Config, train_env: TransformedEnv, eval_env: TransformedEnv
) -> tuple[nn.ModuleList, TensorDictSequential]:
    """Actor and critic, and the actor with Gaussian exploration noise."""
    device = torch.device(cfg.device)
    in_keys = ["observation"]
    action_spec = train_env.action_spec_unbatched.to(device)
    actor_net = MLP(
        num_cells=list(cfg.hidden_sizes),
        out_features=action_spec.shape[-1],
        activation_class=nn.ReLU,
        device=device,
    )
    actor = SafeSequential(
        SafeModule(actor_net, in_keys=in_keys, out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=action_spec),
    )
    qvalue_net = MLP(
        num_cells=list(cfg.hidden_sizes), out_features=1, activation_class=nn.ReLU, device=device
    )
    qvalue = ValueOperator(in_keys=["action", *in_keys], module=qvalue_net)
    model = nn.ModuleList([actor, qvalue])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):  # lazy layers get their shapes
        td = eval_env.fake_tensordict().to(device)
        for net in model:
            net(td)
    explore = TensorDictSequential(
        model[0],
        AdditiveGaussianModule(sigma_init=1, sigma_end=1, mean=0, std=0.1, spec=action_spec, device=device),
    )
    return model, explore


def make_loss_module(cfg: Config, model: nn.ModuleList) -> tuple[TD3Loss, SoftUpdate]:
    loss_module = TD3Loss(
        actor_network=model[0],
        qvalue_network=model[1],
        num_qvalue_nets=2,
        loss_function="l2",
        delay_actor=True,
        delay_qvalue=True,
        action_spec=model[0][1].spec,
        policy_noise=cfg.policy_noise,
        noise_clip=cfg.noise_clip,
    )
    loss_module.make_value_estimator(gamma=cfg.gamma)
    return loss_module, SoftUpdate(loss_module, eps=cfg.target_update_polyak)


def make_optimizer(cfg: Config, loss_module: TD3Loss) -> tuple[optim.Adam, optim.Adam]:
    critic_params = list(loss_module.qvalue_network_params.flatten_keys().values())
    actor_params = list(loss_module.actor_network_params.flatten_keys().values())
    kw = dict(lr=cfg.lr, weight_decay=cfg.weight_decay, eps=cfg.adam_eps)
    return optim.Adam(actor_params, **kw), optim.Adam(critic_params, **kw)


# ====================================================================
# Main loop


def main(cfg: Config) -> None:
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)  # noqa: NPY002 - as the sota script seeds it
    train_env, eval_env = make_environment(cfg)
    model, exploration_policy = make_td3_agent(cfg, train_env, eval_env)
    loss_module, target_net_updater = make_loss_module(cfg, model)
    collector = make_collector(cfg, train_env, exploration_policy)
    replay_buffer = make_replay_buffer(cfg)
    optimizer_actor, optimizer_critic = make_optimizer(cfg, loss_module)

    start_time = time.time()
    collected_frames = update_counter = 0
    num_updates = int(cfg.env_per_collector * cfg.frames_per_batch * cfg.utd_ratio)
    for tensordict in collector:
        exploration_policy[1].step(tensordict.numel())
        collector.update_policy_weights_()
        tensordict = tensordict.reshape(-1)
        replay_buffer.extend(tensordict.cpu())  # trajectories stay apart by ("collector", "traj_ids")
        collected_frames += tensordict.numel()

        q_losses, actor_losses = [], []
        if collected_frames >= cfg.init_random_frames:
            for _ in range(num_updates):
                update_counter += 1
                sampled_tensordict = replay_buffer.sample().clone()
                q_loss, *_ = loss_module.value_loss(sampled_tensordict)
                optimizer_critic.zero_grad()
                q_loss.backward()
                optimizer_critic.step()
                q_losses.append(q_loss.item())
                if update_counter % cfg.policy_update_delay == 0:
                    actor_loss, *_ = loss_module.actor_loss(sampled_tensordict)
                    optimizer_actor.zero_grad()
                    actor_loss.backward()
                    optimizer_actor.step()
                    actor_losses.append(actor_loss.item())
                    target_net_updater.step()

        episode_end = tensordict["next", "done"] | tensordict["next", "truncated"]
        episode_rewards = tensordict["next", "episode_reward"][episode_end]
        log = f"frames={collected_frames}"
        if len(episode_rewards):
            log += f" train/reward={episode_rewards.mean().item():.1f}"
        if q_losses:
            log += f" train/q_loss={np.mean(q_losses):.4f}"
        if collected_frames % cfg.eval_iter < cfg.frames_per_batch * cfg.env_per_collector:
            with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
                rollout = eval_env.rollout(
                    cfg.max_episode_steps,
                    exploration_policy,
                    auto_cast_to_device=True,
                    break_when_any_done=True,
                )
                log += f" eval/reward={rollout['next', 'reward'].sum(-2).mean().item():.1f}"
        print(log, flush=True)

    collector.shutdown()
    for env in (train_env, eval_env):
        if not env.is_closed:
            env.close()
    print(f"Training took {time.time() - start_time:.2f} seconds to finish")
    # what the tests read: the buffer used and what it holds
    print(
        f"done: memory={cfg.memory} buffer={type(replay_buffer).__name__} len={len(replay_buffer)} "
        f"frames={collected_frames} updates={update_counter} bytes={buffer_bytes(replay_buffer)}"
    )


def buffer_bytes(replay_buffer: TensorDictReplayBuffer | GWRReplayBuffer) -> int:
    """What the buffer holds, in bytes: the map's ``nbytes``, or the tensors of TorchRL's storage
    (all its rows, allocated at the first write)."""
    if isinstance(replay_buffer, GWRReplayBuffer):
        return int(replay_buffer.nbytes)
    storage = replay_buffer.storage
    if not getattr(storage, "initialized", True) or getattr(storage, "_storage", None) is None:
        return 0
    return int(sum(x.numel() * x.element_size() for x in storage._storage.values(True, True)))


if __name__ == "__main__":
    main(tyro.cli(Config))
