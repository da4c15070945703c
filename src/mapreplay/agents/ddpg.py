"""DDPG as in Fujimoto et al.'s ``DDPG.py`` (sfujim/TD3), the paper's agent (Section 5.1), with
the settings of Table 1: actor 400-300 with tanh, critic state -> 400, action joined at the
second layer -> 300 -> 1, critic L2 weight decay 1e-2, one gradient step per call.

Two departures that change no number of the original on the paper's tasks:
- the action bounds may be asymmetric: the actor outputs ``bias + scale * tanh(.)`` with
  ``scale = (high - low) / 2`` and ``bias = (high + low) / 2`` (= ``max_action * tanh`` when
  ``low = -high``, as on every MuJoCo task);
- the actor's backward pass skips the critic's weight gradients, which the original computes
  and then throws away (the critic's optimiser zeroes them before its next step).

One option that changes rounding only: ``flush_denormals=True`` runs each update with the CPU's
flush-to-zero and denormals-are-zero modes on (``torch.set_flush_denormal``), so float32 values
below 1.2e-38 count as 0. Late in a run the critic's weight decay leaves many weights and Adam
moments there (24k weights and 184k moments of a HalfCheetah agent after 130k steps), and the CPU
handles each such value in microcode, 2-4.6x slower updates on this project's machine
(docs/training.md). Off by default here; ``mapreplay train`` turns it on."""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mapreplay.memory.base import Batch


class Actor(nn.Module):
    def __init__(self, state_dim: int, action_dim: int, scale: np.ndarray, bias: np.ndarray):
        super().__init__()
        self.l1 = nn.Linear(state_dim, 400)
        self.l2 = nn.Linear(400, 300)
        self.l3 = nn.Linear(300, action_dim)
        # buffers, not parameters: part of state_dict, never trained
        self.scale: torch.Tensor
        self.bias: torch.Tensor
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32).reshape(1, -1))
        self.register_buffer("bias", torch.as_tensor(bias, dtype=torch.float32).reshape(1, -1))

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        a = F.relu(self.l1(state))
        a = F.relu(self.l2(a))
        return self.bias + self.scale * torch.tanh(self.l3(a))


class Critic(nn.Module):
    def __init__(self, state_dim: int, action_dim: int):
        super().__init__()
        self.l1 = nn.Linear(state_dim, 400)
        self.l2 = nn.Linear(400 + action_dim, 300)
        self.l3 = nn.Linear(300, 1)

    def forward(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        q = F.relu(self.l1(state))
        q = F.relu(self.l2(torch.cat([q, action], 1)))
        return self.l3(q)


def make_adam(params: Any, lr: float, weight_decay: float = 0.0) -> torch.optim.Adam:
    """Adam with ``fused=True`` where this torch offers it on the CPU (2.4+), plain otherwise.
    Fused and plain Adam agree to float rounding, not bit for bit; a run records which it used."""
    params = list(params)
    try:
        opt = torch.optim.Adam(params, lr=lr, weight_decay=weight_decay, fused=True)
        # some builds accept the flag and fail on the first step; find out now, harmlessly
        probe = torch.nn.Parameter(torch.zeros(1))
        probe.grad = torch.zeros(1)
        torch.optim.Adam([probe], lr=lr, fused=True).step()
        return opt
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay)


@contextlib.contextmanager
def flushed_denormals(on: bool) -> Iterator[None]:
    """Within the block, float32/float64 values below the smallest normal count as zero on this
    thread (FTZ and DAZ; with one torch thread every op of an update runs on it); afterwards the
    modes are off again, as torch starts."""
    if not on:
        yield
        return
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


class DDPG:
    """Deep deterministic policy gradient (Lillicrap et al. 2016) in Fujimoto's layout."""

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        action_low: Any,
        action_high: Any,
        *,
        discount: float = 0.99,
        tau: float = 0.005,
        actor_lr: float = 4e-4,
        critic_lr: float = 1e-3,
        critic_weight_decay: float = 1e-2,
        device: str | torch.device = "cpu",
        flush_denormals: bool = False,
    ):
        low = np.broadcast_to(np.asarray(action_low, np.float32), (action_dim,))
        high = np.broadcast_to(np.asarray(action_high, np.float32), (action_dim,))
        if not (np.isfinite(low).all() and np.isfinite(high).all() and (high > low).all()):
            raise ValueError(f"action bounds must be finite with high > low; got {low} / {high}")
        self.state_dim, self.action_dim = int(state_dim), int(action_dim)
        self.discount, self.tau = float(discount), float(tau)
        self.device = torch.device(device)
        self.action_low, self.action_high = low.copy(), high.copy()
        scale, bias = (high - low) / 2, (high + low) / 2

        self.actor = Actor(state_dim, action_dim, scale, bias).to(self.device)
        self.actor_target = copy.deepcopy(self.actor)
        self.actor_optimizer = make_adam(self.actor.parameters(), actor_lr)
        self.critic = Critic(state_dim, action_dim).to(self.device)
        self.critic_target = copy.deepcopy(self.critic)
        self.critic_optimizer = make_adam(self.critic.parameters(), critic_lr, critic_weight_decay)
        self.fused = bool(self.critic_optimizer.defaults.get("fused"))
        self.flush_denormals = bool(flush_denormals)
        self.total_it = 0

    @torch.inference_mode()
    def select_action(self, state: Any) -> np.ndarray:
        """The deterministic policy's action for one state (no exploration noise)."""
        s = torch.as_tensor(np.asarray(state, np.float32), device=self.device).reshape(1, -1)
        return self.actor(s).cpu().numpy().reshape(-1)

    def train(self, memory: Any, batch_size: int = 64) -> dict[str, float]:
        """One gradient step on a batch sampled from ``memory``; returns the losses."""
        return self.update(memory.sample(batch_size))

    def update(self, batch: Batch) -> dict[str, float]:
        """One gradient step of critic, actor and both targets on ``batch`` (with denormals
        flushed, when the agent was made so)."""
        with flushed_denormals(self.flush_denormals):
            return self._update(batch)

    def _update(self, batch: Batch) -> dict[str, float]:
        self.total_it += 1
        state, action, next_state, reward, done = batch.to_torch(self.device)

        # critic: regress Q(s, a) on r + gamma (1 - d) Q'(s', mu'(s'))
        with torch.no_grad():
            target_q = self.critic_target(next_state, self.actor_target(next_state))
            target_q = reward + (1.0 - done) * self.discount * target_q
        current_q = self.critic(state, action)
        critic_loss = F.mse_loss(current_q, target_q)
        self.critic_optimizer.zero_grad()
        critic_loss.backward()
        self.critic_optimizer.step()

        # actor: ascend Q(s, mu(s)); the critic's weights are held fixed for this pass
        for p in self.critic.parameters():
            p.requires_grad_(False)
        actor_loss = -self.critic(state, self.actor(state)).mean()
        self.actor_optimizer.zero_grad()
        actor_loss.backward()
        self.actor_optimizer.step()
        for p in self.critic.parameters():
            p.requires_grad_(True)

        # targets: theta' <- tau theta + (1 - tau) theta'
        with torch.no_grad():
            for net, target in ((self.critic, self.critic_target), (self.actor, self.actor_target)):
                torch._foreach_lerp_(list(target.parameters()), list(net.parameters()), self.tau)
        return {"critic_loss": critic_loss.item(), "actor_loss": actor_loss.detach().item()}

    # ------------------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Networks, targets, both optimisers and the step count: all a resume needs."""
        return {
            "actor": self.actor.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic": self.critic.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "total_it": self.total_it,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.actor_target.load_state_dict(state["actor_target"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic.load_state_dict(state["critic"])
        self.critic_target.load_state_dict(state["critic_target"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.total_it = int(state["total_it"])

    def save(self, path: Any) -> None:
        torch.save(self.state_dict(), path)

    def load(self, path: Any) -> None:
        self.load_state_dict(torch.load(path, map_location=self.device, weights_only=True))
