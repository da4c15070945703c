"""GWR-R: exact values on tiny hand-made streams, sampling statistics, persistence, invariants."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from brute import top2
from mapreplay import GWRReplay
from mapreplay.memory.base import MemoryFileError

sys.path.insert(0, str(Path(__file__).parent / "data"))
import make_v1_fixtures  # noqa: E402  (the stream the format-1 fixtures were made from)

F32 = np.float32


def place(mem: GWRReplay, *positions: list[float]) -> None:
    """Put the two initial nodes where a test wants them (they start at random positions)."""
    for j, p in enumerate(positions):
        mem._w[j] = p
    mem.cells.moved(np.arange(len(positions)), mem._nodes())  # the search cells cover them again


def edges(mem: GWRReplay) -> dict[tuple[int, int], int]:
    """Temporal edges as {(i, j): count}."""
    T = mem.temporal
    out = {}
    for i in range(len(mem)):
        sl = T.slots(i)
        for j, c in zip(T.nbr[sl].tolist(), T.data["count"][sl].tolist()):
            out[(i, j)] = c
    return out


def node_of(mem: GWRReplay, x) -> int:
    hits = np.flatnonzero((mem.positions == np.asarray(x, F32)).all(axis=1))
    assert len(hits) == 1, f"{x} is not exactly one node"
    return int(hits[0])


def stored(mem: GWRReplay) -> tuple[np.ndarray, np.ndarray]:
    """Positions and contexts of the nodes, as stored."""
    return mem.positions, mem._ctx[: len(mem)]


def check_invariants(mem: GWRReplay) -> None:
    n = len(mem)
    T, nb = mem.temporal, mem.neighbours
    assert n >= 2 and all(len(getattr(mem, k)) >= n for k in ("_w", "_ctx", "_h", "_src_list"))
    # the search cells: every node in exactly one cell, and each cell's radii bound its members
    mem.cells.check(n)
    assert mem.cells.covers(mem._nodes(), n)
    # temporal edges: live endpoints, counts add up to the linked transitions
    slots, _ = T.live_slots()
    src = T.sources()
    assert (src < n).all() and (T.nbr[slots] >= 0).all() and (T.nbr[slots] < n).all()
    assert (T.deg[n:] == 0).all()
    counts = T.data["count"][slots]
    assert (counts >= 1).all()
    out_total = np.bincount(src, counts, minlength=n)[:n]
    assert int(counts.sum()) == mem.num_transitions
    assert len(set(zip(src.tolist(), T.nbr[slots].tolist()))) == len(slots)  # no duplicate edge
    # sampling indexes
    assert sorted(mem._src_list[: mem._n_src].tolist()) == np.flatnonzero(out_total).tolist()
    if mem.params["sampling"] == "edge-count":
        np.testing.assert_array_equal(
            np.bincount(mem._trans_src[: mem.num_transitions], minlength=n)[:n], out_total
        )
    # neighbourhood edges: symmetric, live, one record per edge, every list well formed
    pairs = {(i, j) for i in range(n) for j in nb.neighbours(i).tolist()}
    assert all((j, i) in pairs for i, j in pairs)
    assert all(i < n and j < n and i != j for i, j in pairs)
    assert len(pairs) == 2 * nb.count
    assert (nb.head[n:] == -1).all()
    nb._check(n)
    assert sum(mem.memory_report().values()) == mem.nbytes
    # habituation stays in [0, 1] (GWRReplay refuses kappa, tau that would leave it; 0 when kappa = 1)
    assert (mem._h[:n] >= 0).all() and (mem._h[:n] <= 1).all()


# ---------------------------------------------------------------------------------------------
# insertion vs update


def test_update_when_activation_above_threshold():
    mem = GWRReplay(2, 1, activation_threshold=0.5, habituation_threshold=1.0, context_depth=0, eps_n=0.0)
    place(mem, [0, 0], [10, 0])
    mem.add([0, 0], [1.0], [0.6, 0], 0.0, False)  # exp(-0.6) = 0.549 > 0.5: node 0 learns
    assert len(mem) == 2
    # first input x = w_0: update; h_0 1 -> 0.7. second: w_0 += 0.1 * 0.7 * (0.6 - 0)
    np.testing.assert_allclose(mem.positions[0], [0.042, 0], rtol=1e-6)
    assert edges(mem) == {(0, 0): 1}  # a self-loop is a real transition


def test_insert_when_activation_below_threshold():
    mem = GWRReplay(2, 1, activation_threshold=0.5, habituation_threshold=1.0, context_depth=0)
    place(mem, [0, 0], [10, 0])
    mem.add([0, 0], [1.0], [0.8, 0], 0.0, False)  # exp(-0.8) = 0.449 < 0.5, h_0 = 0.7 <= 1: insert
    assert len(mem) == 3
    np.testing.assert_array_equal(mem.positions[2], F32([0.8, 0]))  # exactly at x, not halfway
    assert mem._h[2] == 1.0
    assert edges(mem) == {(0, 2): 1}
    assert set(mem.neighbours.neighbours(2).tolist()) == {0, 1}  # r-b and r-s
    assert mem.neighbours.neighbours(0).tolist() == [2]  # b-s dropped


def test_habituation_blocks_insertion_until_it_falls():
    # h_T = 0.8: a fresh BMU (h = 1) learns even from a far input; once h <= 0.8 it inserts
    mem = GWRReplay(
        2, 1, activation_threshold=0.5, habituation_threshold=0.8, context_depth=0, eps_b=0.0, eps_n=0.0
    )
    place(mem, [0, 0], [10, 0])
    mem.add([1, 0], [0.0], [0, 1], 0.0, False)  # both far (a = 0.37); h_0 = 1 > 0.8: update, h_0 = 0.7
    assert mem._h[0] == pytest.approx(0.7, rel=1e-6)
    # second input: BMU 0 again, a < a_T and h_0 = 0.7 <= 0.8: insert, linked from node 0
    assert len(mem) == 3 and np.array_equal(mem.positions[2], F32([0, 1]))
    assert edges(mem) == {(0, 2): 1}


@pytest.mark.parametrize("strict, nodes", [(False, 4), (True, 3)])
def test_habituation_comparison(strict, nodes):
    # h_T = 1 with fresh nodes (h = 1): Algorithm 2's `h_b <= h_T` inserts both inputs; the text's
    # `<` makes the fresh BMU learn the first one instead (h 1 -> 0.7) and only then insert
    mem = GWRReplay(
        2, 1, activation_threshold=0.5, habituation_threshold=1.0, context_depth=0, strict_habituation=strict
    )
    place(mem, [0, 0], [10, 0])
    mem.add([3, 0], [0.0], [5, 0], 0.0, False)
    assert len(mem) == nodes


def test_habituation_sequence():
    mem = GWRReplay(2, 1, activation_threshold=0.1, context_depth=0, eps_n=0.0)
    place(mem, [0, 0], [10, 0])
    seen = []
    for _ in range(60):
        mem.add([0, 0], [0.0], [0, 0], 0.0, False)
        seen.append(float(mem._h[0]))
    # h <- h + tau_B * kappa * (1 - h) - tau_B, from 1: 0.7, 0.4945, 0.35373...
    expect, h = [], 1.0
    for _ in range(120):
        h = h + 0.3 * 1.05 * (1 - h) - 0.3
        expect.append(h)
    # the first add inputs state and next_state; later ones only next_state (the chain goes on)
    assert [round(v, 5) for v in expect[:3]] == [0.7, 0.4945, 0.35373]
    np.testing.assert_allclose(seen, expect[1:61], rtol=1e-5)
    assert seen[-1] == pytest.approx(1 - 1 / 1.05, rel=1e-5)


# ---------------------------------------------------------------------------------------------
# temporal edges, done estimates (Eqs. 1-5)


def test_repeated_edge_equations():
    mem = GWRReplay(
        2, 2, activation_threshold=0.01, habituation_threshold=1.0, context_depth=0, eps_n=0.0, phi=0.7
    )
    place(mem, [0, 0], [5, 0])
    acts = [[1.0, -1.0], [0.0, 0.5], [-1.0, 1.0]]
    rews = [1.0, 2.0, -4.0]
    dones = [0, 1, 0]
    for a, r, d in zip(acts, rews, dones):
        mem.add([0, 0], a, [5, 0], r, d)  # each call starts a new chain: A unlinked, then A -> B
    assert edges(mem) == {(0, 1): 3}  # Eq. 3
    slot = mem.temporal.find(0, 1)
    ta, tr = np.array(acts[0]), rews[0]  # T^A(1) = a_1, T^R(1) = r_1
    for a, r in zip(acts[1:], rews[1:]):
        ta = 0.7 * np.array(a) + 0.3 * ta  # Eq. 4
        tr = 0.7 * r + 0.3 * tr  # Eq. 5
    np.testing.assert_allclose(mem.temporal.data["action"][slot], ta, rtol=1e-6)
    assert mem.temporal.data["reward"][slot] == pytest.approx(tr, rel=1e-6)
    d = 0.0  # initial nodes start not done; Eq. 1 on every linked update of B
    for x in dones:
        d = 0.7 * x + 0.3 * d
    assert mem._done[1] == pytest.approx(d, rel=1e-6)
    assert mem._done[0] == 0.0  # unlinked (episode-start) inputs carry no done information
    batch = mem.sample(4)
    np.testing.assert_allclose(batch.actions, np.tile(ta, (4, 1)), rtol=1e-6)
    np.testing.assert_allclose(batch.dones, np.full((4, 1), d), rtol=1e-6)


def test_new_node_takes_done_flag():
    mem = GWRReplay(2, 1, activation_threshold=1.0, habituation_threshold=1.0, context_depth=0)
    mem.add([0.5, 3], [0.0], [0.5, 4], 1.0, True)  # Eq. 2: d_r = d_t
    assert mem._done[node_of(mem, [0.5, 4])] == 1.0
    assert mem._done[node_of(mem, [0.5, 3])] == 0.0


def test_context_update():
    beta = 0.7
    mem = GWRReplay(2, 1, activation_threshold=1.0, habituation_threshold=1.0, context_depth=2, beta=beta)
    x1, x2 = F32([3, 4]), F32([-6, 8])
    mem.add(x1, [0.0], x2, 0.0, False)
    r1, r2 = node_of(mem, x1), node_of(mem, x2)
    C0 = np.zeros((2, 2))
    # after x1 (a new node, c_r = C = 0): C_1 = beta * 0 + (1 - beta) * x1, C_2 = beta * 0 + (1-beta) * 0
    C1 = np.array([(1 - beta) * x1, [0, 0]])
    np.testing.assert_allclose(mem._ctx[r1], C0)
    np.testing.assert_allclose(mem._ctx[r2], C1, rtol=1e-6)  # the second node stored C at its birth
    C2 = np.array([beta * C1[0] + (1 - beta) * x2, beta * C1[1] + (1 - beta) * C1[0]])
    np.testing.assert_allclose(mem._chains[0].context, C2, rtol=1e-6)


def test_context_changes_the_distance():
    # alpha_k = e^-k / sum: K = 4 gives .636, .234, .086, .032, .012
    mem = GWRReplay(2, 1, context_depth=4)
    np.testing.assert_allclose(mem.alpha, [0.6364, 0.2341, 0.0861, 0.0317, 0.0117], atol=1e-4)
    assert GWRReplay(2, 1, context_depth=0).alpha.tolist() == [1.0]


def test_episode_boundary_has_no_edge():
    mem = GWRReplay(2, 1, activation_threshold=1.0, habituation_threshold=1.0, context_depth=0)
    s = [[0.1, 0], [0.2, 0], [0.3, 0]]
    t = [[5.1, 0], [5.2, 0]]
    mem.add(s[0], [0.0], s[1], 0.0, False)
    mem.add(s[1], [0.0], s[2], 0.0, False)  # continues the chain: s[1] not input twice
    mem.add(t[0], [0.0], t[1], 0.0, False)  # a new episode (a truncation, say): no s[2] -> t[0]
    ids = [node_of(mem, p) for p in s + t]
    assert len(mem) == 2 + 5
    assert edges(mem) == {(ids[0], ids[1]): 1, (ids[1], ids[2]): 1, (ids[3], ids[4]): 1}


def test_done_ends_the_chain_even_if_the_next_state_repeats():
    mem = GWRReplay(2, 1, activation_threshold=1.0, habituation_threshold=1.0, context_depth=0, eps_n=0.0)
    mem.add([0.1, 0], [0.0], [0.2, 0], 0.0, True)
    mem.add([0.2, 0], [0.0], [0.3, 0], 0.0, False)
    a, b, c = (node_of(mem, p) for p in ([0.1, 0], [0.2, 0], [0.3, 0]))
    # the second call re-inputs [0.2, 0] unlinked (it matches node b exactly: an update, no edge),
    # then links b -> c; there is no edge into b from that re-input
    assert edges(mem) == {(a, b): 1, (b, c): 1}


def test_end_chain_breaks_the_link():
    mem = GWRReplay(2, 1, activation_threshold=1.0, habituation_threshold=1.0, context_depth=0)
    mem.add([0.1, 0], [0.0], [0.2, 0], 0.0, False)
    mem.end_chain()
    mem.add([0.2, 0], [0.0], [0.3, 0], 0.0, False)
    assert mem.num_transitions == 2 and len(mem) == 5  # [0.2, 0] re-input unlinked


def test_chains_are_independent():
    mem = GWRReplay(2, 1, activation_threshold=1.0, habituation_threshold=1.0, context_depth=0)
    mem.add([0.1, 0], [0.0], [0.2, 0], 0.0, False, chain=0)
    mem.add([5.1, 0], [0.0], [5.2, 0], 0.0, False, chain=1)
    mem.add([0.2, 0], [0.0], [0.3, 0], 0.0, False, chain=0)  # continues chain 0
    mem.add([5.2, 0], [0.0], [5.3, 0], 0.0, False, chain=1)
    assert len(mem) == 2 + 6 and mem.num_transitions == 4 and mem.num_edges == 4


# ---------------------------------------------------------------------------------------------
# sampling


def _two_sources(sampling: str) -> GWRReplay:
    """A -> B three times, A -> C once, D -> E once."""
    mem = GWRReplay(
        2,
        1,
        activation_threshold=1.0,
        habituation_threshold=1.0,
        context_depth=0,
        eps_n=0.0,
        sampling=sampling,
        seed=3,
    )
    A, B, C, D, E = [0.5, 0.5], [1.5, 0.5], [0.5, 1.5], [3.0, 3.0], [4.0, 3.0]
    for a, (s, s2) in enumerate([(A, B), (A, B), (A, B), (A, C), (D, E)]):
        mem.add(s, [float(a)], s2, 0.0, False)
    return mem


@pytest.mark.parametrize(
    "sampling, probs",
    [
        ("uniform-node", {"AB": 0.5 * 3 / 4, "AC": 0.5 * 1 / 4, "DE": 0.5}),  # Section 4
        ("edge-count", {"AB": 3 / 5, "AC": 1 / 5, "DE": 1 / 5}),  # authors' code
    ],
)
def test_sampling_frequencies(sampling, probs):
    mem = _two_sources(sampling)
    assert mem.num_edges == 3 and mem.num_transitions == 5
    n = 30_000
    b = mem.sample(n)
    labels = np.where(b.states[:, 0] == 3.0, "DE", np.where(b.next_states[:, 0] == 1.5, "AB", "AC"))
    observed = {k: int((labels == k).sum()) for k in probs}
    chi2 = sum((observed[k] - n * p) ** 2 / (n * p) for k, p in probs.items())
    assert chi2 < 13.82, (observed, chi2)  # chi-square, 2 degrees of freedom, p = 0.001


def test_sampling_returns_edge_values():
    mem = _two_sources("uniform-node")
    b = mem.sample(2000)
    de = b.states[:, 0] == 3.0
    np.testing.assert_array_equal(b.next_states[de], np.tile(F32([4.0, 3.0]), (de.sum(), 1)))
    np.testing.assert_array_equal(b.actions[de], np.full((de.sum(), 1), 4.0, F32))
    ac = b.next_states[:, 1] == 1.5
    np.testing.assert_array_equal(b.actions[ac], np.full((ac.sum(), 1), 3.0, F32))
    for arr in b:
        assert arr.dtype == np.float32
    assert [a.shape for a in b] == [(2000, 2), (2000, 1), (2000, 2), (2000, 1), (2000, 1)]


def _random_episodes(rng, d, a, episodes, length, scale=1.0):
    for _ in range(episodes):
        s = rng.normal(size=d).astype(F32)
        for t in range(length):
            s2 = (s + rng.normal(scale=scale, size=d)).astype(F32)
            yield (
                s,
                rng.uniform(-1, 1, a).astype(F32),
                s2,
                float(rng.normal()),
                t == length - 1 and rng.random() < 0.5,
            )
            s = s2


@pytest.mark.parametrize("sampling", ["uniform-node", "edge-count"])
def test_no_compression_replays_exactly_what_was_added(sampling):
    mem = GWRReplay(
        3, 2, activation_threshold=1.0, habituation_threshold=1.0, context_depth=0, sampling=sampling
    )
    added = set()
    for s, a, s2, r, d in _random_episodes(np.random.default_rng(1), 3, 2, 8, 25):
        mem.add(s, a, s2, r, d)
        added.add((*s.tolist(), *a.tolist(), *s2.tolist(), float(F32(r)), float(d)))
    assert len(mem) == 2 + 8 * 26 and mem.num_transitions == 200
    b = mem.sample(2000)
    rows = np.hstack(b).tolist()
    assert all(tuple(row) in added for row in rows)
    assert len({tuple(r) for r in rows}) > 150  # and it replays most of them


# ---------------------------------------------------------------------------------------------
# the BMU search is exactly brute force


def test_pruned_search_equals_brute_force():
    rng = np.random.default_rng(0)
    fast = GWRReplay(5, 1, activation_threshold=0.9, habituation_threshold=1.0, context_depth=4, seed=0)
    slow = GWRReplay(5, 1, activation_threshold=0.9, habituation_threshold=1.0, context_depth=4, seed=0)
    fast._brute_below, slow._brute_below = 0, 10**9
    walk = np.cumsum(rng.normal(scale=0.3, size=(1500, 5)), axis=0).astype(F32)
    revisit = walk[rng.integers(0, 1500, 1500)] + rng.normal(scale=0.05, size=(1500, 5)).astype(F32)
    stream = np.concatenate([walk, revisit])
    for t in range(len(stream) - 1):
        for m in (fast, slow):
            m.add(stream[t], [0.0], stream[t + 1], 0.0, False)
    assert len(fast) == len(slow) > 500
    np.testing.assert_array_equal(stored(fast)[0], stored(slow)[0])
    np.testing.assert_array_equal(stored(fast)[1], stored(slow)[1])
    assert edges(fast) == edges(slow)
    # and query by query, with random contexts
    C = rng.normal(size=(4, 5)).astype(F32)
    for x in rng.normal(scale=5, size=(300, 5)).astype(F32):
        target = np.concatenate([x[None], C])
        brute = top2(fast._dist(target, slice(0, len(fast))), None)
        assert fast._bmus(target) == brute


# ---------------------------------------------------------------------------------------------
# reproducibility and persistence


def _fill(mem, seed=0, episodes=5, length=40):
    for s, a, s2, r, d in _random_episodes(
        np.random.default_rng(seed), mem.state_dim, mem.action_dim, episodes, length
    ):
        mem.add(s, a, s2, r, d)


def _same(b1, b2):
    return all(np.array_equal(x, y) for x, y in zip(b1, b2))


def test_same_seed_same_memory_and_batches():
    m1, m2 = GWRReplay(4, 2, seed=7), GWRReplay(4, 2, seed=7)
    _fill(m1), _fill(m2)
    np.testing.assert_array_equal(stored(m1)[0], stored(m2)[0])
    np.testing.assert_array_equal(stored(m1)[1], stored(m2)[1])
    assert _same(m1.sample(64), m2.sample(64))
    m3 = GWRReplay(4, 2, seed=8)
    _fill(m3)
    assert not _same(m1.sample(64), m3.sample(64))  # the seed matters


@pytest.mark.parametrize("sampling", ["uniform-node", "edge-count"])
def test_save_load_round_trip(tmp_path, sampling):
    mem = GWRReplay(4, 2, activation_threshold=0.6, habituation_threshold=1.0, sampling=sampling, seed=5)
    _fill(mem)
    path = tmp_path / "mem.npz"
    mem.save(path)
    back = GWRReplay.load(path)
    assert len(back) == len(mem) and back.num_edges == mem.num_edges and back.nbytes > 0
    assert back.params == mem.params
    assert _same(mem.sample(64), back.sample(64))
    assert back.nbytes == mem.nbytes  # capacities are saved, so sizes agree too
    _fill(mem, seed=1), _fill(back, seed=1)  # identical after further learning too
    np.testing.assert_array_equal(stored(mem)[0], stored(back)[0])
    np.testing.assert_array_equal(stored(mem)[1], stored(back)[1])
    assert _same(mem.sample(64), back.sample(64))
    assert back.nbytes == mem.nbytes
    check_invariants(back)


def test_nbytes_counts_everything():
    mem = GWRReplay(17, 6, context_depth=4)
    _fill(mem)
    arrays = [mem._w, mem._ctx, mem._h, mem._done, mem._src_list, mem._trans_src]
    expected = sum(a.nbytes for a in arrays) + mem.temporal.nbytes + mem.neighbours.nbytes + mem.cells.nbytes
    expected += sum(c.context.nbytes + (0 if c.last is None else c.last.nbytes) for c in mem._chains.values())
    assert mem.nbytes == expected
    assert mem._w.nbytes == len(mem._h) * 17 * 4 and mem._ctx.nbytes == len(mem._h) * 4 * 17 * 4
    assert sum(mem.memory_report().values()) == mem.nbytes


@pytest.mark.parametrize("context_dtype, ctx_bytes", [("float32", 4), ("float16", 2)])
def test_memory_report_by_hand(context_dtype, ctx_bytes):
    """d = 2, A = 1, K = 1: a chain of three far-apart states in a fresh map (capacity 64)
    makes three nodes after the two initial ones and two temporal edges. Each insert r connects
    r-b and r-s and cuts b-s: 0-1 never was, then 2-0 and 3-2 go, leaving 2-1, 3-0, 4-3, 4-2."""
    mem = GWRReplay(
        2,
        1,
        activation_threshold=0.5,
        habituation_threshold=1.0,
        context_depth=1,
        context_dtype=context_dtype,
    )
    place(mem, [0, 0], [0, 1])
    xs = F32([[10, 0], [20, 0], [30, 0]])
    mem.add(xs[0], [0.5], xs[1], 1.0, False)
    mem.add(xs[1], [0.5], xs[2], 1.0, False)
    n, nb = len(mem), mem.neighbours
    assert (n, mem.num_edges, nb.count) == (5, 2, 4)
    slot = 4 + 4 + 4 + 4  # target id, count, one action, reward
    report = mem.memory_report()
    assert report == {
        "positions": 5 * 2 * 4,
        "contexts": 5 * 1 * 2 * ctx_bytes,
        "node scalars": 5 * 2 * 4,
        "temporal edges": 5 * 12 + 2 * slot,
        "neighbourhood edges": 5 * 4 + nb.count * 20,
        # search cells: cell and next member per node (int32), one cell of 2 blocks of d = 2
        # (centres and radii float64, head, count, moves int32); two sources
        "search and sampling indexes": 5 * 8 + (2 * 2 * 8 + 2 * 8 + 12) + 2 * 4,
        "chains": 1 * 2 * 4 + 2 * 4,  # the chain's context C_1 and its last next_state
        "unused capacity": (64 - 5) * (2 * 4 + 2 * ctx_bytes + 2 * 4)
        + (64 - 2) * 4
        + (64 - 5) * 8
        + (4 - 1) * (2 * 2 * 8 + 2 * 8 + 12)
        + (64 - 5) * 12
        + (len(mem.temporal.nbr) - 2) * slot
        + (64 - 5) * 4
        + (len(nb.age) - nb.count) * 20,
    }
    assert sum(report.values()) == mem.nbytes


# ---------------------------------------------------------------------------------------------
# node removal (off by default, as in the published results)


def test_isolated_nodes_are_removed_without_dangling_edges():
    rng = np.random.default_rng(2)
    mem = GWRReplay(
        2,
        1,
        activation_threshold=0.6,
        habituation_threshold=1.0,
        context_depth=1,
        max_edge_age=2,
        remove_isolated_nodes=True,
        sampling="edge-count",
        seed=0,
    )
    removed = 0
    for s, a, s2, r, d in _random_episodes(rng, 2, 1, 30, 30, scale=0.3):
        before = len(mem)
        mem.add(s, a, s2, r, d)
        check_invariants(mem)
        removed += len(mem) < before
    assert removed > 0, "the stream should have made some node lonely"
    mem.sample(32)


def test_removal_off_by_default_keeps_every_node():
    on = GWRReplay(
        2, 1, activation_threshold=0.6, habituation_threshold=1.0, max_edge_age=2, remove_isolated_nodes=True
    )
    off = GWRReplay(2, 1, activation_threshold=0.6, habituation_threshold=1.0, max_edge_age=2)
    sizes = {"on": [], "off": []}
    for s, a, s2, r, d in _random_episodes(np.random.default_rng(2), 2, 1, 30, 30, scale=0.3):
        for name, m in (("on", on), ("off", off)):  # small steps: many updates, edges age out
            m.add(s, a, s2, r, d)
            sizes[name].append(len(m))
    assert sizes["off"] == sorted(sizes["off"])  # never shrinks
    assert sizes["on"] != sorted(sizes["on"])


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 10_000),
    a_T=st.sampled_from([0.3, 0.7, 0.95, 1.0]),
    h_T=st.sampled_from([0.3, 0.8, 1.0]),
    K=st.integers(0, 2),
    remove=st.booleans(),
    sampling=st.sampled_from(["uniform-node", "edge-count"]),
    max_age=st.integers(1, 4),
    chains=st.integers(1, 3),
)
def test_invariants_under_random_streams(seed, a_T, h_T, K, remove, sampling, max_age, chains):
    rng = np.random.default_rng(seed)
    mem = GWRReplay(
        2,
        1,
        activation_threshold=a_T,
        habituation_threshold=h_T,
        context_depth=K,
        remove_isolated_nodes=remove,
        sampling=sampling,
        max_edge_age=max_age,
        seed=seed,
    )
    state = {c: rng.normal(size=2) for c in range(chains)}
    for _ in range(120):
        c = int(rng.integers(chains))
        s2 = state[c] + rng.normal(scale=0.4, size=2)
        done = rng.random() < 0.05
        mem.add(state[c], rng.uniform(-1, 1, 1), s2, float(rng.normal()), done, chain=c)
        state[c] = rng.normal(size=2) if done or rng.random() < 0.03 else s2
    check_invariants(mem)
    if not remove:  # every add links exactly one transition; removal takes some away
        assert mem.num_transitions == 120
    b = mem.sample(16)
    assert b.states.shape == (16, 2) and np.isfinite(np.hstack(b)).all()


def test_transition_count_with_removal_can_drop():
    mem = GWRReplay(
        2, 1, activation_threshold=0.6, habituation_threshold=1.0, max_edge_age=1, remove_isolated_nodes=True
    )
    for s, a, s2, r, d in _random_episodes(np.random.default_rng(4), 2, 1, 20, 30, scale=0.3):
        mem.add(s, a, s2, r, d)
    assert mem.num_transitions < 600  # removed nodes took their transitions with them
    check_invariants(mem)


def test_repr_and_len():
    mem = GWRReplay(3, 1)
    assert len(mem) == 2 and "nodes=2" in repr(mem)
    assert math.isclose(float(mem._h[0]), 1.0)


def test_pruned_search_equals_brute_force_on_a_dense_map():
    # many nodes within the position radius: the context-norm bound does the pruning here
    rng = np.random.default_rng(3)
    mem = GWRReplay(4, 1, activation_threshold=0.96, habituation_threshold=1.0, context_depth=4, seed=1)
    mem._brute_below = 0
    for _ in range(150):  # short episodes from one start region, as InvertedPendulum's
        s = rng.uniform(-0.01, 0.01, 4).astype(F32)
        for _ in range(int(rng.integers(3, 12))):
            s2 = (s + rng.normal(scale=0.05, size=4)).astype(F32)
            mem.add(s, [0.0], s2, 1.0, False)
            s = s2
    assert len(mem) > 600
    C = mem._chains[0].context
    for x in rng.normal(scale=0.05, size=(300, 4)).astype(F32):
        for ctx in (C, rng.normal(scale=0.05, size=C.shape).astype(F32)):
            target = np.concatenate([x[None], ctx])
            assert mem._bmus(target) == top2(mem._dist(target, slice(0, len(mem))), None)


# ---------------------------------------------------------------------------------------------
# file format versions


DATA = Path(__file__).parent / "data"


def test_format_1_file_migrates_and_continues_as_the_old_code_did():
    """gwr_v1.npz was written by the format-1 code (tests/memory/data/make_v1_fixtures.py);
    gwr_v1_after.npz holds what that code gave after 100 more steps and sample(32)."""
    mem = GWRReplay.load(DATA / "gwr_v1.npz")
    assert mem.params["context_dtype"] == "float32"  # format 1 held float32 contexts
    check_invariants(mem)
    for tr in make_v1_fixtures.stream(0)[300:]:
        mem.add(*tr)
    want = np.load(DATA / "gwr_v1_after.npz")
    assert (len(mem), mem.num_edges, mem.num_transitions) == (
        int(want["n"]),
        int(want["edges"]),
        int(want["transitions"]),
    )
    np.testing.assert_array_equal(mem.positions, want["positions"])
    batch = mem.sample(32)
    for name in ("states", "actions", "next_states", "rewards", "dones"):
        np.testing.assert_array_equal(getattr(batch, name), want[name])
    check_invariants(mem)


def test_format_1_file_is_smaller_once_migrated(tmp_path):
    old = GWRReplay.load(DATA / "gwr_v1.npz")
    old.save(tmp_path / "v2.npz")
    back = GWRReplay.load(tmp_path / "v2.npz")
    assert back.nbytes == old.nbytes and back.memory_report() == old.memory_report()
    assert old.memory_report()["unused capacity"] < 0.1 * old.nbytes  # migrated to fit


def test_unknown_format_version_is_refused(tmp_path):
    mem = GWRReplay(2, 1)
    path = tmp_path / "m.npz"
    mem.save(path)
    with np.load(path) as f:
        arrays = {k: f[k] for k in f.files}
    meta = json.loads(str(arrays.pop("meta")))
    meta["version"] = 7
    np.savez(path, meta=np.array(json.dumps(meta)), **arrays)
    with pytest.raises(MemoryFileError, match=r"format version 7.*versions 1 to 2"):
        GWRReplay.load(path)


# ---------------------------------------------------------------------------------------------
# float16 contexts


def test_float16_contexts_round_trip_and_halve_the_contexts(tmp_path):
    m16 = GWRReplay(4, 2, context_dtype="float16", seed=5)
    m32 = GWRReplay(4, 2, context_dtype="float32", seed=5)
    _fill(m16), _fill(m32)
    assert m16._ctx.dtype == np.float16 and m16._w.dtype == np.float32 and m16._h.dtype == np.float32
    r16, r32 = m16.memory_report(), m32.memory_report()
    assert r16["contexts"] * 2 == r32["contexts"] * len(m16) // len(m32)
    m16.save(tmp_path / "m.npz")
    back = GWRReplay.load(tmp_path / "m.npz")
    assert back._ctx.dtype == np.float16
    np.testing.assert_array_equal(back._ctx[: len(back)], m16._ctx[: len(m16)])
    _fill(m16, seed=1), _fill(back, seed=1)
    assert _same(m16.sample(64), back.sample(64))
    check_invariants(back)


def test_float16_search_equals_brute_force_on_stored_values():
    rng = np.random.default_rng(3)
    mem = GWRReplay(
        5, 1, activation_threshold=0.9, habituation_threshold=1.0, context_dtype="float16", seed=0
    )
    walk = np.cumsum(rng.normal(scale=0.3, size=(1200, 5)), axis=0).astype(F32)
    for t in range(len(walk) - 1):
        mem.add(walk[t], [0.0], walk[t + 1], 0.0, False)
    assert len(mem) > 500
    n = len(mem)
    stored_ctx = mem._ctx[:n].astype(np.float64)
    for x in rng.normal(scale=5, size=(200, 5)).astype(F32):
        C = rng.normal(size=(4, 5)).astype(F32)
        # brute force in float64 over the stored values
        d = mem.alpha[0] * np.linalg.norm(mem.positions.astype(np.float64) - x, axis=1)
        d += (np.linalg.norm(stored_ctx - C, axis=2) * mem.alpha[1:].astype(np.float64)).sum(axis=1)
        order = np.argsort(d, kind="stable")
        target = np.concatenate([x[None], C])
        b, s, _ = mem._bmus(target)
        assert (b, s, _) == top2(mem._dist(target, slice(0, n)), None)  # exactly the brute force
        assert {b, s} == set(order[:2].tolist()) or np.isclose(d[order[1]], d[order[2]], rtol=1e-5)


def test_float16_refuses_states_it_cannot_hold():
    mem = GWRReplay(2, 1, context_dtype="float16")
    before = mem.nbytes, len(mem)
    with pytest.raises(ValueError, match=r"beyond \+-65000.*context_dtype='float32'"):
        mem.add([7e4, 0], [0.0], [0, 0], 0.0, False)
    assert (mem.nbytes, len(mem)) == before
    GWRReplay(2, 1).add([7e4, 0], [0.0], [0, 0], 0.0, False)  # float32 holds it


def test_context_dtype_is_checked():
    with pytest.raises(ValueError, match="context_dtype must be one of"):
        GWRReplay(2, 1, context_dtype="bfloat16")  # type: ignore[arg-type]


def test_new_tables_go_through_the_dispatcher_until_entry_after_calls():
    # looking the entry point up types every argument (about 1 ms): a map whose tables are
    # replaced every few inputs (the coverage memory merges) would pay it each time
    from mapreplay.memory.map.inputs import ENTRY_AFTER

    mem = GWRReplay(2, 1, activation_threshold=1e-9, seed=0)  # no insertion: the tables stay
    s = np.zeros(2, F32)
    for _ in range(ENTRY_AFTER + 10):
        s2 = (s + 0.01).astype(F32)
        mem.add(s, [0.0], s2, 0.0, False)
        s = s2
    assert mem._step is not None and len(mem) == 2
    mem._args = None  # what a growth, a removal or a tree build does
    calls = []
    for _ in range(ENTRY_AFTER):
        s2 = (s + 0.01).astype(F32)
        mem.add(s, [0.0], s2, 0.0, False)  # one kernel call each: the episode goes on
        calls.append((mem._dispatched, mem._step is None))
        s = s2
    assert calls[:-1] == [(k, True) for k in range(1, ENTRY_AFTER)]
    assert calls[-1] == (ENTRY_AFTER, False)
