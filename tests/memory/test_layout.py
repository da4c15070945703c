"""The GWR-R map's parts, each with one owner (docs/architecture.md): samplers, node table,
chains, and GWRReplay's parameter object."""

from __future__ import annotations

import numpy as np
import pytest

from mapreplay.memory import GWRParams, GWRReplay
from mapreplay.memory.map.chains import Chains
from mapreplay.memory.map.nodes import NodeTable, file_spec, node_columns
from mapreplay.memory.map.samplers import SAMPLERS, EdgeCount, UniformNode, make_sampler

F32 = np.float32


@pytest.mark.parametrize("cls", [UniformNode, EdgeCount])
def test_a_sampler_follows_links_removals_and_renames(cls):
    s = cls(2)
    s.grow_nodes(4)  # the source list keeps what it holds
    s.linked(0, True)
    s.linked(0, False)
    s.linked(3, True)
    s.linked(2, True)
    assert s.src_list[: s.n_src].tolist() == [0, 3, 2]
    s.unlinked(0, 2, True)  # node 0's two transitions go, and it is no source any more
    assert s.src_list[: s.n_src].tolist() == [2, 3]  # the last source took its place
    s.renamed(3, 0, True)  # swap-removal: node 3 is now node 0
    assert s.src_list[: s.n_src].tolist() == [2, 0]
    if cls is EdgeCount:
        assert s.trans_src[: s.n].tolist() == [0, 2]  # one entry per transition, renamed too
        assert s.used_nbytes() == 4 * (2 + 2) and s.index_capacity == 64
    else:
        assert len(s.trans_src) == 0 and s.index_capacity == 0 and s.used_nbytes() == 8
    assert s.nbytes == 4 * 4 + 4 * s.index_capacity
    rng = np.random.default_rng(0)
    assert set(s.draw(rng, 100).tolist()) == {0, 2}
    state = s.state()
    assert list(state) == ["src_list", "trans_src"]
    back = cls(4)
    out = np.array([1, 0, 1, 0])  # outgoing counts of nodes 0..3
    back.restore(state, 4, out, s.index_capacity)
    assert back.src_list[: back.n_src].tolist() == [2, 0]
    if cls is EdgeCount:
        assert back.trans_src[: back.n].tolist() == [0, 2] and back.index_capacity == 64


def test_edge_count_draws_a_source_in_proportion_to_its_transitions():
    s = make_sampler("edge-count", 4)
    for p, first in ((1, True), (1, False), (1, False), (2, True)):
        s.linked(p, first)
    counts = np.bincount(s.draw(np.random.default_rng(1), 40_000), minlength=4)
    assert counts[0] == counts[3] == 0
    assert counts[1] / counts[2] == pytest.approx(3.0, rel=0.05)
    u = make_sampler("uniform-node", 4)
    for p, first in ((1, True), (1, False), (1, False), (2, True)):
        u.linked(p, first)
    counts = np.bincount(u.draw(np.random.default_rng(1), 40_000), minlength=4)
    assert counts[1] / counts[2] == pytest.approx(1.0, rel=0.05)


def test_a_sampler_refuses_an_index_that_does_not_match_the_edges():
    out = np.array([2, 0, 1])
    with pytest.raises(ValueError, match="exactly the nodes"):
        UniformNode(3).restore({"src_list": np.array([0, 1], np.int32)}, 3, out, 0)
    with pytest.raises(ValueError, match="do not exist"):
        UniformNode(3).restore({"src_list": np.array([0, 5], np.int32)}, 3, out, 0)
    good = {"src_list": np.array([2, 0], np.int32)}
    with pytest.raises(ValueError, match="match the edge counts"):
        EdgeCount(3).restore({**good, "trans_src": np.array([0, 2, 2], np.int32)}, 3, out, 3)
    with pytest.raises(ValueError, match="one entry per linked transition"):
        EdgeCount(3).restore({**good, "trans_src": np.array([0, 2], np.int32)}, 3, out, 3)


def test_the_map_keeps_the_sampler_its_parameters_name():
    assert isinstance(GWRReplay(3, 1).sampler, UniformNode)
    assert isinstance(GWRReplay(3, 1, variant="authors-code").sampler, EdgeCount)
    assert isinstance(GWRReplay(3, 1, sampling="edge-count").sampler, EdgeCount)
    assert set(SAMPLERS) == {"uniform-node", "edge-count"}


@pytest.mark.parametrize("context_dtype", ["float32", "float16"])
def test_the_node_table_grows_moves_and_reports_its_columns_together(context_dtype):
    cols = node_columns(3, 2, context_dtype)
    assert [c.name for c in cols] == ["w", "ctx", "h", "done"]
    t = NodeTable(cols, 2)
    t.w[1], t.ctx[1], t.h[1], t.done[1] = 5.0, 6.0, 0.25, 1.0
    assert t.h[0] == 1  # a fresh row's habituation is 1
    assert t.grow(3) >= 3 and t.capacity >= 3
    assert (t.w[1] == 5).all() and (t.ctx[1] == 6).all() and t.h[1] == 0.25 and t.done[1] == 1
    assert (t.h[2:] == 1).all() and (t.w[2:] == 0).all()
    t.move_row(1, 0)
    assert (t.w[0] == 5).all() and t.h[0] == 0.25
    item = np.dtype(context_dtype).itemsize
    assert t.row_nbytes == 3 * 4 + 2 * 3 * item + 2 * 4
    assert t.nbytes == t.capacity * t.row_nbytes
    assert t.report(2) == {"positions": 24, "contexts": 2 * 6 * item, "node scalars": 16}
    assert file_spec(cols, 2)["ctx"] == ((2, 2, 3), np.dtype(context_dtype))
    shapes = {k: v.shape for k, v in t.state(2).items()}
    assert shapes == {"w": (2, 3), "ctx": (2, 2, 3), "h": (2,), "done": (2,)}


def test_chains_follow_a_removed_node():
    ch = Chains(1, 2)
    a, b, c = ch.stream(0), ch.stream(7), ch.stream(3)
    a.prev, b.prev, c.prev = 4, 9, 1
    ch.node_removed(4, 9)  # node 4 goes, node 9 takes its index
    assert (a.prev, b.prev, c.prev) == (-1, 4, 1)
    ch.node_removed(1, 1)  # the last node itself goes
    assert c.prev == -1
    assert sorted(ch) == [0, 3, 7] and ch.nbytes == 3 * 2 * 4
    with pytest.raises(ValueError, match="chain must be an integer"):
        ch.stream(-1)


def test_gwr_params_and_from_params():
    mem = GWRReplay(4, 2, activation_threshold=0.9, sampling="edge-count", seed=3)
    assert (
        mem.gwr_params
        == GWRParams(**mem.params)
        == GWRParams(activation_threshold=0.9, sampling="edge-count").validated()
    )
    assert mem.params["sampling"] == "edge-count"
    same = GWRReplay.from_params(4, 2, GWRParams(activation_threshold=0.9, sampling="edge-count"), seed=3)
    also = GWRReplay.from_params(4, 2, mem.params, seed=3)
    rng = np.random.default_rng(0)
    for _ in range(50):
        s, a, s2 = rng.random(4), rng.random(2), rng.random(4)
        for m in (mem, same, also):
            m.add(s, a, s2, 0.5, False)
    batch = mem.sample(16)
    for m in (same, also):
        assert m.params == mem.params and list(m.params) == list(mem.params) and len(m) == len(mem)
        np.testing.assert_array_equal(m.positions, mem.positions)
        for x, y in zip(m.sample(16), batch):
            np.testing.assert_array_equal(x, y)
    with pytest.raises(ValueError, match="activation_threshold"):
        GWRReplay.from_params(4, 2, GWRParams(activation_threshold=2.0))
