"""DDPG (Fujimoto's layout, Table 1): architecture, bounds, one update, state round trip."""

import copy

import numpy as np
import pytest
import torch

from mapreplay.agents import DDPG
from mapreplay.agents.ddpg import make_adam
from mapreplay.memory import Batch, FIFOReplay

D, A = 5, 2


def fixed_batch(seed: int = 0, n: int = 64, done: float = 0.0) -> Batch:
    rng = np.random.default_rng(seed)
    f = np.float32
    return Batch(
        rng.normal(size=(n, D)).astype(f),
        rng.uniform(-1, 1, size=(n, A)).astype(f),
        rng.normal(size=(n, D)).astype(f),
        rng.normal(size=(n, 1)).astype(f),
        np.full((n, 1), done, f),
    )


def make(**kw) -> DDPG:
    torch.manual_seed(0)
    return DDPG(D, A, -1.0, 1.0, **kw)


def test_layers_are_fujimotos():
    ag = make()
    sizes = [(m.in_features, m.out_features) for m in (ag.actor.l1, ag.actor.l2, ag.actor.l3)]
    assert sizes == [(D, 400), (400, 300), (300, A)]
    sizes = [(m.in_features, m.out_features) for m in (ag.critic.l1, ag.critic.l2, ag.critic.l3)]
    assert sizes == [(D, 400), (400 + A, 300), (300, 1)]  # action joins at the second layer


def test_table_1_optimiser_settings():
    ag = make()
    assert ag.actor_optimizer.defaults["lr"] == 4e-4
    assert ag.actor_optimizer.defaults["weight_decay"] == 0.0
    assert ag.critic_optimizer.defaults["lr"] == 1e-3
    assert ag.critic_optimizer.defaults["weight_decay"] == 1e-2
    assert (ag.discount, ag.tau) == (0.99, 0.005)


def test_fused_adam_is_used_where_torch_has_it():
    opt = make_adam([torch.nn.Parameter(torch.zeros(3))], lr=1e-3)
    assert opt.defaults.get("fused") is True  # torch >= 2.4 offers it on the CPU
    assert make().fused is True


@pytest.mark.parametrize("low, high", [(-1.0, 1.0), (-3.0, 3.0), ([0.0, -2.0], [1.0, 4.0])])
def test_actions_stay_inside_the_bounds(low, high):
    torch.manual_seed(0)
    ag = DDPG(D, A, low, high)
    with torch.no_grad():  # saturate the tanh both ways
        ag.actor.l3.bias.fill_(50.0)
    hi = ag.select_action(np.ones(D))
    with torch.no_grad():
        ag.actor.l3.bias.fill_(-50.0)
    lo = ag.select_action(np.ones(D))
    np.testing.assert_allclose(hi, np.broadcast_to(high, (A,)), rtol=1e-6)
    np.testing.assert_allclose(lo, np.broadcast_to(low, (A,)), rtol=1e-6)
    assert hi.dtype == np.float32 and hi.shape == (A,)


def test_symmetric_bounds_give_max_action_times_tanh():
    torch.manual_seed(0)
    ag = DDPG(D, A, -3.0, 3.0)
    s = torch.ones(1, D)
    with torch.no_grad():
        h = torch.relu(ag.actor.l2(torch.relu(ag.actor.l1(s))))
        expected = 3.0 * torch.tanh(ag.actor.l3(h))
    np.testing.assert_array_equal(ag.select_action(np.ones(D)), expected.numpy().reshape(-1))


def test_update_moves_the_critic_toward_its_target_on_a_fixed_batch():
    ag = make(tau=0.0)  # targets frozen: the regression target stays put
    batch = fixed_batch()
    losses = [ag.update(batch)["critic_loss"] for _ in range(60)]
    assert losses[-1] < 0.2 * losses[0]
    assert all(np.isfinite(losses))
    assert ag.total_it == 60


def test_terminal_transitions_do_not_bootstrap():
    ag = make(tau=0.0, critic_weight_decay=0.0)  # no L2 pull, so the fit can be tight
    batch = fixed_batch(done=1.0)
    for _ in range(400):
        ag.update(batch)
    s, a, *_ = batch.to_torch()
    with torch.no_grad():
        q = ag.critic(s, a).numpy()
    # with d = 1 the target is r alone: the critic regresses onto the rewards
    np.testing.assert_allclose(q, batch.rewards, atol=0.05)


def test_soft_update_of_the_targets():
    ag = make(tau=0.25)
    before = [p.detach().clone() for p in ag.critic_target.parameters()]
    ag.update(fixed_batch())
    for b, p, t in zip(before, ag.critic.parameters(), ag.critic_target.parameters(), strict=True):
        torch.testing.assert_close(t, 0.25 * p.detach() + 0.75 * b)


def test_train_samples_from_the_memory():
    mem = FIFOReplay(D, A, seed=0)
    rng = np.random.default_rng(1)
    for _ in range(100):
        mem.add(rng.normal(size=D), rng.uniform(-1, 1, A), rng.normal(size=D), 1.0, 0.0)
    out = make().train(mem, 32)
    assert set(out) == {"critic_loss", "actor_loss"}


def test_state_dict_round_trip_continues_bit_for_bit():
    a = make()
    for i in range(5):
        a.update(fixed_batch(i))
    torch.manual_seed(123)  # a different initialisation, overwritten by the load
    b = DDPG(D, A, -1.0, 1.0)
    b.load_state_dict(copy.deepcopy(a.state_dict()))
    assert b.total_it == 5
    for agent in (a, b):
        agent.update(fixed_batch(9))
    for pa, pb in zip(a.state_dict()["critic"].values(), b.state_dict()["critic"].values(), strict=True):
        assert torch.equal(pa, pb)
    for pa, pb in zip(a.actor.parameters(), b.actor.parameters(), strict=True):
        assert torch.equal(pa, pb)


def test_save_and_load_files(tmp_path):
    a = make()
    a.update(fixed_batch())
    a.save(tmp_path / "agent.pt")
    b = make()
    b.load(tmp_path / "agent.pt")
    np.testing.assert_array_equal(a.select_action(np.ones(D)), b.select_action(np.ones(D)))


def test_bad_bounds():
    with pytest.raises(ValueError, match="bounds"):
        DDPG(D, A, -np.inf, np.inf)


# ---------------------------------------------------------------------------------------------
# flush_denormals: rounding below the smallest normal float32, and nothing else

TINY = 1e-39  # a float32 denormal (the smallest normal is 1.18e-38)


def test_flushed_denormals_holds_only_within_the_block():
    from mapreplay.agents.ddpg import flushed_denormals

    x = torch.tensor([TINY], dtype=torch.float32)
    assert (x * 1.0).item() != 0.0
    with flushed_denormals(True):
        assert (x * 1.0).item() == 0.0
    assert (x * 1.0).item() != 0.0  # off again afterwards
    with pytest.raises(RuntimeError), flushed_denormals(True):
        raise RuntimeError("inside")
    assert (x * 1.0).item() != 0.0  # and after an error in the block
    with flushed_denormals(False):
        assert (x * 1.0).item() != 0.0


def _denormal_weight_after_one_update(flush: bool) -> float:
    """critic.l1.weight[0, 0] set to a denormal, and state[:, 0] = 0 in the batch, so that its
    gradient is its weight decay alone: 0.01 * 1e-39 = 1e-41."""
    ag = make(flush_denormals=flush)
    with torch.no_grad():
        ag.critic.l1.weight[0, 0] = TINY
    batch = fixed_batch()
    batch.states[:, 0] = 0.0
    ag.update(batch)
    return float(ag.critic.l1.weight[0, 0].detach())


def test_flush_denormals_changes_what_lies_below_the_smallest_normal():
    # Adam's first step moves a weight by lr * sign(grad) whatever the gradient's size:
    # 1e-39 - 1e-3 * 1e-41 / (|1e-41| + 1e-8) = 1e-39 - 1e-36
    assert _denormal_weight_after_one_update(flush=False) == pytest.approx(1e-39 - 1e-36, rel=1e-3)
    # flushed, the weight reads as 0, so does its gradient: 0 - 0 = 0
    assert _denormal_weight_after_one_update(flush=True) == 0.0


def test_flush_denormals_leaves_an_update_without_denormals_as_it_was():
    a, b = make(), make(flush_denormals=True)
    assert (a.flush_denormals, b.flush_denormals) == (False, True)
    for seed in range(5):
        assert a.update(fixed_batch(seed)) == b.update(fixed_batch(seed))
    for p, q in zip(a.critic.parameters(), b.critic.parameters(), strict=True):
        assert torch.equal(p, q)
