"""The coverage memory's map: the project's GWR with no contexts (a state's region is where it
lies, not how the agent got there), reserved at a fixed size for ``max_nodes`` nodes
(:meth:`~mapreplay.memory.gwr.GWRReplay.reserve`), and the bytes that the choice of rows
(:mod:`~mapreplay.memory.coverage.choice`) holds, fixed from the start but for its row index."""

from __future__ import annotations

from typing import Any

from mapreplay.memory.checks import is_integer
from mapreplay.memory.coverage.node_rows import NodeRows
from mapreplay.memory.gwr import GWRReplay
from mapreplay.memory.map.storage import first_capacities

ROWS_PER_NODE = 16  # max_nodes = capacity // 16 by default
EDGES_PER_NODE = 2  # neighbourhood edge records reserved a node; past them the oldest edge goes
NODES_PER_CELL = 8  # search cells reserved: one per 8 nodes
NEAREST_NBYTES = 4 + 8  # a node's nearest other node (int32) and its distance (float64)
BRUTE_NODES = 16_384  # the map is searched by brute force below this many nodes (brute_search)


def default_max_nodes(capacity: int) -> int:
    return max(2, capacity // ROWS_PER_NODE)


def check_max_nodes(max_nodes: Any) -> int | None:
    if max_nodes is not None and (not is_integer(max_nodes) or not 2 <= max_nodes < 2**30):
        raise ValueError(
            f"max_nodes must be an integer from 2 to 2**30 - 1 (or None: capacity // {ROWS_PER_NODE}); "
            f"got {max_nodes!r}"
        )
    return None if max_nodes is None else int(max_nodes)


def reserved_sizes(max_nodes: int) -> tuple[int, int, int]:
    """The map's fixed capacities for ``max_nodes``: nodes (one more, for the one inserted before
    room is made), neighbourhood edge records, search cells."""
    nodes = max_nodes + 1
    return nodes, max(16, EDGES_PER_NODE * nodes), max(4, nodes // NODES_PER_CELL)


_MAP_BYTES: dict[int, tuple[int, int, int, int]] = {}


def map_nbytes(state_dim: int, max_nodes: int) -> int:
    """The bytes of the map of a coverage memory with ``max_nodes`` (fixed from the start): a
    reserved map's ``nbytes`` is affine in its node, edge-record and cell capacities, so it is
    read off three small maps once per ``state_dim``, exactly."""
    if state_dim not in _MAP_BYTES:

        def measure(nodes: int, edges: int, cells: int) -> int:
            m = new_map(state_dim)
            m.reserve(nodes, edges, cells)
            return m.nbytes

        base = measure(128, 512, 16)
        per_node = measure(129, 512, 16) - base
        per_edge = measure(128, 513, 16) - base
        per_cell = measure(128, 512, 17) - base
        fixed = base - 128 * per_node - 512 * per_edge - 16 * per_cell
        _MAP_BYTES[state_dim] = (fixed, per_node, per_edge, per_cell)
    fixed, per_node, per_edge, per_cell = _MAP_BYTES[state_dim]
    nodes, edges, cells = reserved_sizes(max_nodes)
    return fixed + max(nodes, first_nodes(state_dim)) * per_node + edges * per_edge + cells * per_cell


def first_nodes(state_dim: int) -> int:
    """The nodes a new coverage map has allocated before it is reserved (reserve keeps at least
    those): 64, fewer for large states (:func:`~mapreplay.memory.map.storage.first_capacities`)."""
    return first_capacities(state_dim, 0, "float32")[0]


def choice_full_nbytes(state_dim: int, capacity: int, max_nodes: int | None) -> int:
    """The bytes of the choice for ``capacity`` rows, fixed from the start but for the index of
    rows, which grows with them: that index full, the nearest-node cache, the map."""
    L = max_nodes or default_max_nodes(capacity)
    nodes = max(reserved_sizes(L)[0], first_nodes(state_dim))
    return NodeRows.full_nbytes(capacity, nodes) + NEAREST_NBYTES * nodes + map_nbytes(state_dim, L)


def new_map(
    state_dim: int, seed: Any = 0, activation_threshold: float = 1.0, habituation_threshold: float = 0.8
) -> GWRReplay:
    # plain GWR (no contexts): a state's region is where it lies, not how the agent got there
    return brute_search(
        GWRReplay(
            state_dim,
            1,
            activation_threshold=activation_threshold,
            habituation_threshold=habituation_threshold,
            context_depth=0,
            seed=seed,
        )
    )


def brute_search(m: GWRReplay) -> GWRReplay:
    """``m`` searched by brute force while it has fewer than :data:`BRUTE_NODES` nodes (the same
    nodes as its cells find: both are exact). The map has no contexts, so a pass over its
    positions is contiguous (about 17 ns a node at d = 18), and its reserved cells, never split
    once all are in use, prune little: at 40,000 rows (2,500 nodes) ``add`` took 119 us by brute
    force against 354 us through the cells on bench_memory's walk, and 79 against 112 on
    HalfCheetah's states; at 200,000 rows (12,500 nodes) the two tie (391 us). The cells are kept
    up to date all the same (they are in the file)."""
    m._brute_below = BRUTE_NODES
    return m
