"""An SB3 learner (``DDPG``, ``TD3``, ``SAC``) inside the project's own Algorithm 1 loop:
``mapreplay train --agent sb3-ddpg | sb3-td3 | sb3-sac`` (``train.make_agent``). The loop's
memory, start steps, exploration noise, evaluation, checkpoints and metrics; SB3's networks and
update rule (``docs/sb3.md``)."""

from __future__ import annotations

from typing import Any

import numpy as np

# isort: off
from mapreplay.integrations.sb3_algos import algo_class  # first: it says how to install SB3 if missing
import gymnasium as gym
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize
# isort: on

from mapreplay.memory.base import Batch


class SB3Agent:
    """An SB3 ``DDPG``, ``TD3`` or ``SAC`` with the interface of the project's DDPG agent, so
    the project's Algorithm 1 loop (its memory, start steps, exploration noise, evaluation,
    checkpoints and metrics) drives SB3's networks and update rule.

    ``select_action(state)``: SB3's ``predict``, in the environment's action units (SAC's
    ``deterministic=False`` samples its policy). ``update(batch)``: one SB3 gradient step
    (``model.train(1, B)``) on a batch from any project memory (``Batch``: actions in
    environment units, rescaled here to SB3's [-1, 1]). ``state_dict`` / ``load_state_dict``:
    every network, target, optimiser, SAC's entropy coefficient and the update count, as
    tensors and plain values (``torch.save`` / ``torch.load(weights_only=True)``).
    ``model`` is the SB3 algorithm itself.
    """

    def __init__(
        self,
        algo: str,
        state_dim: int,
        action_dim: int,
        low: Any,
        high: Any,
        *,
        seed: int = 0,
        discount: float | None = None,
        tau: float | None = None,
        learning_rate: float | None = None,
        device: str = "cpu",
        **algo_kwargs: Any,
    ):
        self.name, cls = algo_class(algo)
        self.samples_actions = self.name == "sac"  # the loop adds no Gaussian noise to SAC
        low_ = np.broadcast_to(np.asarray(low, np.float32), (action_dim,)).copy()
        high_ = np.broadcast_to(np.asarray(high, np.float32), (action_dim,)).copy()
        if not (np.isfinite(low_).all() and np.isfinite(high_).all() and (high_ > low_).all()):
            raise ValueError(f"SB3Agent needs finite action bounds low < high; got {low}, {high}")
        self.low, self.high = low_, high_
        env = _SpacesEnv(
            gym.spaces.Box(-np.inf, np.inf, (state_dim,), np.float32),
            gym.spaces.Box(low_, high_, dtype=np.float32),
        )
        kwargs: dict[str, Any] = dict(algo_kwargs)
        for key, value in (("gamma", discount), ("tau", tau), ("learning_rate", learning_rate)):
            if value is not None:
                kwargs[key] = value
        # SB3's own buffer is never filled here: the batches come from the project's memory
        self.model = cls("MlpPolicy", env, buffer_size=1, seed=seed, device=device, **kwargs)
        from stable_baselines3.common.logger import configure

        self.model.set_logger(configure(None, []))  # train() records its losses here
        self._feed = _OneBatch(self.model.observation_space, self.model.action_space, self.model.device)
        self.model.replay_buffer = self._feed

    def select_action(self, state: Any, deterministic: bool = True) -> np.ndarray:
        action, _ = self.model.predict(np.asarray(state, np.float32), deterministic=deterministic)
        return np.asarray(action, np.float32)

    def update(self, batch: Batch) -> dict[str, float]:
        scaled = 2.0 * (batch.actions - self.low) / (self.high - self.low) - 1.0  # SB3's scale
        self._feed.batch = ReplayBufferSamples(
            *(
                self._feed.to_torch(np.asarray(x, np.float32))
                for x in (batch.states, scaled, batch.next_states, batch.dones, batch.rewards)
            )
        )
        self.model.train(gradient_steps=1, batch_size=len(batch.states))
        log = self.model.logger
        losses = {
            k.removeprefix("train/"): float(v) for k, v in log.name_to_value.items() if k.endswith("loss")
        }
        log.dump()  # no output: only clears this step's values
        return losses

    def state_dict(self) -> dict[str, Any]:
        names, variables = self.model._get_torch_save_params()
        return {
            "params": self.model.get_parameters(),
            "variables": {n: _getattr(self.model, n).detach().clone() for n in variables},
            "n_updates": int(self.model._n_updates),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.set_parameters(state["params"], exact_match=True, device=self.model.device)
        with th.no_grad():
            for n, value in state["variables"].items():
                _getattr(self.model, n).copy_(value)  # in place: the optimiser holds this tensor
        self.model._n_updates = int(state["n_updates"])


def _getattr(obj: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


class _SpacesEnv(gym.Env):
    """Only the spaces, for SB3 to build its networks from (never stepped)."""

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Box):
        self.observation_space, self.action_space = observation_space, action_space

    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
        raise RuntimeError("SB3Agent's placeholder environment is never run")

    def step(self, action: Any) -> Any:
        raise RuntimeError("SB3Agent's placeholder environment is never run")


class _OneBatch(ReplayBuffer):
    """Hands SB3's ``train`` the batch :meth:`SB3Agent.update` placed here."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, device: Any):
        super(ReplayBuffer, self).__init__(1, observation_space, action_space, device)
        self.optimize_memory_usage, self.handle_timeout_termination = False, True
        self.batch: ReplayBufferSamples | None = None

    def add(self, *args: Any, **kwargs: Any) -> None:
        raise RuntimeError("SB3Agent learns from the project's memory, not SB3's buffer")

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        if self.batch is None or len(self.batch.observations) != batch_size:
            raise RuntimeError("SB3Agent.update places one batch per gradient step")
        batch, self.batch = self.batch, None
        return batch
