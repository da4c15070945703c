"""variant="authors-code": the authors' published code's behaviour where it departs from the paper,
on hand-made inputs and on the recorded InvertedPendulum stream against their code's own counts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_gwr import check_invariants, edges, node_of, place

from mapreplay import GWRReplay

F32 = np.float32
AUTHORS = "authors-code"
# the project's recorded stream and the authors' code's counts on it: shared/ beside the repo root
DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
STREAM = DATA / "stream_InvertedPendulum.npz"
THEIRS = DATA / "authors_code_counts_InvertedPendulum.json"


def nbrs(mem: GWRReplay, j: int) -> set[int]:
    return set(mem.neighbours.neighbours(j).tolist())


# ---------------------------------------------------------------------------------------------
# parameters


def test_the_paper_is_the_default_and_the_variant_is_saved_in_params():
    assert GWRReplay(2, 1).params["variant"] == "paper"
    assert GWRReplay(2, 1).params["sampling"] == "uniform-node"
    assert GWRReplay(2, 1, sampling="edge-count").params["sampling"] == "edge-count"  # the paper's option
    p = GWRReplay(2, 1, variant=AUTHORS).params
    assert (p["variant"], p["sampling"]) == (AUTHORS, "edge-count")  # the variant sets sampling
    assert GWRReplay(2, 1, variant=AUTHORS, sampling="edge-count").params == p
    assert list(p)[-2:] == ["context_dtype", "variant"]  # sampling keeps its place in params


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(variant="authors"), r"variant must be one of \('paper', 'authors-code'\); got 'authors'"),
        (dict(variant=AUTHORS, sampling="uniform-node"), "sampling='uniform-node' contradicts variant="),
        (dict(variant=AUTHORS, remove_isolated_nodes=True), "remove_isolated_nodes=True contradicts"),
        (dict(variant=AUTHORS, strict_habituation=True), "strict_habituation=True contradicts"),
        (dict(sampling="fifo"), "sampling must be one of"),
    ],
)
def test_contradictions_are_refused(kw, message):
    with pytest.raises(ValueError, match=message):
        GWRReplay(2, 1, **kw)


# ---------------------------------------------------------------------------------------------
# neighbourhood edges (gwrr_backend.py / gwr.py update_edges, update_neighbor)


def _inserted(variant: str, **kw) -> GWRReplay:
    """Nodes 0 at [0, 0] and 1 at [10, 0]; one add: [0, 0] updates node 0 (h_0 1 -> 0.7), then
    [0.8, 0] (a = exp(-0.8) = 0.449 < 0.5, h_0 <= 1) inserts node 2, BMU 0, second BMU 1."""
    mem = GWRReplay(2, 1, activation_threshold=0.5, habituation_threshold=1.0, context_depth=0,
                    variant=variant, **kw)  # fmt: skip
    place(mem, [0, 0], [10, 0])
    mem.add([0, 0], [1.0], [0.8, 0], 0.0, False)
    assert len(mem) == 3 and node_of(mem, [0.8, 0]) == 2
    return mem


def test_an_inserted_node_gets_no_edge_and_the_bmu_edge_is_made():
    paper = _inserted("paper")
    assert (nbrs(paper, 2), nbrs(paper, 0), nbrs(paper, 1)) == ({0, 1}, {2}, {2})  # r-b, r-s; b-s dropped
    theirs = _inserted(AUTHORS)
    # E[b,s] = -1 is a stored (live) entry, E[r,b] = E[r,s] = 0 stores nothing
    assert (nbrs(theirs, 2), nbrs(theirs, 0), nbrs(theirs, 1)) == (set(), {1}, {0})


def test_an_update_drops_the_bmu_edge_and_uses_each_other_edge_once():
    mem = _inserted(AUTHORS, eps_n=0.5)
    mem.add([0.8, 0], [1.0], [0.1, 0], 0.0, False)  # BMU 0 (dist 0.1, a = 0.905), second BMU 2
    # b = 0 learns: w_0 += eps_B h_0 (x - w_0) = 0.1 * 0.7 * 0.1; h_0 = 0.7 + 0.3 * 1.05 * 0.3 - 0.3
    np.testing.assert_allclose(mem.positions[0], [0.007, 0], rtol=1e-6)
    assert mem._h[0] == pytest.approx(0.4945, rel=1e-6)
    # its one neighbour, node 1 (edge 0-1 from the insertion): w_1 += eps_N h_1 (x - w_1), h_1 1 -> 0.9
    np.testing.assert_allclose(mem.positions[1], [10 + 0.5 * (0.1 - 10), 0], rtol=1e-6)
    assert mem._h[1] == pytest.approx(0.9, rel=1e-6)
    np.testing.assert_array_equal(mem.positions[2], F32([0.8, 0]))  # the second BMU is not moved
    assert mem._h[2] == 1.0
    # the update removed 0-2 (E[b,s] = 0) and the neighbour update took 0-1 from -1 to 0: no edge left
    assert mem.neighbours.count == 0 and len(mem) == 3  # and no node is removed for it
    # the paper: 0-2 (from the insertion) reset to age 0, and node 2 is the neighbour that moves;
    # node 1 moved once, as the first update's second BMU (edge 0-1, dropped by the insertion)
    paper = _inserted("paper", eps_n=0.5)
    paper.add([0.8, 0], [1.0], [0.1, 0], 0.0, False)
    np.testing.assert_allclose(paper.positions[2], [0.8 + 0.5 * (0.1 - 0.8), 0], rtol=1e-6)
    np.testing.assert_allclose(paper.positions[1], [10 + 0.5 * (0 - 10), 0], rtol=1e-6)
    assert nbrs(paper, 0) == {2} and paper._h[1] == pytest.approx(0.9, rel=1e-6)


def test_no_neighbour_moves_after_an_update_took_them():
    mem = _inserted(AUTHORS, eps_n=0.5)
    mem.add([0.8, 0], [1.0], [0.1, 0], 0.0, False)
    w, h = mem.positions.copy(), mem._h[:3].copy()
    mem.add([0.1, 0], [1.0], [0.05, 0], 0.0, False)  # BMU 0 again: it has no neighbour left
    assert (mem.positions[1:] == w[1:]).all() and (mem._h[1:3] == h[1:]).all()
    assert mem._h[0] < h[0] and mem.neighbours.count == 0


# ---------------------------------------------------------------------------------------------
# the reset row (train.py: short_term.add(next_state, 0, reset_state, 0, 0) at every episode end)


def _two_episodes(variant: str, ends: str) -> GWRReplay:
    """Every input is a node of its own (a_T = 1, h_T = 1); episode 1 is s0 -> s1, episode 2
    t0 -> t1; episode 1 ends by termination (then end_chain, as mapreplay.training.loop calls it), by a
    truncation (end_chain) or just by a new state."""
    mem = GWRReplay(
        2, 2, activation_threshold=1.0, habituation_threshold=1.0, context_depth=0, variant=variant
    )
    mem.add([0.1, 0], [0.5, -0.5], [0.2, 0], 1.0, ends.startswith("terminated"))
    if ends in ("end_chain", "terminated"):
        mem.end_chain()
    mem.add([5.1, 0], [0.25, 0.75], [5.2, 0], 2.0, False)
    return mem


@pytest.mark.parametrize("ends", ["end_chain", "new state"])
def test_after_a_truncation_the_reset_state_is_linked_with_action_0_reward_0(ends):
    mem = _two_episodes(AUTHORS, ends)
    s0, s1, t0, t1 = (node_of(mem, p) for p in ([0.1, 0], [0.2, 0], [5.1, 0], [5.2, 0]))
    assert edges(mem) == {(s0, s1): 1, (s1, t0): 1, (t0, t1): 1}
    slot = mem.temporal.find(s1, t0)
    assert mem.temporal.data["action"][slot].tolist() == [0.0, 0.0] and mem.temporal.data["reward"][slot] == 0
    assert mem._done[t0] == 0.0  # done 0 (Eq. 2)
    paper = _two_episodes("paper", ends)
    assert paper.num_transitions == 2 and paper.temporal.deg[node_of(paper, [0.2, 0])] == 0


@pytest.mark.parametrize("ends", ["terminated", "terminated, no end_chain"])
def test_after_a_termination_there_is_no_link(ends):
    # their forward(): `if dones[ptr] == 1: prev_bmu = -1`, so the reset row links nothing
    mem = _two_episodes(AUTHORS, ends)
    s0, s1, t0, t1 = (node_of(mem, p) for p in ([0.1, 0], [0.2, 0], [5.1, 0], [5.2, 0]))
    assert edges(mem) == {(s0, s1): 1, (t0, t1): 1}
    assert mem._done[s1] == 1.0  # Eq. 2


def test_an_episodes_first_state_gets_eq_1_with_done_0():
    # every input updates (a_T tiny); node 1 reaches d = 0.7 as a terminal state, then is the first
    # state of the next episode: the reset row's done 0 gives d_1 = 0.7 * 0 + 0.3 * 0.7 (Eq. 1)
    done_1 = {}
    for variant in ("paper", AUTHORS):
        mem = GWRReplay(2, 1, activation_threshold=0.01, habituation_threshold=1.0, context_depth=0,
                        eps_b=0.0, eps_n=0.0, variant=variant)  # fmt: skip
        place(mem, [0, 0], [5, 0])
        mem.add([0, 0], [1.0], [5, 0], 1.0, True)
        assert mem._done[1] == pytest.approx(0.7)
        mem.add([5, 0], [1.0], [0, 0], 1.0, False)
        assert edges(mem) == {(0, 1): 1, (1, 0): 1}
        done_1[variant] = float(mem._done[1])
    assert done_1 == pytest.approx({"paper": 0.7, AUTHORS: 0.21})  # the paper: no done information


def test_a_pending_reset_row_survives_save_and_load(tmp_path):
    mem = _two_episodes(AUTHORS, "new state")
    mem.add([5.2, 0], [1.0, 1.0], [5.3, 0], 3.0, False)
    mem.end_chain()  # a truncation: the next first state is linked from [5.3, 0]
    mem.save(tmp_path / "m.npz")
    back = GWRReplay.load(tmp_path / "m.npz")
    assert back.params == mem.params and back.params["variant"] == AUTHORS
    for m in (mem, back):
        m.add([7.1, 0], [0.0, 1.0], [7.2, 0], 0.0, False)
    assert edges(back) == edges(mem) and (node_of(back, [5.3, 0]), node_of(back, [7.1, 0])) in edges(back)
    np.testing.assert_array_equal(back.positions, mem.positions)
    b1, b2 = mem.sample(32), back.sample(32)
    assert all(np.array_equal(x, y) for x, y in zip(b1, b2))
    check_invariants(back)


def test_invariants_on_a_random_stream():
    rng = np.random.default_rng(3)
    for a_T, h_T in ((0.7, 1.0), (1.0, 0.6)):
        mem = GWRReplay(2, 1, activation_threshold=a_T, habituation_threshold=h_T, context_depth=2,
                        variant=AUTHORS, seed=1)  # fmt: skip
        s = rng.normal(size=2)
        truncated = 0
        for _ in range(300):
            s2 = s + rng.normal(scale=0.4, size=2)
            done = rng.random() < 0.05
            mem.add(s, rng.uniform(-1, 1, 1), s2, float(rng.normal()), done)
            cut = not done and rng.random() < 0.03
            truncated += cut
            s = rng.normal(size=2) if done or cut else s2
        check_invariants(mem)
        # each add links its transition, and each truncation its reset row; no node is removed
        assert truncated > 0 and mem.num_transitions == 300 + truncated


# ---------------------------------------------------------------------------------------------
# the recorded stream, against the authors' code's counts on it

SETTINGS = [(0.98, 1.0), (0.96, 1.0), (0.92, 1.0), (0.88, 1.0), (1.0, 0.65)]
# (nodes, temporal edges) this code gives: "paper" as before this option existed, "authors-code"
OURS = {
    "paper": [(5790, 5000), (5573, 4994), (4350, 4838), (2585, 4464), (3170, 4906)],
    AUTHORS: [(5790, 5000), (5574, 4994), (4338, 4835), (2563, 4454), (2731, 4875)],
}


@pytest.fixture(scope="module")
def stream():
    if not STREAM.is_file() or not THEIRS.is_file():
        pytest.skip(f"the recorded stream is not in {DATA}")
    with np.load(STREAM) as f:
        return {k: f[k] for k in ("states", "actions", "next_states", "rewards", "terminated", "truncated")}


def _grow(stream, variant: str, a_t: float, h_t: float) -> GWRReplay:
    mem = GWRReplay(4, 1, activation_threshold=a_t, habituation_threshold=h_t, variant=variant, seed=0)
    for s, a, s2, r, te, tr in zip(*stream.values()):  # as mapreplay.training.loop feeds it
        mem.add(s, a, s2, float(r), float(te))
        if te or tr:
            mem.end_chain()
    return mem


@pytest.mark.parametrize("variant", ["paper", AUTHORS])
@pytest.mark.parametrize("i", range(len(SETTINGS)))
def test_recorded_stream(stream, variant, i):
    a_t, h_t = SETTINGS[i]
    mem = _grow(stream, variant, a_t, h_t)
    assert (len(mem), mem.num_edges) == OURS[variant][i]
    if variant == AUTHORS:  # within 1 % of the authors' code on the same stream
        theirs = json.loads(THEIRS.read_text())["InvertedPendulum"][f"a_t={a_t:g},h_t={h_t:g}"]
        assert abs(len(mem) - theirs["nodes"]) <= 0.01 * theirs["nodes"]
        assert abs(mem.num_edges - theirs["temporal_edges"]) <= 0.01 * theirs["temporal_edges"]
        assert mem.params["sampling"] == "edge-count"
