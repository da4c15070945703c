"""The buffer keeps SB3's conventions (those SB3's own test suite holds a buffer to): an unknown
keyword is a TypeError, reading a row array is an AttributeError that points to ``.memory``; and
an exact replay needs ``eps_n = 0`` besides a_T = h_T = 1 and K = 0 (docs/sb3.md)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from gymnasium import spaces  # noqa: E402
from stable_baselines3 import TD3  # noqa: E402

from mapreplay.integrations.sb3 import GWRReplayBuffer, UnknownKeywordError  # noqa: E402

OBS2 = spaces.Box(-100.0, 100.0, (2,), np.float32)
ACT1 = spaces.Box(-1.0, 1.0, (1,), np.float32)
EXACT = dict(activation_threshold=1.0, habituation_threshold=1.0, context_depth=0)


def test_an_unknown_keyword_is_a_type_error():
    # SB3's own test of a custom buffer matches Python's wording
    with pytest.raises(TypeError, match=r"unexpected keyword argument 'wrong_keyword'"):
        GWRReplayBuffer(100, OBS2, ACT1, wrong_keyword=0.5)
    with pytest.raises(TypeError) as err:
        GWRReplayBuffer(100, OBS2, ACT1, activation_treshold=0.5, zeta=1)
    assert str(err.value).startswith(
        "GWRReplayBuffer.__init__() got an unexpected keyword argument 'activation_treshold' "
        "(and 'zeta'); the keywords it takes besides SB3's are activation_threshold, "
    )
    with pytest.raises(ValueError):  # as before: callers that caught a ValueError still do
        GWRReplayBuffer(100, OBS2, ACT1, capacity=10)
    assert issubclass(UnknownKeywordError, TypeError) and issubclass(UnknownKeywordError, ValueError)


def test_an_unknown_keyword_through_sb3_is_a_type_error():
    with pytest.raises(
        TypeError, match=r"GWRReplayBuffer.__init__\(\) got an unexpected keyword argument 'capacity'"
    ):
        TD3(
            "MlpPolicy",
            "InvertedPendulum-v5",
            replay_buffer_class=GWRReplayBuffer,
            replay_buffer_kwargs=dict(capacity=10),
            device="cpu",
        )


@pytest.mark.parametrize(
    "name", ["observations", "actions", "rewards", "dones", "timeouts", "next_observations"]
)
def test_reading_a_row_array_says_the_map_keeps_no_rows(name: str):
    buf = GWRReplayBuffer(100, OBS2, ACT1)
    with pytest.raises(AttributeError, match=rf"no \.{name}: the map keeps no rows.*in \.memory"):
        getattr(buf, name)
    assert not hasattr(buf, name)
    with pytest.raises(AttributeError, match="has no attribute 'no_such_thing'"):
        buf.no_such_thing  # noqa: B018 - other attributes fail as ever


def step(buf: GWRReplayBuffer, obs: Any, next_obs: Any, action: Any, reward: float) -> None:
    buf.add(
        np.array([obs], np.float32),
        np.array([next_obs], np.float32),
        np.array([action], np.float32),
        np.array([reward], np.float32),
        np.array([False]),
        [{}],
    )


@pytest.mark.parametrize("eps_n, exact", [(0.001, False), (0.0, True)])
def test_an_exact_replay_needs_eps_n_0(eps_n: float, exact: bool):
    """A state seen again is its node's exact position, so the node stays; but with eps_n > 0 it
    pulls the node's neighbours towards it, and their states come back moved."""
    a, b = np.float32([0.0, 0.0]), np.float32([0.05, 0.0])
    buf = GWRReplayBuffer(100, OBS2, ACT1, device="cpu", **EXACT, eps_n=eps_n)
    step(buf, a, b, [0.1], 1.0)
    step(buf, b, a, [0.2], 2.0)  # a again: b is its neighbour
    batch = buf.memory.sample(1_000)
    pairs = {(tuple(s), tuple(t)) for s, t in zip(batch.states.tolist(), batch.next_states.tolist())}
    want = {(tuple(a.tolist()), tuple(b.tolist())), (tuple(b.tolist()), tuple(a.tolist()))}
    assert (pairs == want) is exact, pairs
