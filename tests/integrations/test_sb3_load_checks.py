"""SB3 ``load_replay_buffer`` (issue 25, item 5): a pickled buffer whose inner memory has other
dimensions than the model's spaces is refused when it is loaded, naming both, and the model's
buffer is left as it was (it used to be accepted, and the next ``learn`` failed). Pickles stay
trusted-only (docs/sb3.md)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")  # the sb3 extra; its own tests skip the same way

from stable_baselines3 import TD3  # noqa: E402
from stable_baselines3.common.save_util import save_to_pkl  # noqa: E402

from mapreplay import GWRReplay, ReservoirReplay  # noqa: E402
from mapreplay.integrations.sb3 import GWRReplayBuffer, ReservoirReplayBuffer, load_replay_buffer  # noqa: E402

ENV = "InvertedPendulum-v5"  # observations (4,), actions (1,)


def model(buffer):
    return TD3(
        "MlpPolicy",
        ENV,
        replay_buffer_class=buffer,
        buffer_size=100,
        learning_starts=50,
        batch_size=8,
        seed=0,
        device="cpu",
        policy_kwargs=dict(net_arch=[8]),
    )


@pytest.mark.parametrize(
    "buffer, inner, what",
    [
        (GWRReplayBuffer, GWRReplay(7, 2, seed=0), "map"),
        (ReservoirReplayBuffer, ReservoirReplay(3, 1, 10), "memory"),
    ],
)
def test_a_buffer_whose_memory_has_other_dimensions_is_refused(tmp_path, buffer, inner, what):
    m = model(buffer)
    saved = m.replay_buffer
    other = buffer(100, m.observation_space, m.action_space, device="cpu")
    other.memory = inner  # a pickle of the model's spaces around a memory of others
    save_to_pkl(tmp_path / "b.pkl", other)
    with pytest.raises(ValueError) as err:
        load_replay_buffer(m, tmp_path / "b.pkl")
    d, a = inner.state_dim, inner.action_dim
    assert str(err.value) == (
        f"{str(tmp_path / 'b.pkl')!r} holds a {buffer.__name__} whose {what} is of {d}-d states and {a}-d "
        "actions; this model's are 4-d and 1-d (nothing was loaded)"
    )
    assert m.replay_buffer is saved
    m.learn(60)  # and the model goes on with its own
    assert m.replay_buffer.size() > 0 and np.isfinite(m.replay_buffer.sample(4).rewards.numpy()).all()


def test_a_buffer_of_the_models_dimensions_loads(tmp_path):
    m = model(GWRReplayBuffer)
    m.learn(60)
    m.save_replay_buffer(tmp_path / "b.pkl")
    fresh = model(GWRReplayBuffer)
    load_replay_buffer(fresh, tmp_path / "b.pkl")
    assert fresh.replay_buffer.size() == m.replay_buffer.size() == 60
