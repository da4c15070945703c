"""Bad input, for both memories: a clear ValueError, and nothing in the memory changes."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from mapreplay import FIFOReplay, GWRReplay, MemoryFileError
from mapreplay.memory import base

MEMORIES = [GWRReplay, FIFOReplay]


def filled(cls):
    mem = cls(3, 2, seed=0)
    rng = np.random.default_rng(0)
    s = rng.normal(size=3)
    for _ in range(30):
        s2 = s + rng.normal(size=3)
        mem.add(s, rng.uniform(-1, 1, 2), s2, float(rng.normal()), False)
        s = s2
    return mem


def snapshot(mem, tmp_path):
    p = tmp_path / "snap.npz"
    mem.save(p)
    with np.load(p) as f:
        return {k: f[k].copy() for k in f.files}


GOOD = dict(state=np.zeros(3), action=np.zeros(2), next_state=np.ones(3), reward=0.0, done=False)
BAD_ADDS = [
    ("state", np.array([np.nan, 0, 0]), "finite"),
    ("next_state", np.array([0, np.inf, 0]), "finite"),
    ("action", np.array([0, -np.inf]), "finite"),
    ("reward", float("nan"), "finite"),
    ("state", np.zeros(4), r"shape \(3,\)"),
    ("next_state", np.zeros((1, 3)), r"shape \(3,\)"),
    ("action", np.zeros(3), r"shape \(2,\)"),
    ("state", "abc", "numeric"),
    ("reward", [1.0, 2.0], "single number"),
    ("done", 0.5, "0/1"),
]


@pytest.mark.parametrize("cls", MEMORIES)
@pytest.mark.parametrize("field, value, message", BAD_ADDS)
def test_bad_add_is_rejected_and_changes_nothing(cls, field, value, message, tmp_path):
    mem = filled(cls)
    before = snapshot(mem, tmp_path)
    with pytest.raises(ValueError, match=message):
        mem.add(**{**GOOD, field: value})
    after = snapshot(mem, tmp_path)
    assert before.keys() == after.keys()
    for k in before:
        np.testing.assert_array_equal(before[k], after[k], err_msg=k)


@pytest.mark.parametrize("cls", MEMORIES)
def test_sample_on_empty_memory(cls):
    with pytest.raises(ValueError, match="no transition yet|empty"):
        cls(3, 2).sample(4)


@pytest.mark.parametrize("cls", MEMORIES)
@pytest.mark.parametrize("bad", [0, -1, 2.5, True])
def test_bad_batch_size(cls, bad):
    with pytest.raises(ValueError, match="batch_size"):
        filled(cls).sample(bad)


@pytest.mark.parametrize("name", ["activation_threshold", "habituation_threshold"])
@pytest.mark.parametrize("value", [0.0, -0.1, 1.01, float("nan")])
def test_thresholds_outside_unit_interval(name, value):
    with pytest.raises(ValueError, match=name):
        GWRReplay(3, 2, **{name: value})


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(context_depth=-1), "context_depth"),
        (dict(context_depth=1.5), "context_depth"),
        (dict(max_edge_age=0), "max_edge_age"),
        (dict(sampling="prioritised"), "sampling"),
        (dict(eps_b=1.5), "eps_b"),
        (dict(phi=0.0), "phi"),
        (dict(kappa=0.0), "kappa"),
        (dict(remove_isolated_nodes="yes"), "remove_isolated_nodes"),
    ],
)
def test_bad_parameters(kwargs, message):
    with pytest.raises(ValueError, match=message):
        GWRReplay(3, 2, **kwargs)


@pytest.mark.parametrize("cls", MEMORIES)
@pytest.mark.parametrize("dims", [(0, 2), (3, 0), (3.0, 2), (-1, 1)])
def test_bad_dimensions(cls, dims):
    with pytest.raises(ValueError, match="_dim"):
        cls(*dims)


def test_learning_rates_may_be_zero():
    GWRReplay(3, 2, eps_b=0.0, eps_n=0.0)


# ---------------------------------------------------------------------------------------------
# files


@pytest.mark.parametrize("cls", MEMORIES)
def test_not_a_memory_file(cls, tmp_path):
    p = tmp_path / "junk.npz"
    p.write_bytes(b"this is not a zip file")
    with pytest.raises(MemoryFileError, match="not a readable memory file"):
        cls.load(p)
    other = tmp_path / "arrays.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(MemoryFileError, match="no header"):
        cls.load(other)


def test_wrong_kind_of_memory(tmp_path):
    p = tmp_path / "fifo.npz"
    filled(FIFOReplay).save(p)
    with pytest.raises(MemoryFileError, match="expected a 'mapreplay.GWRReplay'"):
        GWRReplay.load(p)


@pytest.mark.parametrize("cls", MEMORIES)
def test_truncated_file(cls, tmp_path):
    p = tmp_path / "mem.npz"
    filled(cls).save(p)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(MemoryFileError):
        cls.load(p)


@pytest.mark.parametrize("cls", MEMORIES)
def test_file_missing_an_array(cls, tmp_path):
    p = tmp_path / "mem.npz"
    filled(cls).save(p)
    with np.load(p) as f:
        arrays = {k: f[k] for k in f.files}
    victim = "t_count" if cls is GWRReplay else "rewards"
    del arrays[victim]
    np.savez(p, **arrays)
    with pytest.raises(MemoryFileError, match=victim):
        cls.load(p)


def test_inconsistent_gwr_file(tmp_path):
    p = tmp_path / "mem.npz"
    filled(GWRReplay).save(p)
    with np.load(p) as f:
        arrays = {k: f[k] for k in f.files}
    arrays["t_nbr"] = arrays["t_nbr"] + 1000  # edges into nodes that do not exist
    np.savez(p, **arrays)
    with pytest.raises(MemoryFileError, match="do not exist"):
        GWRReplay.load(p)


def test_no_pickle_in_the_file(tmp_path):
    p = tmp_path / "mem.npz"
    filled(GWRReplay).save(p)
    with np.load(p, allow_pickle=False) as f:
        assert all(f[k].dtype != object for k in f.files)


@pytest.mark.parametrize("cls", MEMORIES)
def test_save_is_atomic(cls, tmp_path, monkeypatch):
    p = tmp_path / "mem.npz"
    mem = filled(cls)
    mem.save(p)
    good = p.read_bytes()

    def crash(fh, **arrays):  # write half a file, then die
        fh.write(b"PK\x03\x04 partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(base.np, "savez", crash)
    with pytest.raises(KeyboardInterrupt):
        mem.save(p)
    assert p.read_bytes() == good
    assert [q.name for q in tmp_path.iterdir()] == ["mem.npz"]  # no temp file left behind
    monkeypatch.undo()
    assert len(cls.load(p)) == len(mem)


def test_save_needs_npz_suffix(tmp_path):
    with pytest.raises(ValueError, match=".npz"):
        filled(FIFOReplay).save(tmp_path / "mem.bin")


@pytest.mark.parametrize("cls", MEMORIES)
@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_saved_files_get_the_mode_the_umask_gives(cls, tmp_path, umask, mode):
    """mkstemp makes its files 0600, and the rename kept that whatever the umask."""
    import os

    old = os.umask(umask)
    try:
        filled(cls).save(tmp_path / "mem.npz")
    finally:
        os.umask(old)
    assert (tmp_path / "mem.npz").stat().st_mode & 0o777 == mode


def test_save_expands_the_home_folder(tmp_path, monkeypatch):
    """``save("~/m.npz")`` made a folder named ``~`` in the working directory."""
    home, cwd = tmp_path / "home", tmp_path / "cwd"
    home.mkdir()
    cwd.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.chdir(cwd)
    mem = filled(FIFOReplay)
    mem.save("~/m.npz")
    assert [p.name for p in home.iterdir()] == ["m.npz"] and list(cwd.iterdir()) == []
    assert len(FIFOReplay.load(home / "m.npz")) == len(mem) == 30


def test_a_write_error_names_the_file_not_its_temporary(tmp_path, monkeypatch):
    """As a read-only folder does (the tests may run as root, where chmod would not stop them)."""
    import os
    import tempfile

    def denied(prefix="", suffix="", dir=None):
        raise PermissionError(13, "Permission denied", os.path.join(dir, f"{prefix}k2j4x{suffix}"))

    monkeypatch.setattr(tempfile, "mkstemp", denied)
    target = tmp_path / "mem.npz"
    with pytest.raises(PermissionError) as exc:
        filled(GWRReplay).save(target)
    assert exc.value.filename == str(target)
    assert str(exc.value) == f"[Errno 13] Permission denied: '{target}'"
    assert list(tmp_path.iterdir()) == []


def test_an_error_about_the_folder_still_names_the_folder(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(FileExistsError) as exc:  # the "folder" is a file: mkdir fails
        filled(FIFOReplay).save(tmp_path / "file" / "mem.npz")
    assert exc.value.filename == str(tmp_path / "file")


def test_zip_without_header_entries(tmp_path):
    p = tmp_path / "empty.npz"
    with zipfile.ZipFile(p, "w"):
        pass
    with pytest.raises(MemoryFileError):
        GWRReplay.load(p)


def test_batch_to_torch():
    torch = pytest.importorskip("torch")
    b = filled(GWRReplay).sample(5)
    t = b.to_torch("cpu")
    assert [x.shape for x in t] == [(5, 3), (5, 2), (5, 3), (5, 1), (5, 1)]
    assert all(x.dtype == torch.float32 for x in t)
    np.testing.assert_array_equal(t[1].numpy(), b.actions)
