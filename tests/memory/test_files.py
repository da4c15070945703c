"""Memory files a user (or a disk) damages or forges (issue 14, items 3-5): ``load`` allocates no
more than the file's contents justify, refuses what ``add`` would refuse, and touches no global
state; a mutated file either loads into a memory that passes its invariants or is refused with
``MemoryFileError``, never another exception."""

from __future__ import annotations

import io
import json
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from numpy.lib import format as npformat
from test_gwr import check_invariants

from mapreplay import FIFOReplay, GWRReplay, MemoryFileError, ReservoirReplay
from mapreplay.memory.rows import ChainedRows

DATA = Path(__file__).parent / "data"


def walk(mem, steps, seed=0, chains=1, ends=0):
    rng = np.random.default_rng(seed)
    s = rng.normal(size=mem.state_dim)
    for t in range(steps):
        s2 = s + rng.normal(size=mem.state_dim)
        done = bool(ends and t % ends == ends - 1)
        kw = {"chain": t % chains} if chains > 1 else {}
        mem.add(s, rng.uniform(-1, 1, mem.action_dim), s2, float(rng.normal()), done, **kw)
        s = rng.normal(size=mem.state_dim) if done or (ends and t % 7 == 3) else s2


def arrays_of(path) -> dict[str, np.ndarray]:
    with np.load(path) as f:
        return {k: f[k] for k in f.files}


def rewrite(path, meta=None, arrays=None, compressed=False):
    """Rewrite ``path`` with ``meta(dict)`` and ``arrays(dict)`` applied (each changes in place)."""
    a = arrays_of(path)
    m = json.loads(str(a.pop("meta")))
    if meta:
        meta(m)
    if arrays:
        arrays(a)
    (np.savez_compressed if compressed else np.savez)(path, meta=np.array(json.dumps(m)), **a)


def gwr_file(path, **kw) -> GWRReplay:
    """39 nodes, 70 transitions (d = 2, A = 1): node_capacity 64, trans_capacity 80 (edge-count),
    73 arena slots in use of 90 (slabs of 70), 46 neighbourhood records of 47, 1 search cell of 4."""
    mem = GWRReplay(2, 1, sampling="edge-count", max_edge_age=3, seed=0, **kw)
    walk(mem, 70)
    mem.save(path)
    return mem


@pytest.fixture(scope="module")
def warm(tmp_path_factory):
    """Load a map once, so that numba's first use of a kernel (compiling it, or reading it from
    its cache: megabytes) is not counted by the tests that measure what a load allocates."""
    p = tmp_path_factory.mktemp("warm") / "m.npz"
    for kw in ({}, {"context_dtype": "float16"}):
        gwr_file(p, **kw)
        GWRReplay.load(p)


def check_rows(mem) -> None:
    """The FIFO's and the reservoir's invariants."""
    n, cap, rows = len(mem), mem.capacity, mem.rows
    assert 0 <= n <= cap and len(rows) >= n
    if isinstance(mem, FIFOReplay):
        assert 0 <= mem.ptr < cap and (n == cap or mem.ptr == n)
    else:
        assert n == min(mem.seen, cap)
    assert sum(mem.memory_report().values()) == mem.nbytes
    if n:
        b = rows.gather(np.arange(n))
        assert all(np.isfinite(x).all() and x.dtype == np.float32 for x in b)
        assert np.isin(b.dones, (0.0, 1.0)).all()
    if isinstance(rows, ChainedRows):
        m, nf, nb = rows.slots, rows.nf, rows.nb
        assert nf + nb <= m <= cap
        for part in (rows.side_rows[:nf], rows.side_rows[m - nb :]):
            assert (np.diff(part) > 0).all() and ((part >= 0) & (part < n)).all()


# ---------------------------------------------------------------------------------------------
# item 3: no allocation beyond what the contents justify


@pytest.mark.parametrize(
    "field, at_bound, message",
    [
        ("node_capacity", 64, "header field 'node_capacity' is 65, more than the growth policy gives 39 "
                              r"nodes \(at most 64\)"),
        ("trans_capacity", 87, "header field 'trans_capacity' is 88, more than the growth policy gives 70 "
                               r"transitions \(at most 87\)"),
        ("t_arena", 262, "array 't_arena' is 263, more than the growth policy gives 73 edge slots in slabs "
                         r"of 70 \(at most 262\)"),
        ("nb_meta", 57, r"array 'nb_meta' \(its capacity\) is 58, more than the growth policy gives 46 edge "
                        r"records \(at most 57\)"),
        ("cell_capacity", 4, r"array 'cell_capacity' is 5, more than the growth policy gives 2 search cells "
                             r"\(at most 4\)"),
    ],
)  # fmt: skip
def test_capacities_beyond_the_growth_policy_are_refused(field, at_bound, message, tmp_path):
    p = tmp_path / "m.npz"
    mem = gwr_file(p)

    def claim(value):
        gwr_file(p)  # a fresh copy
        if field in ("node_capacity", "trans_capacity"):
            rewrite(p, meta=lambda m: m.update({field: value}))
        elif field == "nb_meta":
            rewrite(p, arrays=lambda a: a["nb_meta"].__setitem__(0, value))
        else:
            rewrite(p, arrays=lambda a: a.update({field: np.array(value, np.int64)}))

    claim(at_bound)
    back = GWRReplay.load(p)  # the largest capacity the growth policy can give: accepted
    check_invariants(back)
    assert back.nbytes >= mem.nbytes
    for value, why in (
        (at_bound + 1, message),
        (2**24, "more than the growth policy"),
        (2**40, "below 2|from 0 to 2147483647"),
    ):
        claim(value)
        with pytest.raises(MemoryFileError, match=why):
            GWRReplay.load(p)


def test_a_map_that_can_shrink_loads_with_the_capacity_its_contents_justify(tmp_path, warm):
    """With node removal a map can be far smaller than the capacity it once grew to: a claim
    above the bound is lowered to it (the issue's 208-node map that loaded holding 2.7 GiB)."""
    p = tmp_path / "m.npz"
    mem = gwr_file(p, remove_isolated_nodes=True)
    rewrite(p, meta=lambda m: m.update(node_capacity=2**24, trans_capacity=2**24))
    rewrite(p, arrays=lambda a: a.update(t_arena=np.array(2**30, np.int64)))
    tracemalloc.start()
    back = GWRReplay.load(p)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert (len(back._h), len(back._trans_src), len(back.temporal.nbr)) == (64, 87, 262)
    assert back.nbytes < 2 * mem.nbytes and peak < 1_000_000
    check_invariants(back)
    walk(back, 10, seed=1)
    back.sample(8)


def npy(shape, dtype, data: bytes) -> bytes:
    """A .npy member whose header declares ``shape`` and ``dtype``, followed by ``data``."""
    out = io.BytesIO()
    header = {"descr": np.dtype(dtype).str, "fortran_order": False, "shape": shape}
    npformat.write_array_header_1_0(out, header)
    return out.getvalue() + data


def rezip(path, replace: dict[str, bytes]):
    with zipfile.ZipFile(path) as z:
        members = {i.filename: z.read(i) for i in z.infolist()}
    members.update({f"{k}.npy": v for k, v in replace.items()})
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)


@pytest.mark.parametrize(
    "member, shape, dtype, message",
    [
        ("w", (2**40, 2), np.float32, r"member 'w' declares shape \(1099511627776, 2\) of float32 "
                                      r"\(8796093022208 bytes\) but holds 312 bytes"),
        ("t_count", (2**62,), np.int32, r"member 't_count' declares shape \(4611686018427387904,\)"),
        ("meta", (), "<U100000000", r"member 'meta' declares shape \(\) of <U100000000 \(400000000 bytes\)"),
    ],
)  # fmt: skip
def test_members_declaring_huge_shapes_are_refused_before_they_are_read(
    member, shape, dtype, message, tmp_path, warm
):
    p = tmp_path / "m.npz"
    gwr_file(p)
    data = {"w": 39 * 2 * 4, "t_count": 73 * 4}.get(member, 4000)
    rezip(p, {member: npy(shape, dtype, b"\0" * data)})
    tracemalloc.start()
    with pytest.raises(MemoryFileError, match=message):
        GWRReplay.load(p)
    assert tracemalloc.get_traced_memory()[1] < 1_000_000
    tracemalloc.stop()


def test_a_header_longer_than_the_limit_is_refused(tmp_path):
    p = tmp_path / "m.npz"
    gwr_file(p)
    text = "x" * (2**20 + 1)
    rezip(p, {"meta": npy((), f"<U{len(text)}", np.array(text).tobytes())})
    with pytest.raises(MemoryFileError, match="the header must be one string of at most 1,048,576 char"):
        GWRReplay.load(p)


def test_a_header_claiming_a_huge_map_is_refused(tmp_path):
    p = tmp_path / "m.npz"
    gwr_file(p)
    rewrite(p, meta=lambda m: m.update(n=2**40))
    with pytest.raises(MemoryFileError, match="header field 'n' must be an integer from 2 to 2147483647"):
        GWRReplay.load(p)
    rewrite(p, meta=lambda m: m.update(n=40))  # members hold 39 nodes
    with pytest.raises(MemoryFileError, match=r"array 'w' has shape \(39, 2\), expected \(40, 2\)"):
        GWRReplay.load(p)
    rewrite(p, meta=lambda m: m.update(n=39, state_dim=10**9))
    with pytest.raises(MemoryFileError, match="state_dim must be at most 65,536"):
        GWRReplay.load(p)


def test_a_small_file_of_compressed_members_is_refused_without_expanding(tmp_path):
    """The issue's 1.4 MB file that expanded to 1.4 GiB: members must be stored, as save writes."""
    p = tmp_path / "f.npz"
    big = 2**20
    mem = FIFOReplay(1, 1, capacity=big)
    mem.add([0.0], [0.0], [1.0], 0.0, False)
    mem.save(p)

    def grow(m):
        m.update(size=big, ptr=0)

    def fill(a):
        fields = ("states", "actions", "next_states", "rewards", "dones")
        a.update({k: np.zeros((big, 1), np.float32) for k in fields})

    rewrite(p, meta=grow, arrays=fill, compressed=True)
    assert p.stat().st_size < 100_000  # 20 MiB of rows
    tracemalloc.start()
    with pytest.raises(MemoryFileError, match="member '[a-z_]+' is compressed; memory files hold stored"):
        FIFOReplay.load(p)
    assert tracemalloc.get_traced_memory()[1] < 1_000_000
    tracemalloc.stop()


def test_compact_fifo_side_slots_beyond_the_growth_policy_are_refused(tmp_path):
    p = tmp_path / "c.npz"
    mem = FIFOReplay(1, 1, capacity=200, compact=True)
    for t in range(50):
        mem.add([t], [0], [t + 1 if t % 3 else 99], 0, False)
    mem.save(p)
    rewrite(p, meta=lambda m: m.update(side_slots=62))  # min(200, capacity_bound(16, 50 rows))
    assert len(FIFOReplay.load(p)) == 50
    for slots in (63, 10**9):
        rewrite(p, meta=lambda m, s=slots: m.update(side_slots=s))
        message = rf"side_slots {slots} is not between 18 .* and 62 \(what the growth policy gives 50 rows"
        with pytest.raises(MemoryFileError, match=message):
            FIFOReplay.load(p)


# ---------------------------------------------------------------------------------------------
# item 4: contents add would refuse


def _set(name, index, value, dtype=None):
    def change(a):
        arr = a[name].astype(dtype) if dtype else a[name].copy()
        arr[index] = value
        a[name] = arr

    return change


def _retype(name, dtype):
    return lambda a: a.update({name: a[name].astype(dtype)})


GWR_DAMAGE = [
    (
        _set("w", (3, 1), np.nan),
        r"array 'w' must be finite and within \+-1.5e\+38; it holds nan at index "
        r"\(3, 1\)",
    ),
    (_set("ctx", (0, 2, 1), np.inf), r"array 'ctx' must be finite.*inf at index \(0, 2, 1\)"),
    (_set("chain_last", (0, 0), np.nan), "array 'chain_last' must be finite"),
    (_set("chain_context", (0, 0, 0), 2e38), r"array 'chain_context' must be finite and within \+-1.5e\+38"),
    (_set("t_action", (5, 0), np.nan), r"array 't_action' must be finite.*index \(5, 0\)"),
    (_set("t_reward", 2, -np.inf), "array 't_reward' must be finite.*-inf at index 2"),
    (_set("h", 3, 7.0), r"array 'h' \(habituation\) must lie in \[0, 1\]; it holds 7.0 at index 3"),
    (_set("h", 0, np.nan), r"array 'h' \(habituation\) must lie in \[0, 1\]; it holds nan"),
    (
        _set("done", 2, -3.0),
        r"array 'done' \(done estimates\) must lie in \[0, 1\]; it holds -3.0 at "
        "index 2",
    ),
    (
        _set("t_count", 0, 0),
        r"array 't_count' must be at least 1 on every edge \(it counts transitions\); "
        "it holds 0",
    ),
    (_set("t_count", 0, -2), "array 't_count' must be at least 1 on every edge"),
    (_set("t_nbr", 0, 39), "edge tables 't_' point at nodes that do not exist"),
    (_set("t_nbr", 0, -5), "edge tables 't_' point at nodes that do not exist"),
    (_set("t_start", 1, 2**31 + 1, np.int64), "array 't_start' has dtype int64, expected int32"),  # wraps
    (_set("t_start", 1, 10_000), "edge tables 't_' have slabs outside the arena"),
    (_set("src_list", 0, 39), "array 'src_list' names nodes that do not exist"),
    (_set("trans_src", 0, -1), "array 'trans_src' names nodes that do not exist"),
    (_set("trans_src", 0, 5), "array 'trans_src' does not match the edge counts"),
    (_set("chain_prev", 0, 39), "chain 0 points at node 39, which does not exist"),
    (
        _set("nb_age", 0, 99),
        r"array 'nb_age' must lie in \[0, max_edge_age = 3\] on every live edge; it "
        "holds 99",
    ),
    (_set("cell_radii", (0, 0), 0.0), "the search cells' radii do not cover their members"),
    (_set("cell_moves", 0, -1), "search cells with a negative count of moves"),
    (_retype("w", np.complex64), "array 'w' has dtype complex64, expected float32"),
    (_retype("w", np.float64), "array 'w' has dtype float64, expected float32"),
    (_retype("h", bool), "array 'h' has dtype bool, expected float32"),
    (_retype("done", "<U3"), "array 'done' has dtype <U3, expected float32"),
    (_retype("t_count", np.int64), "array 't_count' has dtype int64, expected int32"),
    (_retype("chain_has_last", np.uint8), "array 'chain_has_last' has dtype uint8, expected bool"),
    (_retype("nb_ends", np.int64), "array 'nb_ends' has dtype int64, expected int32"),
    (_retype("cell_centres", np.float32), "array 'cell_centres' has dtype float32, expected float64"),
]


@pytest.mark.parametrize("change, message", GWR_DAMAGE)
def test_a_map_file_holding_what_add_would_refuse_is_refused(change, message, tmp_path):
    p = tmp_path / "m.npz"
    gwr_file(p)
    rewrite(p, arrays=change)
    with pytest.raises(MemoryFileError, match=message):
        GWRReplay.load(p)


def test_slabs_that_overlap_and_edges_listed_twice_are_refused(tmp_path):
    p = tmp_path / "m.npz"
    gwr_file(p)
    a = arrays_of(p)
    two = int(np.flatnonzero(a["t_cap"] >= 2)[0])  # a slab with room for two edges
    i, j = np.flatnonzero(a["t_cap"] > 0)[:2]

    def overlap(arr):
        arr["t_start"] = arr["t_start"].copy()
        arr["t_start"][j] = arr["t_start"][i]

    rewrite(p, arrays=overlap)
    with pytest.raises(MemoryFileError, match="edge tables 't_' have slabs that overlap"):
        GWRReplay.load(p)
    gwr_file(p)

    def twice(arr):
        s = int(arr["t_start"][two])
        arr["t_deg"], arr["t_nbr"] = arr["t_deg"].copy(), arr["t_nbr"].copy()
        arr["t_deg"][two] = 2
        arr["t_nbr"][s + 1] = arr["t_nbr"][s]

    rewrite(p, arrays=twice)
    with pytest.raises(MemoryFileError, match="edge tables 't_' list an edge twice"):
        GWRReplay.load(p)


def test_format_1_int64_slab_starts_that_would_wrap_in_int32_are_refused(tmp_path):
    p = tmp_path / "v1.npz"
    p.write_bytes((DATA / "gwr_v1.npz").read_bytes())
    rewrite(p, arrays=lambda a: a["t_start"].__setitem__(0, a["t_start"][0] + 2**32))  # int32: the same start
    with pytest.raises(MemoryFileError, match="edge tables 't_' have slabs outside the arena"):
        GWRReplay.load(p)


def fifo_file(path, compact=False):
    mem = FIFOReplay(2, 1, capacity=30, compact=compact, seed=0)
    walk(mem, 20, ends=5)
    mem.save(path)


@pytest.mark.parametrize(
    "compact, change, message",
    [
        (False, _set("dones", (3, 0), 0.5), "array 'dones' must hold 0 or 1"),
        (False, _set("states", (0, 1), np.nan), r"array 'states' must be finite \(as add requires\); it "
                                                r"holds nan at index \(0, 1\)"),
        (False, _set("rewards", (4, 0), np.inf), "array 'rewards' must be finite"),
        (False, _set("next_states", (2, 0), -np.inf), "array 'next_states' must be finite"),
        (False, _retype("actions", bool), "array 'actions' has dtype bool, expected float32"),
        (False, _retype("dones", np.complex64), "array 'dones' has dtype complex64, expected float32"),
        (True, _set("side_next_states", (0, 0), np.nan), "array 'side_next_states' must be finite"),
        (True, _set("actions", (1, 0), np.nan), "array 'actions' must be finite"),
        (True, _set("side_dones", 0, 2), "side_dones must be 0 or 1"),
        (True, _retype("side_dones", bool), "array 'side_dones' has dtype bool, expected uint8"),
    ],
)  # fmt: skip
def test_a_fifo_file_holding_what_add_would_refuse_is_refused(compact, change, message, tmp_path):
    p = tmp_path / "f.npz"
    fifo_file(p, compact)
    rewrite(p, arrays=change)
    with pytest.raises(MemoryFileError, match=message):
        FIFOReplay.load(p)


def test_a_reservoir_file_holding_what_add_would_refuse_is_refused(tmp_path):
    p = tmp_path / "r.npz"
    mem = ReservoirReplay(2, 1, capacity=10, seed=0)
    walk(mem, 20)
    mem.save(p)
    rewrite(p, arrays=_set("next_states", (9, 1), np.nan))
    with pytest.raises(MemoryFileError, match=r"array 'next_states' must be finite.*index \(9, 1\)"):
        ReservoirReplay.load(p)
    mem.save(p)
    rewrite(p, meta=lambda m: m.update(seen=2**63, size=10))
    with pytest.raises(MemoryFileError, match="seen below 2\\*\\*62"):
        ReservoirReplay.load(p)


# ---------------------------------------------------------------------------------------------
# item 5: the random state


def global_state():
    kind, key, pos, has_gauss, gauss = np.random.get_state()  # noqa: NPY002 (the global state is the point)
    return kind, key.tobytes(), pos, has_gauss, gauss


MEMORY_FILES = {
    "gwr": (GWRReplay, lambda p: gwr_file(p)),
    "fifo": (FIFOReplay, lambda p: fifo_file(p)),
    "reservoir": (ReservoirReplay, lambda p: (m := ReservoirReplay(2, 1, 5, seed=0), walk(m, 8), m.save(p))),
}


@pytest.mark.parametrize("memory", MEMORY_FILES)
@pytest.mark.parametrize("name", ["seed", "Bogus", "RandomState", "default_rng", "__class__", "Generator", 5])
def test_an_unknown_bit_generator_is_refused_and_no_global_state_changes(memory, name, tmp_path):
    cls, make = MEMORY_FILES[memory]
    p = tmp_path / "m.npz"
    make(p)

    def rename(m):
        rng = json.loads(m["rng"])
        rng["bit_generator"] = name
        m["rng"] = json.dumps(rng)

    rewrite(p, meta=rename)
    np.random.seed(1234)  # noqa: NPY002
    before = global_state()
    with pytest.raises(MemoryFileError, match=rf"names bit generator {name!r}; expected one of PCG64, "
                                              "PCG64DXSM, MT19937, Philox, SFC64"):  # fmt: skip
        cls.load(p)
    assert global_state() == before  # "seed" used to reseed numpy's global generator


@pytest.mark.parametrize("bit_generator", ["PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64"])
def test_every_numpy_bit_generator_round_trips_without_touching_global_state(bit_generator, tmp_path):
    mem = GWRReplay(2, 1, seed=0)
    walk(mem, 20)
    mem.rng = np.random.Generator(getattr(np.random, bit_generator)(7))
    mem.save(tmp_path / "m.npz")
    np.random.seed(99)  # noqa: NPY002
    before = global_state()
    back = GWRReplay.load(tmp_path / "m.npz")
    assert global_state() == before
    assert type(back.rng.bit_generator).__name__ == bit_generator
    for x, y in zip(mem.sample(16), back.sample(16)):
        assert x.tobytes() == y.tobytes()


@pytest.mark.parametrize(
    "rng, message",
    [
        ({"bit_generator": "PCG64", "state": {"state": "x", "inc": 1}, "has_uint32": 0, "uinteger": 0},
         "not a valid PCG64 state"),
        ({"bit_generator": "MT19937", "state": {"key": [1, 2], "pos": 0}}, "not a valid MT19937 state"),
        ({"state": {}}, "names bit generator None"),
        ([1, 2], "names bit generator None"),
    ],
)  # fmt: skip
def test_a_damaged_random_state_is_refused(rng, message, tmp_path):
    p = tmp_path / "f.npz"
    fifo_file(p)
    rewrite(p, meta=lambda m: m.update(rng=json.dumps(rng)))
    with pytest.raises(MemoryFileError, match=message):
        FIFOReplay.load(p)


# ---------------------------------------------------------------------------------------------
# mutated files: a flipped bit, a member of another shape or dtype, a header value changed


def _bases(root: Path) -> dict[str, tuple[type, bytes]]:
    out = {}
    for name, cls, build in (
        ("gwr", GWRReplay, lambda: GWRReplay(3, 2, context_depth=2, max_edge_age=3, seed=1)),
        ("gwr edge-count, removal", GWRReplay,
         lambda: GWRReplay(3, 2, sampling="edge-count", remove_isolated_nodes=True, max_edge_age=2, seed=1)),
        ("gwr float16", GWRReplay, lambda: GWRReplay(3, 2, context_dtype="float16", context_depth=1, seed=1)),
        ("gwr authors-code", GWRReplay, lambda: GWRReplay(3, 2, variant="authors-code", seed=1)),
        ("fifo", FIFOReplay, lambda: FIFOReplay(3, 2, capacity=40, seed=1)),
        ("compact fifo", FIFOReplay, lambda: FIFOReplay(3, 2, capacity=40, compact=True, seed=1)),
        ("reservoir", ReservoirReplay, lambda: ReservoirReplay(3, 2, capacity=30, seed=1)),
    ):  # fmt: skip
        mem = build()
        walk(mem, 60, chains=2 if cls is GWRReplay else 1, ends=6)
        mem.save(root / "base.npz")
        out[name] = (cls, (root / "base.npz").read_bytes())
        cls.load(root / "base.npz")  # numba's kernels for this kind of map, before anything is measured
    out["gwr format 1"] = (GWRReplay, (DATA / "gwr_v1.npz").read_bytes())
    GWRReplay.load(DATA / "gwr_v1.npz")
    return out


_BASES: dict[str, tuple[type, bytes]] = {}
DTYPES = [np.float64, np.float32, np.float16, np.int64, np.int32, np.uint8, np.bool_, np.complex64, "<U2"]
VALUES = [0, 1, -1, 2, 7, 39, 2**31 - 1, 2**31, 2**40, 2**63, -(2**63), 0.5, -3.0, 1e300, float("nan"),
          float("inf"), "x", "", None, True, False, [], [1], {}]  # fmt: skip
CELLS = [np.nan, np.inf, -1, 0, 1, 7, 0.5, -3, 2**31 - 1, 1e30]


def _mutate_member(a: np.ndarray, how: int, k: int) -> np.ndarray:
    if how == 0:
        return a.astype(DTYPES[k % len(DTYPES)])
    if how == 1:
        return a.reshape(-1)
    if how == 2:
        return np.concatenate([a.reshape(-1), a.reshape(-1)[:1]]) if a.size else np.zeros(3, a.dtype)
    if how == 3:
        return a[: len(a) // 2] if a.ndim else a[None]
    if how == 4 and a.size:
        a = a.copy()
        idx = np.unravel_index(k % a.size, a.shape)
        for value in (CELLS[k % len(CELLS)], -1, 1):
            try:
                a[idx] = value
                break
            except (OverflowError, ValueError, TypeError):  # not representable in a's dtype
                continue
        return a
    return np.zeros((k % 5,) * max(a.ndim, 1), a.dtype)


mutations = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 2**31), st.integers(0, 7)),
    st.tuples(st.just("member"), st.integers(0, 2**31), st.integers(0, 5), st.integers(0, 2**31)),
    st.tuples(st.just("header"), st.integers(0, 2**31), st.sampled_from(VALUES)),
    st.tuples(st.just("rng"), st.sampled_from(["bit_generator", "state", "has_uint32", "uinteger"]),
              st.sampled_from(VALUES)),
)  # fmt: skip


def _mutated(data: bytes, mutation: tuple) -> bytes:
    kind = mutation[0]
    if kind == "flip":
        b = bytearray(data)
        b[mutation[1] % len(b)] ^= 1 << mutation[2]
        return bytes(b)
    with np.load(io.BytesIO(data)) as f:
        a = {k: f[k] for k in f.files}
    meta = json.loads(str(a.pop("meta")))
    if kind == "member":
        names = sorted(a)
        name = names[mutation[1] % len(names)]
        a[name] = _mutate_member(a[name], mutation[2], mutation[3])
    elif kind == "header":
        keys = [(meta, k) for k in meta] + [(meta["params"], k) for k in meta.get("params", {})]
        where, key = keys[mutation[1] % len(keys)]
        where[key] = mutation[2]
    else:
        rng = json.loads(meta["rng"])
        rng[mutation[1]] = mutation[2]
        meta["rng"] = json.dumps(rng)
    out = io.BytesIO()
    np.savez(out, meta=np.array(json.dumps(meta)), **a)
    return out.getvalue()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(base=st.sampled_from(["gwr", "gwr edge-count, removal", "gwr float16", "gwr authors-code", "fifo",
                             "compact fifo", "reservoir", "gwr format 1"]), mutation=mutations)  # fmt: skip
def test_a_mutated_file_loads_into_a_sound_memory_or_is_refused(base, mutation, tmp_path_factory, warm):
    if not _BASES:
        _BASES.update(_bases(tmp_path_factory.mktemp("bases")))
    cls, data = _BASES[base]
    new = _mutated(data, mutation)
    p = tmp_path_factory.getbasetemp() / "mutated.npz"
    p.write_bytes(new)
    tracemalloc.start()
    try:
        mem = cls.load(p)
    except MemoryFileError:
        mem = None
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    # what load read and allocated: about twice the file (members, then the memory's arrays) and
    # the memory's first capacities; a capacity, shape or size claimed beyond that is refused
    assert peak <= 3 * len(new) + 256 * 1024, f"load allocated {peak} bytes for a file of {len(new)}"
    if mem is None:
        return
    if cls is GWRReplay:
        check_invariants(mem)
    else:
        check_rows(mem)
    mem.add(np.zeros(3), np.zeros(2), np.ones(3), 0.5, False)  # and it goes on
    mem.add(np.ones(3), np.ones(2), np.zeros(3), -0.5, True)
    mem.sample(8)
