"""A collector's batch for the TorchRL tests, built by hand (tests/integrations, tests/examples)."""

from __future__ import annotations

import torch
from tensordict import TensorDict


def batch(obs, next_obs, action, reward, done, truncated=None, traj=None) -> TensorDict:
    """A collector's batch: leading dimensions of ``done`` ((T,) or (B, T)); 2-d states, 1-d actions."""
    done = torch.as_tensor(done, dtype=torch.bool)
    shape = done.shape
    f = lambda x, *tail: torch.as_tensor(x, dtype=torch.float32).reshape(*shape, *tail)  # noqa: E731
    trunc = (
        torch.zeros(shape, dtype=torch.bool)
        if truncated is None
        else torch.as_tensor(truncated, dtype=torch.bool)
    )
    td = TensorDict(
        {
            "observation": f(obs, 2),
            "action": f(action, 1),
            "next": {
                "observation": f(next_obs, 2),
                "reward": f(reward, 1),
                "done": (done | trunc)[..., None],
                "terminated": done[..., None],
                "truncated": trunc[..., None],
            },
        },
        batch_size=shape,
    )
    if traj is not None:
        td["collector", "traj_ids"] = torch.as_tensor(traj, dtype=torch.long).reshape(shape)
    return td
