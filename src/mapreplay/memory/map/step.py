"""One input of Algorithm 2 in one compiled call: the search, the insertion or the update, the
neighbourhood edges, the temporal edge with its action and reward, the sampling index and the
chain's next context (:func:`step`).

It does, in the same order and with the same arithmetic, what
:meth:`~mapreplay.memory.gwr.GWRReplay._input_python` does, except where a structure would have
to grow (the node table, the search cells, the edge records, the temporal arena, the transition
index) or a reserved map's search cell be emptied: it finds that out after the search, before it
changes anything, and returns ``SLOW``; the map then does that input in Python from the search's
result. Both paths make the same map (tested, and on the recorded streams:
``benchmarks/check_identity.py``). Removing isolated nodes (``remove_isolated_nodes``) stays in
Python: the kernel hands back the other ends of the edges it pruned.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from mapreplay.memory.map.adapt import adapt, to_half
from mapreplay.memory.map.edges import append_edge, find_slot, slab_room
from mapreplay.memory.map.neighbours import (
    age_and_prune_edges,
    connect_edge,
    find_edge,
    list_neighbours,
    room_for_edge,
    unlink_all,
    unlink_edge,
)
from mapreplay.memory.map.samplers import link_source
from mapreplay.memory.map.search.cells import MIN_SPLIT, link, nearest_cell, search_cells, split
from mapreplay.memory.map.search.cells import moved as cells_moved
from mapreplay.memory.map.search.distance import brute_force, consider, next_context
from mapreplay.memory.map.search.index import MIN_CELLS, POOR_CELLS
from mapreplay.memory.map.search.nodetree import DIRTY, DIRTY_AT, NODES_AT, POOR, SEARCHES, WINDOW
from mapreplay.memory.map.search.tree import tree_search
from mapreplay.memory.map.search.treeops import add_dirty
from mapreplay.memory.map.search.treeops import moved as tree_moved

DONE, SLOW = 0, 1
# consts (float64): a_T, h_T, strict (0/1), authors (0/1), phi, max_age, brute (0/1)
# consts32 (float32): eps_b, eps_n, tau_b kappa, tau_b, tau_n kappa, tau_n, phi, beta
A_T, H_T, STRICT, AUTHORS, PHI, MAX_AGE, BRUTE = range(7)


@numba.njit(cache=True)
def isqrt(n):
    """``math.isqrt`` (which numba lacks) for n >= 0."""
    r = int(math.sqrt(n))
    while r * r > n:
        r -= 1
    while (r + 1) * (r + 1) <= n:
        r += 1
    return r


@numba.njit(cache=True)
def bmus(T, w, ctx32, ctx16, half, alpha, n, brute, cells, tree, hint=-1):
    """Line 5: the two best nodes and the best's distance, by brute force, through the node tree
    or through the cells (the map's search; :mod:`~mapreplay.memory.map.search`). The tree's
    search starts from node ``hint`` (the chain's previous BMU, -1: none): on a trajectory it is
    near the input, so it lowers the bar before the search starts (exact either way)."""
    centres, radii, head, nxt, count, moves, cell_of, cmeta = cells
    A, maxnorm, lo, hi, lstart, snode, spos, keys, dirty, dkeys, tmeta, depth = tree
    if brute:
        return brute_force(T, w, ctx32, ctx16, half, alpha, n)
    if len(spos):
        best = np.array([-1.0, -1.0, math.inf, math.inf])
        if 0 <= hint < n:
            consider(hint, T, w, ctx32, ctx16, half, alpha, best)
        tree_search(T, w, ctx32, ctx16, half, alpha, A, maxnorm, lo, hi, lstart, snode, keys, dirty, dkeys,
                    tmeta[DIRTY], depth, best)  # fmt: skip
        return int(best[0]), int(best[1]), best[2]
    b, s, dist, opened = search_cells(T, w, ctx32, ctx16, half, alpha, centres, radii, head, nxt, cell_of,
                                      cmeta[0], n)  # fmt: skip
    if cmeta[0] >= MIN_CELLS:  # (whether the cells prune little: NodeTree.due)
        tmeta[SEARCHES] += 1
        tmeta[POOR] += opened > cmeta[0] // POOR_CELLS
    return b, s, dist


@numba.njit(cache=True)
def _fits(insert, b, s, prev, has_link, T, n, cap_nodes, authors, cells, tree, nb, temporal, sampler, room):
    """Whether this input changes only what the kernel can change (no structure grows, and b's
    neighbours fit ``room``); and, for an insertion, the cell the new node joins."""
    centres, radii, head, nxt, count, moves, cell_of, cmeta = cells
    nb_head, ends, nb_nxt, age, nb_meta, max_records = nb
    start, deg, cap, nbr, t_meta, t_count, t_action, t_reward = temporal
    src_list, trans_src, s_meta = sampler
    cell = -1
    j = b
    if insert:
        j = n  # the new node
        if n == cap_nodes:
            return False, cell
        if len(tree[6]) and tree[10][DIRTY] == len(tree[8]):
            return False, cell
        cell = nearest_cell(T, centres, cmeta[0])
        if count[cell] + 1 > max(MIN_SPLIT, isqrt(n + 1) // 2):  # it will split: a free cell?
            if cmeta[0] == len(head) or (cmeta[2] >= 0 and cmeta[0] >= cmeta[2]):
                return False, cell
        if not authors:  # two new edges (r - b, r - s): simulate the records they take
            if not room_for_edge(nb_head, ends, nb_nxt, age, nb_meta, max_records, n, b, True):
                return False, cell
            free, used = nb_meta[1], nb_meta[0]
            if free >= 0:
                free = nb_nxt[free, 0]
            elif used < len(age):
                used += 1
            if free < 0 and used == len(age) and (max_records < 0 or len(age) < max_records):
                return False, cell
        elif not room_for_edge(nb_head, ends, nb_nxt, age, nb_meta, max_records, b, s, True):
            return False, cell
    else:
        if not authors and not room_for_edge(nb_head, ends, nb_nxt, age, nb_meta, max_records, b, s, True):
            return False, cell
        if list_neighbours(nb_head, ends, nb_nxt, b, room[: len(room) - 2]) < 0:  # (b - s may be new)
            return False, cell
    if has_link and prev >= 0:
        if (insert or find_slot(start, deg, nbr, prev, j) < 0) and not slab_room(
            start, deg, cap, nbr, t_meta, prev
        ):
            return False, cell
        if len(trans_src) and s_meta[1] == len(trans_src):
            return False, cell
    return True, cell


@numba.njit(cache=True)
def step(x, C, has_link, action, reward, done, prev, consts, consts32, nodes, counts, alpha, cells, tree, nb,
         temporal, sampler, scratch):  # fmt: skip
    """Input ``x`` (float32) with the chain's context ``C`` (float32, replaced by the next input's)
    and, if ``has_link``, the transition's action, reward and done, linked from node ``prev``
    (-1: none). Returns (status, b, s, dist_b, node, due): ``node`` is the chain's BMU now (the
    node inserted, or b), ``due`` whether the node tree may need building (NodeTree.due);
    ``scratch[0]`` is the number of edges pruned from b, their other ends listed after it
    (``scratch`` also holds b's neighbours on the way: an update of a node with more neighbours
    than it holds goes the Python way)."""
    w, ctx32, ctx16, half, h, done_est = nodes
    centres, radii, head, nxt, count, moves, cell_of, cmeta = cells
    A, maxnorm, lo, hi, lstart, snode, spos, keys, dirty, dkeys, tmeta, depth = tree
    nb_head, ends, nb_nxt, age, nb_meta, max_records = nb
    start, deg, cap, nbr, t_meta, t_count, t_action, t_reward = temporal
    src_list, trans_src, s_meta = sampler
    K, d = C.shape
    n = counts[0]
    target = np.empty((K + 1, d), np.float32)
    target[0] = x
    target[1:] = C
    T = target.astype(np.float64)
    b, s, dist = bmus(T, w, ctx32, ctx16, half, alpha, n, consts[BRUTE] != 0, cells, tree, prev)  # line 5
    scratch[0] = 0
    h_b = np.float64(h[b])
    habituated = h_b < consts[H_T] if consts[STRICT] else h_b <= consts[H_T]
    insert = math.exp(-dist) < consts[A_T] and habituated  # line 6
    authors = consts[AUTHORS] != 0
    room = scratch[1:]
    ok, cell = _fits(
        insert, b, s, prev, has_link, T, n, len(h), authors, cells, tree, nb, temporal, sampler, room
    )
    if not ok:
        return SLOW, b, s, dist, -1, False
    dn = done if has_link else 0.0
    if insert:  # line 7: w_r = x, c_r = C, h_r = 1, d_r = d_t (Eq. 2)
        node = n
        w[node] = x
        for k in range(K):
            for i in range(d):
                if half:
                    ctx16[node, k, i] = to_half(C[k, i])
                else:
                    ctx32[node, k, i] = C[k, i]
        h[node] = 1.0
        done_est[node] = dn
        counts[0] = n + 1
        cmeta[1] = n + 1
        if len(spos):
            add_dirty(node, w, ctx32, ctx16, half, A, maxnorm, spos, dirty, dkeys, tmeta)
        link(node, cell, w, ctx32, ctx16, half, centres, radii, head, nxt, count, cell_of)
        if count[cell] > max(MIN_SPLIT, isqrt(n + 1) // 2):
            new = cmeta[0]
            cmeta[0] = new + 1
            split(cell, new, w, ctx32, ctx16, half, alpha, centres, radii, head, nxt, count, cell_of)
            moves[cell] = 0
            moves[new] = 0
        if authors:  # their code: r gets no edge, and the edge b - s is made, not dropped
            room_for_edge(nb_head, ends, nb_nxt, age, nb_meta, max_records, b, s, False)
            connect_edge(nb_head, ends, nb_nxt, age, nb_meta, b, s)
        else:  # line 8
            room_for_edge(nb_head, ends, nb_nxt, age, nb_meta, max_records, node, b, False)
            connect_edge(nb_head, ends, nb_nxt, age, nb_meta, node, b)
            room_for_edge(nb_head, ends, nb_nxt, age, nb_meta, max_records, node, s, False)
            connect_edge(nb_head, ends, nb_nxt, age, nb_meta, node, s)
            e = find_edge(nb_head, ends, nb_nxt, b, s)
            if e >= 0:
                unlink_edge(nb_head, ends, nb_nxt, nb_meta, e)
    else:
        node = b
        if authors:  # their code: line 11 removes the edge b - s
            e = find_edge(nb_head, ends, nb_nxt, b, s)
            if e >= 0:
                unlink_edge(nb_head, ends, nb_nxt, nb_meta, e)
        else:  # line 11: create or reset (age 0)
            room_for_edge(nb_head, ends, nb_nxt, age, nb_meta, max_records, b, s, False)
            connect_edge(nb_head, ends, nb_nxt, age, nb_meta, b, s)
        # lines 12 and 15: b and its neighbours move, then habituate
        m = list_neighbours(nb_head, ends, nb_nxt, b, room)
        nbrs = room[:m]
        adapt(b, nbrs, target, w, ctx32, ctx16, half, h, consts32[0], consts32[1], consts32[2], consts32[3],
              consts32[4], consts32[5])  # fmt: skip
        room[m] = b
        js = room[: m + 1]
        if len(spos):
            tree_moved(js, w, ctx32, ctx16, half, A, maxnorm, lo, hi, lstart, spos, keys, dkeys)
        cells_moved(js, w, ctx32, ctx16, half, centres, radii, head, nxt, count, moves, cell_of)
        if has_link:  # line 13, Eq. 1: d_b <- phi d_t + (1 - phi) d_b, as numpy rounds it
            phi = consts[PHI]
            done_est[b] = np.float32(np.float32(phi * dn) + np.float32(np.float32(1.0 - phi) * done_est[b]))
    if has_link and prev >= 0:  # lines 9c / 13, Eqs. 3-5
        first = deg[prev] == 0
        slot = find_slot(start, deg, nbr, prev, node)
        if slot < 0:
            append_edge(start, deg, cap, nbr, t_meta, t_count, t_action, t_reward, prev, node, action, reward)
        else:
            phi32 = consts32[6]
            one_minus = np.float32(1.0) - phi32
            t_count[slot] += 1
            for i in range(len(action)):
                t_action[slot, i] = phi32 * action[i] + one_minus * t_action[slot, i]
            t_reward[slot] = phi32 * np.float32(reward) + one_minus * t_reward[slot]
        link_source(src_list, trans_src, s_meta, prev, first)
        counts[1] += 1
    if K:  # line 17: the context of the chain's next input, from node's values now
        next_context(w, ctx32, ctx16, half, node, consts32[7], C)
    if not insert:
        if authors:  # their code: each neighbour update removed its edge
            unlink_all(nb_head, ends, nb_nxt, nb_meta, b)
        else:  # line 14: age b's edges, drop old ones (their other ends go to out)
            scratch[0] = age_and_prune_edges(
                nb_head, ends, nb_nxt, age, nb_meta, b, int(consts[MAX_AGE]), room
            )
    n = counts[0]
    if len(spos):  # the node tree to build again (NodeTree.due)
        due = tmeta[DIRTY] >= tmeta[DIRTY_AT] or n >= tmeta[NODES_AT]
    else:
        due = n >= tmeta[NODES_AT] and tmeta[SEARCHES] >= WINDOW
    return DONE, b, s, dist, node, due
