"""The GWR-R file: one ``.npz`` (no pickle) holding a whole map, its random state included.

Format version 2 (what :func:`save` writes; ``docs/architecture.md`` lists every member):

- the node columns of :mod:`~mapreplay.memory.map.nodes` (``w``, ``ctx``, ``h``, ``done``), ``n`` rows;
- the sampler's index (:mod:`~mapreplay.memory.map.samplers`): ``src_list``, ``trans_src``;
- the chains: ``chain_id``, ``chain_prev``, ``chain_has_last``, ``chain_last``, ``chain_context``;
- temporal edges ``t_*`` (:mod:`~mapreplay.memory.map.edges`), neighbourhood edges ``nb_*``
  (:mod:`~mapreplay.memory.map.neighbours`), search cells ``cell_*`` (:mod:`~mapreplay.memory.map.search`);
- a JSON header: kind, version, dimensions, parameters, counts, capacities, random state.

Format 1 (positions and contexts in one float32 table, neighbourhood edges in slabs, no search
cells) is migrated on load. :func:`load` checks every header field, every member's declared shape
and dtype and every capacity before anything is allocated, and refuses every value ``add`` would.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from mapreplay.memory.base import (
    MemoryFile,
    MemoryFileError,
    capacity_bound,
    check_dim,
    check_format_version,
    header_int,
    open_npz,
    require_values,
    rng_from_json,
    rng_state_json,
    save_npz_atomic,
)
from mapreplay.memory.checks import FLOAT16_MAX
from mapreplay.memory.map.edges import SlabGraph
from mapreplay.memory.map.neighbours import NeighbourEdges
from mapreplay.memory.map.nodes import FIRST_CAPACITY, NodeTable, file_spec, node_columns
from mapreplay.memory.map.samplers import make_sampler
from mapreplay.memory.map.search import CellIndex
from mapreplay.memory.map.storage import FIRST_CELLS, first_capacities

# the map class (mapreplay.memory.gwr.GWRReplay) is passed in: this module sits below it
GWRReplay = Any

FORMAT_VERSION = 2  # 1: positions and contexts in one float32 table, slab neighbour edges
STORED_LIMIT = 1.5e38  # a loaded map's stored values: any difference of two stays below 3.4e38


def save(mem: GWRReplay, path: str | os.PathLike[str]) -> None:
    """Write ``mem`` atomically to ``path`` (.npz), format :data:`FORMAT_VERSION`."""
    meta, arrays = state(mem)
    save_npz_atomic(path, meta, arrays)


def state(mem: GWRReplay) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """The header and the arrays of ``mem``'s file (another memory's file may hold them: the
    coverage memory's map)."""
    n = mem.n
    arrays = mem.nodes.state(n)
    arrays.update(mem.sampler.state())
    arrays.update(mem._chains.state())
    arrays.update(mem.temporal.state("t_", n))
    arrays.update(mem.neighbours.state(n))
    arrays.update(mem.cells.state(n))
    meta = {
        "kind": mem.KIND,
        "version": FORMAT_VERSION,
        "state_dim": mem.state_dim,
        "action_dim": mem.action_dim,
        "params": mem.params,
        "n": n,
        "n_transitions": mem._n_trans,
        # capacities, so that a loaded memory grows (and reports nbytes) as this one would
        "node_capacity": mem.nodes.capacity,
        "trans_capacity": mem.sampler.index_capacity,
        "rng": rng_state_json(mem.rng),
    }
    if mem.reserved is not None:
        meta["reserved"] = list(mem.reserved)
    return meta, arrays


def load(cls: type[GWRReplay], path: str | os.PathLike[str]) -> GWRReplay:
    """The map :func:`save` wrote to ``path`` (any format version this code knows)."""
    with open_npz(path, cls.KIND) as f:
        mem = read(cls, path, f)
        f.check_members()
        return mem


def read(cls: type[GWRReplay], path: Any, f: MemoryFile, meta: dict[str, Any] | None = None,
         reserved: tuple[int, int, int] | None = None) -> GWRReplay:  # fmt: skip
    """The map in ``f``, whose header is ``meta`` (the file's own by default); ``reserved``: the
    fixed capacities it must have been saved with (:meth:`GWRReplay.reserve`), which replace
    the growth policy's bounds."""
    meta = f.meta if meta is None else meta
    version = check_format_version(path, meta, "GWRReplay", FORMAT_VERSION)
    # -- the header -------------------------------------------------------------------------
    try:
        d = check_dim("state_dim", meta.get("state_dim"))
        A = check_dim("action_dim", meta.get("action_dim"))
        params = meta.get("params")
        if not isinstance(params, dict):
            raise ValueError(f"header field 'params' must be an object; got {params!r}")
        probe = cls(1, 1, **params)  # the keywords, judged as the constructor judges them
        n = header_int(meta, "n", 2)  # a map starts with 2 nodes and never has fewer
        n_trans = header_int(meta, "n_transitions", 0, 2**62)
        node_cap = header_int(meta, "node_capacity", 0)
        trans_cap = header_int(meta, "trans_capacity", 0)
        rng = rng_from_json(meta.get("rng"))
    except (KeyError, TypeError, ValueError) as exc:
        raise MemoryFileError(f"{str(path)!r} has an invalid GWRReplay header ({exc})") from exc
    K, p = probe.K, probe.params
    ctx_dtype = probe.nodes.ctx.dtype
    per_transition = probe.sampler.per_transition  # edge-count keeps a transition index
    removal = p["remove_isolated_nodes"]  # the only way a map's contents shrink
    # -- every member's declared shape and dtype, before any is read -------------------------
    f.require({"chain_id": (None,), "t_nbr": (None,), "nb_age": (None,)})
    n_chain, used, records = (f.declared[k].shape[0] for k in ("chain_id", "t_nbr", "nb_age"))
    i32, i64, f32 = np.int32, np.int64, np.float32
    spec = file_spec(node_columns(d, K, ctx_dtype), n)  # w, ctx, h, done
    spec.update({
        "src_list": ((None,), i32), "trans_src": ((None,), i32),
        "chain_id": ((n_chain,), i64), "chain_prev": ((n_chain,), i64),
        "chain_has_last": ((n_chain,), bool),
        "chain_last": ((n_chain, d), f32), "chain_context": ((n_chain, K, d), f32),
        "t_start": ((n,), i32 if version >= 2 else i64), "t_deg": ((n,), i32), "t_cap": ((n,), i32),
        "t_nbr": ((used,), i32), "t_count": ((used,), i32), "t_action": ((used, A), f32),
        "t_reward": ((used,), f32), "t_arena": ((), i64),
    })  # fmt: skip
    if version == 1:
        f.known("nb_free", "nb_capacity")  # format 1's edge-id free list: rebuilt on migration
        f.require({"nb_nbr": (None,)})
        nb_used = f.declared["nb_nbr"].shape[0]
        spec.update({
            "out_total": ((n,), i64), "nb_start": ((n,), i64), "nb_deg": ((n,), i32),
            "nb_cap": ((n,), i32),
            "nb_nbr": ((nb_used,), i32), "nb_eid": ((nb_used,), i32), "nb_age": ((records,), i32),
            "nb_arena": ((), i64),
        })  # fmt: skip
    else:
        f.require({"cell_head": (None,)})
        k = f.declared["cell_head"].shape[0]
        spec.update({
            "nb_head": ((n,), i32), "nb_ends": ((records, 2), i32), "nb_next": ((records, 2), i32),
            "nb_age": ((records,), i32), "nb_meta": ((3,), i64),
            "cell_of": ((n,), i32), "cell_next": ((n,), i32), "cell_head": ((k,), i32),
            "cell_capacity": ((), i64), "cell_centres": ((k, K + 1, d), np.float64),
            "cell_radii": ((k, K + 1), np.float64), "cell_count": ((k,), i32), "cell_moves": ((k,), i32),
        })  # fmt: skip
    # read: each member's declared size matches its bytes in the file, so this reads at most
    # the file's size; the memory's own arrays are allocated only below, once bounded
    arrays = dict(f.read({k: v[0] for k, v in spec.items()}, {k: v[1] for k, v in spec.items()}))
    try:
        if reserved is not None:
            node_cap, trans_cap = _reserved_capacities(path, arrays, version, n, node_cap, trans_cap,
                                                       reserved)  # fmt: skip
        else:
            first = first_capacities(d, K, ctx_dtype)
            node_cap, trans_cap = _capacities(path, arrays, version, n, n_trans, node_cap, trans_cap,
                                              per_transition, removal, first)  # fmt: skip
        _check_values(path, arrays, ctx_dtype)
        mem = cls(d, A, **params)
        # the new map's own first nodes and cells go before the file's are allocated
        columns, cells = mem.nodes.columns, mem.cells.head.shape[0]
        mem.nodes, mem.cells = NodeTable(columns, 0), CellIndex(K + 1, d, 0, 0)
        mem.nodes = NodeTable(columns, node_cap)
        mem.n = n
        mem.nodes.restore(arrays, n)
        mem.temporal.restore("t_", arrays, n, node_cap)
        T = mem.temporal
        live, _ = T.live_slots()
        counts = T.data["count"][live]
        if len(counts) and counts.min() < 1:
            raise ValueError(f"array 't_count' must be at least 1 on every edge (it counts transitions); "
                             f"it holds {int(counts.min())}")  # fmt: skip
        if version == 1:
            T.compact(tight=True)
            mem.neighbours = NeighbourEdges.from_pairs(_v1_neighbour_pairs(arrays, n), n, node_cap)
        else:
            mem.neighbours.restore(arrays, n, node_cap)
            live_age = mem.neighbours.age[mem.neighbours.live_records(n)]
            rule = f"must lie in [0, max_edge_age = {p['max_edge_age']}] on every live edge"
            require_values(path, "nb_age", live_age, 0, p["max_edge_age"], rule)
        counts = T.data["count"][T.live_slots()[0]]  # (format 1: compacted, same order)
        out = np.bincount(T.sources(), counts, minlength=n)[:n].astype(np.int64)
        if version == 1 and not np.array_equal(arrays["out_total"], out):
            raise ValueError("edge counts do not match the stored totals")
        if int(out.sum()) != n_trans:
            raise ValueError("edge counts do not add up to the number of transitions")
        mem.sampler = make_sampler(p["sampling"], node_cap)
        mem.sampler.restore(arrays, n, out, trans_cap)
        mem._n_trans = n_trans
        mem.cells = CellIndex(K + 1, d, node_cap, cells if version == 1 else 0)
        if version == 1:  # format 1 had no search cells: build them, node by node
            _build_cells(mem, n)
        else:
            mem.cells.restore(arrays, n, node_cap)
            if not mem.cells.covers(mem._nodes(), n):
                raise ValueError("the search cells' radii do not cover their members")
        mem._chains.restore(arrays, n)
        mem.rng = rng
        if reserved is not None:
            mem.reserve(*reserved)  # (allocated at these sizes above: this sets the limits)
    except (ValueError, IndexError) as exc:
        if isinstance(exc, MemoryFileError):
            raise
        raise MemoryFileError(f"{str(path)!r} is not a consistent GWRReplay file ({exc})") from exc
    return mem


def _build_cells(mem: GWRReplay, n: int) -> None:
    """Put nodes 0..n-1 into search cells as if they had been inserted in that order."""
    nodes, w, ctx = mem._nodes(), mem.nodes.w, mem.nodes.ctx
    for j in range(n):
        T = np.concatenate([w[j][None], ctx[j].astype(np.float32)]).astype(np.float64)
        cell = int(mem.cells.search(T, nodes, mem.alpha)[3]) if j else 0
        mem.cells.insert(j, cell, nodes, mem.alpha, j + 1)


def _v1_neighbour_pairs(arrays: dict[str, np.ndarray], n: int) -> list[tuple[int, int, int]]:
    """Format 1's neighbourhood edges (a slab graph listing each edge at both ends, with an
    edge id into an age table) as ``(i, j, age)``, once each."""
    g = SlabGraph({"eid": (np.int32, ())})
    g.restore("nb_", arrays, n, n)
    slots, _ = g.live_slots()
    src, dst, eid = g.sources(), g.nbr[slots], g.data["eid"][slots]
    age = arrays["nb_age"]
    if len(eid) and (eid.min() < 0 or eid.max() >= len(age)):
        raise ValueError("neighbourhood edges refer to unknown edge ids")
    once = src < dst
    return [(int(i), int(j), int(age[e])) for i, j, e in zip(src[once], dst[once], eid[once])]


def _capacities(
    path: Any, arrays: dict[str, np.ndarray], version: int, n: int, n_trans: int, node_cap: int,
    trans_cap: int, per_transition: bool, removal: bool, first: tuple[int, int],
) -> tuple[int, int]:  # fmt: skip
    """The node and transition-index capacities to load with, after every capacity the file
    claims is checked against what the growth policy can have given its contents
    (:func:`~mapreplay.memory.base.capacity_bound`); ``arrays``' arena and record capacities are
    replaced by the ones to load with. A claim above the bound is refused, except where the map
    can have shrunk since it grew (``remove_isolated_nodes``: nodes and their transitions go),
    where it is lowered to the bound: a loaded map never holds more than its contents justify.
    ``first``: the map's first nodes and cells (:func:`~mapreplay.memory.map.storage.first_capacities`);
    a file written before they depended on the states' size (64 nodes, 4 cells) claims up to
    ``older``, which is accepted and lowered to the bound too."""

    def bounded(
        name: str, claim: int, need: int, bound: int, shrinks: bool, what: str, older: int = 0
    ) -> int:  # fmt: skip
        if not need <= claim < 2**31:
            raise MemoryFileError(f"{str(path)!r}: {name} is {claim}, which does not fit {need} {what} "
                                  "(expected at least that, below 2**31)")  # fmt: skip
        if claim <= bound:
            return claim
        if shrinks or claim <= older:
            return bound
        raise MemoryFileError(
            f"{str(path)!r}: {name} is {claim}, more than the growth policy gives {need} {what} "
            f"(at most {max(bound, older)}); the file is damaged"
        )

    used = len(arrays["t_nbr"])
    arena = int(arrays["t_arena"])
    if version == 1:  # format 1 doubled its arrays; migration packs them: load only what is held
        bounded("array 't_arena'", arena, used, 2**31 - 1, True, "edge slots")
        nb_arena = int(arrays["nb_arena"])
        bounded("array 'nb_arena'", nb_arena, len(arrays["nb_nbr"]), 2**31 - 1, True, "edge slots")
        arrays["t_arena"] = np.array(used, np.int64)
        arrays["nb_arena"] = np.array(len(arrays["nb_nbr"]), np.int64)
        return n, n_trans * per_transition
    # nodes: from the first capacity, grown to hold n (never fewer, unless nodes were removed)
    node_cap = bounded("header field 'node_capacity'", node_cap, n, capacity_bound(first[0], n), removal,
                       "nodes", capacity_bound(FIRST_CAPACITY, n))  # fmt: skip
    # transition index (edge-count only): from FIRST_CAPACITY, grown to hold n_trans
    if per_transition:
        trans_cap = bounded("header field 'trans_capacity'", trans_cap, n_trans,
                            capacity_bound(FIRST_CAPACITY, n_trans), removal, "transitions")  # fmt: skip
    elif trans_cap != 0:
        raise MemoryFileError(f"{str(path)!r}: header field 'trans_capacity' is {trans_cap}; a map that "
                              "samples uniform-node keeps no transition index (0)")  # fmt: skip
    # temporal arena: from 16 slots. A grow needs the slots in use plus the moving slab's new
    # size; in use are the slabs (S = sum of t_cap) and dead slots that slab moves left
    # behind, at most 2 S (a slab grows by at least 1.5 at each move, so the slabs a node left
    # add up to at most twice the one it has); so need <= 3 S, and S never falls without removal
    S = int(arrays["t_cap"].astype(np.int64).sum())
    arena = bounded("array 't_arena'", arena, used, max(used, capacity_bound(16, 3 * S)), removal,
                    f"edge slots in slabs of {S}")  # fmt: skip
    arrays["t_arena"] = np.array(arena, np.int64)
    # neighbourhood records: from 16, grown to hold every record ever handed out (all saved)
    records = len(arrays["nb_age"])
    meta = arrays["nb_meta"].copy()
    meta[0] = bounded("array 'nb_meta' (its capacity)", int(meta[0]), records, capacity_bound(16, records),
                      False, "edge records")  # fmt: skip
    arrays["nb_meta"] = meta
    # search cells: from the first capacity, grown to hold every cell ever made (never dropped)
    k = len(arrays["cell_head"])
    claim, older = int(arrays["cell_capacity"]), capacity_bound(FIRST_CELLS, k)
    cells = bounded("array 'cell_capacity'", claim, max(k, 1), capacity_bound(first[1], k), False,
                    "search cells", older)  # fmt: skip
    arrays["cell_capacity"] = np.array(cells, np.int64)
    return node_cap, trans_cap


def _reserved_capacities(
    path: Any, arrays: dict[str, np.ndarray], version: int, n: int, node_cap: int, trans_cap: int,
    reserved: tuple[int, int, int],
) -> tuple[int, int]:  # fmt: skip
    """A reserved map's capacities: exactly the reserved ones, holding what the file holds."""
    nodes, records, cells = reserved
    problem = None
    if version < 2:
        problem = "a reserved map is of format 2 or later"
    elif node_cap != nodes or not n <= nodes:
        problem = f"node_capacity {node_cap} with {n} nodes is not the reserved {nodes}"
    elif int(arrays["nb_meta"][0]) != records or len(arrays["nb_age"]) > records:
        problem = f"the edge records do not fit the reserved {records}"
    elif int(arrays["cell_capacity"]) != cells or len(arrays["cell_head"]) > cells:
        problem = f"the search cells do not fit the reserved {cells}"
    elif trans_cap != 0 or len(arrays["t_nbr"]) != 0 or int(arrays["t_arena"]) != 16:
        problem = "a reserved map links no transitions (trans_capacity 0, an empty arena of 16 slots)"
    if problem:
        raise MemoryFileError(f"{str(path)!r}: {problem}")
    return node_cap, trans_cap


def _check_values(path: Any, arrays: dict[str, np.ndarray], ctx_dtype: np.dtype) -> None:
    """Every stored value within what add accepts or what the map's updates make of it."""
    half = ctx_dtype == np.float16
    lim = FLOAT16_MAX if half else STORED_LIMIT  # positions and chain contexts feed the contexts
    rule = f"must be finite and within +-{lim:g}" + (" (float16 contexts)" if half else "")
    for name in ("w", "ctx", "chain_last", "chain_context"):
        require_values(path, name, arrays[name], -lim, lim, rule)
    for name in ("t_action", "t_reward"):
        require_values(path, name, arrays[name], -STORED_LIMIT, STORED_LIMIT,
                       f"must be finite and within +-{STORED_LIMIT:g}")  # fmt: skip
    # h stays in [0, 1] (check_params; h reaches 0 when kappa = 1); done estimates average 0/1
    require_values(path, "h", arrays["h"], 0.0, 1.0, "(habituation) must lie in [0, 1]")
    require_values(path, "done", arrays["done"], 0.0, 1.0, "(done estimates) must lie in [0, 1]")
