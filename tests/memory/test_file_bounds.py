"""Issue 25, part 2: a load is bounded by what the file holds, not by what its header claims.
Memory is measured as the mutated-file test of test_files.py measures it (tracemalloc's peak
while ``load`` runs), against the promise there: 3x the file's size plus 256 KiB."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import tracemalloc
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest
from test_files import arrays_of, rewrite

from mapreplay import FIFOReplay, GWRReplay, MemoryFileError, ReservoirReplay

D = 65_536  # the largest state_dim (checks.MAX_DIM: 2**16)
KINDS = {
    "reservoir": lambda d, **kw: ReservoirReplay(d, 1, **kw),
    "fifo": lambda d, **kw: FIFOReplay(d, 1, **kw),
    "compact fifo": lambda d, **kw: FIFOReplay(d, 1, compact=True, **kw),
}


def bound(path: Path) -> int:
    return 3 * os.path.getsize(path) + 256 * 1024


def measured_load(cls, path: Path):
    """``cls.load(path)`` and tracemalloc's peak while it ran (numba's kernels already compiled
    by a load before: the first load of a kind compiles them)."""
    tracemalloc.start()
    try:
        mem = cls.load(path)
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return mem, peak


def walk(mem, steps, seed=0, scale=1.0):
    rng = np.random.default_rng(seed)
    s = rng.normal(size=mem.state_dim)
    for _ in range(steps):
        s2 = s + scale * rng.normal(size=mem.state_dim)
        mem.add(s, rng.uniform(-1, 1, mem.action_dim), s2, float(rng.normal()), False)
        s = s2


# ---------------------------------------------------------------------------------------------
# a file of 65,536-d states and no rows: the 2.8 KB file that allocated 1.6 GB


@pytest.mark.parametrize("kind", KINDS)
def test_an_empty_memory_of_65536_d_states_allocates_no_rows(kind, tmp_path):
    p = tmp_path / "m.npz"
    make = KINDS[kind]
    mem = make(D, capacity=1_000_000)
    assert mem.nbytes == 0  # a memory with 0 rows allocates no rows, before a save too
    mem.save(p)
    assert os.path.getsize(p) < 4000
    cls = ReservoirReplay if kind == "reservoir" else FIFOReplay
    make(3, capacity=10).save(tmp_path / "warm.npz")
    cls.load(tmp_path / "warm.npz")
    back, peak = measured_load(cls, p)
    assert peak <= bound(p), f"{peak} bytes for a file of {os.path.getsize(p)}"
    assert (len(back), back.nbytes, back.state_dim, back.capacity) == (0, 0, D, 1_000_000)
    # its first add allocates the first rows: one, as 1,024 of 512 KiB would exceed 192 KiB
    back.add(np.ones(D), [0.5], np.ones(D), 1.0, False)
    row = {"reservoir": (2 * D + 1) * 4 + 8, "fifo": (2 * D + 1) * 4 + 8,
           "compact fifo": (D + 1) * 4 + 4 + (D * 4 + 4 + 1)}[kind]  # fmt: skip
    assert back.nbytes == row
    np.testing.assert_array_equal(back.sample(2).states, np.ones((2, D), np.float32))


def test_an_older_compact_file_claiming_16_side_entries_for_no_rows_loads_with_none(tmp_path):
    """Version 0.1 saved an empty compact FIFO with side_slots 16 (4 MiB at d = 65,536)."""
    p = tmp_path / "c.npz"
    FIFOReplay(D, 1, capacity=1_000_000, compact=True).save(p)
    rewrite(p, meta=lambda m: m.update(side_slots=16))
    FIFOReplay.load(p)
    back, peak = measured_load(FIFOReplay, p)
    assert peak <= bound(p) and back.nbytes == 0 and back.rows.slots == 0
    rewrite(p, meta=lambda m: m.update(side_slots=17))
    with pytest.raises(MemoryFileError, match=r"side_slots 17 is not between 0 \(side_rows' length\) and 16"):
        FIFOReplay.load(p)


@pytest.mark.parametrize("kind", KINDS)
def test_an_empty_file_of_65536_d_states_loads_under_an_address_space_limit(kind, tmp_path):
    """The issue's raw MemoryError: a process limited to 256 MiB more address space than it
    has after its imports loads the file (it used to ask for 1.6 GB)."""
    p = tmp_path / "m.npz"
    KINDS[kind](D, capacity=1_000_000).save(p)
    cls = "ReservoirReplay" if kind == "reservoir" else "FIFOReplay"
    script = f"""
import resource
from mapreplay import {cls}
with open("/proc/self/status") as fh:
    vm = next(int(line.split()[1]) * 1024 for line in fh if line.startswith("VmSize:"))
resource.setrlimit(resource.RLIMIT_AS, (vm + 2**28, vm + 2**28))
m = {cls}.load({str(p)!r})
print(len(m), m.nbytes)
"""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, env=env)
    assert (out.returncode, out.stdout, out.stderr) == (0, "0 0\n", "")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("d, rows", [(1, 1), (17, 1), (100, 1), (1000, 3), (D, 1), (D, 5)])
def test_a_file_of_few_rows_loads_within_the_bound_whatever_the_states_size(kind, d, rows, tmp_path):
    p = tmp_path / "m.npz"
    mem = KINDS[kind](d, capacity=1_000_000)
    walk(mem, rows)
    mem.save(p)
    cls = ReservoirReplay if kind == "reservoir" else FIFOReplay
    cls.load(p)
    back, peak = measured_load(cls, p)
    assert peak <= bound(p), f"{peak} bytes for a file of {os.path.getsize(p)}"
    assert (len(back), back.nbytes) == (rows, mem.nbytes)  # the saved memory's own bytes
    for x, y in zip(mem.sample(4), back.sample(4), strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("kind", KINDS)
def test_a_header_beyond_the_largest_state_dim_is_refused(kind, tmp_path):
    p = tmp_path / "m.npz"
    KINDS[kind](3, capacity=10).save(p)
    rewrite(p, meta=lambda m: m.update(state_dim=D + 1))
    cls = ReservoirReplay if kind == "reservoir" else FIFOReplay
    with pytest.raises(MemoryFileError, match=r"state_dim must be at most 65,536 \(2\*\*16\); got 65537"):
        cls.load(p)


# ---------------------------------------------------------------------------------------------
# a map of 4 nodes at d = 65,536, written by save itself: it needed 21x its size to load


def four_node_map() -> GWRReplay:
    mem = GWRReplay(D, 1, seed=0)
    walk(mem, 3, scale=10.0)
    assert len(mem) == 4
    return mem


def test_a_map_of_four_65536_d_nodes_loads_within_the_bound(tmp_path):
    p = tmp_path / "m.npz"
    mem = four_node_map()
    assert (mem.nodes.capacity, len(mem.cells.head)) == (4, 1)  # from 2 nodes and 1 cell: 1.3 MB a node
    mem.save(p)
    GWRReplay.load(p)
    back, peak = measured_load(GWRReplay, p)
    assert peak <= bound(p), f"{peak} bytes for a file of {os.path.getsize(p)}"
    assert (len(back), back.nodes.capacity, back.nbytes) == (4, 4, mem.nbytes)
    for x, y in zip(mem.sample(8), back.sample(8), strict=True):
        np.testing.assert_array_equal(x, y)


def test_a_map_saved_with_the_older_first_capacities_loads_lowered(tmp_path):
    """Before 0.2 every map began with 64 nodes and 4 search cells (84 MB and 10 MB at this d)."""
    p = tmp_path / "m.npz"
    mem = four_node_map()
    mem.save(p)
    rewrite(p, meta=lambda m: m.update(node_capacity=64),
            arrays=lambda a: a.update(cell_capacity=np.array(4, np.int64)))  # fmt: skip
    GWRReplay.load(p)
    back, peak = measured_load(GWRReplay, p)
    assert peak <= bound(p)
    assert (back.nodes.capacity, len(back.cells.head)) == (5, 1)  # 4 * 1.25, and the 1 cell in use
    grown = GWRReplay.load(p)
    mem._grow_nodes(5)  # what the same map holds at that capacity
    assert grown.nbytes == mem.nbytes
    for name, value, message in (
        ("node_capacity", 65, "header field 'node_capacity' is 65, more than the growth policy gives 4 nodes "
                              r"\(at most 64\)"),
        ("cell_capacity", 5, r"array 'cell_capacity' is 5, more than the growth policy gives 1 search cells "
                             r"\(at most 4\)"),
    ):  # fmt: skip
        mem.save(p)
        if name == "node_capacity":
            rewrite(p, meta=lambda m, v=value: m.update(node_capacity=v))
        else:
            rewrite(p, arrays=lambda a, v=value: a.update(cell_capacity=np.array(v, np.int64)))
        with pytest.raises(MemoryFileError, match=message):
            GWRReplay.load(p)


# ---------------------------------------------------------------------------------------------
# members no save writes: many empty ones, duplicates, unknown ones


def write_zip(path: Path, members: list[tuple[str, bytes]]) -> None:
    """A zip of stored ``members`` written by hand (zipfile takes a minute for 200k of them),
    with zip64's end records when there are more than 65,535."""
    out, central = bytearray(), bytearray()
    for name, data in members:
        n, crc, offset = name.encode(), zlib.crc32(data), len(out)
        out += struct.pack("<4s5H3L2H", b"PK\x03\x04", 20, 0, 0, 0, 0, crc, len(data), len(data), len(n), 0)
        out += n + data
        central += struct.pack("<4s6H3L5H2L", b"PK\x01\x02", 20, 20, 0, 0, 0, 0, crc, len(data), len(data),
                               len(n), 0, 0, 0, 0, 0, offset) + n  # fmt: skip
    start, count = len(out), len(members)
    out += central
    if count > 0xFFFF:
        record = len(out)
        out += struct.pack("<4sQ2H2L4Q", b"PK\x06\x06", 44, 45, 45, 0, 0, count, count, len(central), start)
        out += struct.pack("<4sLQL", b"PK\x06\x07", 0, record, 1)
        out += struct.pack("<4s4H2LH", b"PK\x05\x06", 0, 0, 0xFFFF, 0xFFFF, 0xFFFFFFFF, 0xFFFFFFFF, 0)
    else:
        out += struct.pack("<4s4H2LH", b"PK\x05\x06", 0, 0, count, count, len(central), start, 0)
    path.write_bytes(bytes(out))


def members_of(path: Path) -> list[tuple[str, bytes]]:
    with zipfile.ZipFile(path) as z:
        return [(i.filename, z.read(i)) for i in z.infolist()]


def reservoir_file(path: Path) -> ReservoirReplay:
    mem = ReservoirReplay(3, 1, capacity=10)
    walk(mem, 4)
    mem.save(path)
    return mem


@pytest.mark.parametrize("count", [200_000, 1_000])  # the issue's (zip64's end records), and fewer
def test_a_file_of_many_empty_members_is_refused_before_its_directory_is_read(count, tmp_path):
    p = tmp_path / "r.npz"
    reservoir_file(p)
    real = members_of(p)
    write_zip(p, real + [(f"x{i}.npy", b"") for i in range(count)])
    if count == 1_000:
        assert len(zipfile.ZipFile(p).infolist()) == len(real) + count  # a valid zip
    tracemalloc.start()
    try:
        with pytest.raises(MemoryFileError) as err:
            ReservoirReplay.load(p)
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    assert peak < 200_000  # the file's last 64 KiB at most, not an object per member
    total = len(real) + count
    directory = sum(46 + len(n.encode()) for n, _ in real) + sum(46 + len(f"x{i}.npy") for i in range(count))
    assert str(err.value) == (
        f"{str(p)!r} lists {total:,} members in a directory of {directory:,} bytes; a "
        "memory file holds at most 64 (32,768 bytes), as save() writes them"
    )


def test_a_member_written_twice_is_refused(tmp_path):
    """The issue's file: a NaN in the first copy of states.npy, which the last copy hid."""
    p = tmp_path / "r.npz"
    reservoir_file(p)
    real = members_of(p)
    states = dict(real)["states.npy"]
    bad = arrays_of(p)["states"].copy()
    bad[0, 0] = np.nan
    first = states[: len(states) - bad.nbytes] + bad.tobytes()
    write_zip(p, [("states.npy", first)] + real)
    with pytest.raises(MemoryFileError) as err:
        ReservoirReplay.load(p)
    assert str(err.value) == (f"{str(p)!r}: holds the member 'states' twice; save() writes each member "
                              "once (a reader would see only one of the copies)")  # fmt: skip


@pytest.mark.parametrize(
    "member, message",
    [
        ("notes.npy", "holds members a mapreplay.ReservoirReplay file does not have: 'notes'"),
        ("readme.txt", "holds the member 'readme.txt'; a memory file holds only .npy members, as save() "
                       "writes them"),
    ],
)  # fmt: skip
def test_a_member_save_never_writes_is_refused(member, message, tmp_path):
    p = tmp_path / "r.npz"
    reservoir_file(p)
    real = members_of(p)
    extra = dict(real)["rewards.npy"] if member.endswith(".npy") else b"hello"
    write_zip(p, real + [(member, extra)])
    with pytest.raises(MemoryFileError) as err:
        ReservoirReplay.load(p)
    assert str(err.value) == f"{str(p)!r}: {message}"


def test_an_unknown_member_of_a_map_is_refused(tmp_path):
    p = tmp_path / "m.npz"
    mem = GWRReplay(2, 1, seed=0)
    walk(mem, 10)
    mem.save(p)
    real = members_of(p)
    write_zip(p, real + [("w_old.npy", dict(real)["w.npy"])])
    with pytest.raises(MemoryFileError) as err:
        GWRReplay.load(p)
    assert str(err.value) == f"{str(p)!r}: holds members a mapreplay.GWRReplay file does not have: 'w_old'"
    # and a header that names the kind right is still read as JSON (nothing of the rest changed)
    assert json.loads(str(np.load(p)["meta"]))["kind"] == "mapreplay.GWRReplay"
