"""``Agent``: all the training loop needs from a learner (:func:`mapreplay.training.plumbing.make_agent`
returns one): the paper's :class:`~mapreplay.agents.DDPG` and the SB3 learners alike."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from mapreplay.memory.base import Batch


@runtime_checkable
class Agent(Protocol):
    """A learner of the loop: acts, learns from one batch per step, and is checkpointed. One that
    explores with its own policy (SAC) has ``samples_actions = True`` and takes
    ``select_action(state, deterministic=False)``; the loop adds Gaussian noise to the others."""

    def select_action(self, state: Any) -> np.ndarray: ...

    def update(self, batch: Batch) -> dict[str, float]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...
