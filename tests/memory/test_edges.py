"""The edge stores: exact contents through growth, removal, compaction and renaming."""

from __future__ import annotations

import numpy as np
import pytest

from mapreplay.memory.map.edges import SlabGraph
from mapreplay.memory.map.neighbours import NeighbourEdges


def contents(g: SlabGraph, n: int) -> dict[int, list[tuple[int, int]]]:
    return {i: list(zip(g.targets(i).tolist(), g.data["w"][g.slots(i)].tolist())) for i in range(n)}


def test_append_find_remove():
    g = SlabGraph({"w": (np.int32, ())}, node_capacity=4, arena_capacity=4)
    for j in range(5):  # node 0's slab, the arena's last, grows in place 1 -> 2 -> 3 -> 5
        g.append(0, j, w=10 * j)
    assert (g.start[0], g.cap[0], g.used, len(g.nbr)) == (0, 5, 5, 5)  # arena 4 -> 5
    g.append(1, 0, w=7)
    assert (g.start[1], g.cap[1], g.used, len(g.nbr)) == (5, 1, 6, 6)
    assert contents(g, 2) == {0: [(0, 0), (1, 10), (2, 20), (3, 30), (4, 40)], 1: [(0, 7)]}
    assert g.find(0, 3) >= 0 and g.find(0, 9) == -1 and g.find(1, 0) >= 0
    g.remove(0, 1)  # the slab's last edge takes the hole
    assert contents(g, 2)[0] == [(0, 0), (4, 40), (2, 20), (3, 30)]
    assert g.live == 5
    with pytest.raises(KeyError):
        g.remove(0, 1)


def test_compaction_keeps_every_slab():
    g = SlabGraph({"w": (np.float32, (2,))}, node_capacity=8, arena_capacity=8)
    for i in range(6):
        for j in range(i + 1):
            g.append(i, j, w=[i, j])
    before = {i: (g.targets(i).tolist(), g.data["w"][g.slots(i)].tolist()) for i in range(6)}
    g.compact()
    after = {i: (g.targets(i).tolist(), g.data["w"][g.slots(i)].tolist()) for i in range(6)}
    assert before == after
    assert g.used == int(g.cap.sum())


def test_move_node_renames_everything():
    g = SlabGraph({"w": (np.int32, ())}, node_capacity=4)
    g.append(0, 3, w=1)
    g.append(3, 0, w=2)
    g.append(3, 3, w=3)
    g.clear(1)
    g.move_node(3, 1)
    assert contents(g, 4) == {0: [(1, 1)], 1: [(0, 2), (1, 3)], 2: [], 3: []}


def test_state_restore_round_trip():
    g = SlabGraph({"w": (np.int32, ())})
    for i, j in [(0, 1), (1, 2), (2, 0), (0, 2)]:
        g.append(i, j, w=i * 10 + j)
    h = SlabGraph({"w": (np.int32, ())})
    h.restore("x_", g.state("x_", 3), 3, len(g.start))
    assert h.nbytes == g.nbytes
    assert contents(h, 3) == contents(g, 3)
    bad = g.state("x_", 3)
    bad["x_nbr"][bad["x_start"][2]] = 7  # a live edge of node 2
    with pytest.raises(ValueError, match="do not exist"):
        SlabGraph({"w": (np.int32, ())}).restore("x_", bad, 3, 3)


def test_neighbour_edges_age_and_prune():
    nb = NeighbourEdges()
    nb.connect(0, 1)
    nb.connect(0, 2)
    assert sorted(nb.neighbours(0).tolist()) == [1, 2] and nb.neighbours(2).tolist() == [0]
    assert nb.age_and_prune(0, max_age=1) == []  # ages 1, 1
    nb.connect(0, 1)  # reset to 0
    assert nb.age_and_prune(0, max_age=1) == [2]  # ages 1, 2: the edge to 2 goes
    assert nb.neighbours(0).tolist() == [1] and nb.degree(2) == 0 and nb.count == 1
    nb.connect(2, 1)  # reuses the released record
    assert nb.used == 2 and nb.count == 2 and nb.n_free == 0
    assert nb.disconnect(1, 2) and not nb.disconnect(1, 2)


def test_slab_moves_leave_dead_slots_until_compaction():
    g = SlabGraph({"w": (np.int32, ())}, node_capacity=4, arena_capacity=2)
    g.append(0, 1, w=1)  # node 0: slots [0, 1)
    g.append(1, 0, w=2)  # node 1: slots [1, 2)
    g.append(0, 2, w=3)  # node 0 is not last: its slab moves to [2, 4), slot 0 is dead
    assert (int(g.start[0]), int(g.cap[0]), g.used, len(g.nbr)) == (2, 2, 4, 4)
    assert g.nbr.tolist() == [-1, 0, 1, 2]
    g.append(1, 2, w=4)  # no room: one dead slot against 3 live (>= 1/8): compact
    assert contents(g, 2) == {0: [(1, 1), (2, 3)], 1: [(0, 2), (2, 4)]}
    # packed: node 0 at [0, 2), node 1 at [2, 3), which is now last and grows in place
    assert (int(g.start[0]), int(g.start[1]), int(g.cap[1]), g.used, len(g.nbr)) == (0, 2, 2, 4, 4)
    assert g.used_nbytes(2) == 2 * 12 + 4 * 8 and g.nbytes == 4 * 12 + 4 * 8


def test_neighbour_records_move_and_persist():
    nb = NeighbourEdges(node_capacity=4, edge_capacity=2)
    nb.connect(0, 3)
    nb.connect(3, 1)
    nb.connect(1, 0)  # a third record: the table grows 2 -> 3
    assert len(nb.age) == 3 and nb.nbytes == 4 * 4 + 3 * 20 and nb.used_nbytes(4) == 4 * 4 + 3 * 20
    nb.disconnect(0, 1)
    nb.move_node(3, 2)  # node 3 becomes node 2
    assert sorted(nb.neighbours(2).tolist()) == [0, 1] and nb.neighbours(3).tolist() == []
    back = NeighbourEdges()
    back.restore(nb.state(4), 4, 4)
    assert back.count == 2 and sorted(back.neighbours(2).tolist()) == [0, 1] and back.n_free == 1
    broken = nb.state(4)
    broken["nb_next"][broken["nb_head"][2]] = broken["nb_head"][2]  # a list that loops
    with pytest.raises(ValueError, match="broken"):
        NeighbourEdges().restore(broken, 4, 4)
