"""``mapreplay show`` (issue 25, item 3): an --out it cannot write, and an empty memory, are one
line and exit 2, naming the file, and nothing is written; ``~`` in --out is the home folder."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from mapreplay.cli import main
from mapreplay.memory import FIFOReplay, ReservoirReplay
from readonly import read_only


def one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


@pytest.fixture
def fifo(tmp_path):
    mem = FIFOReplay(3, 1, capacity=10)
    for t in range(5):
        mem.add(np.full(3, float(t)), [0.0], np.full(3, t + 1.0), float(t), False)
    mem.save(tmp_path / "f.npz")
    return tmp_path / "f.npz"


def listing(folder):
    return sorted((str(p.relative_to(folder)), p.stat().st_size) for p in folder.rglob("*"))


def test_an_out_under_a_file_is_one_line(fifo, tmp_path, capsys):
    (tmp_path / "note").write_text("x")
    out = tmp_path / "note" / "o.png"
    before = listing(tmp_path)
    assert main(["show", str(fifo), "--out", str(out)]) == 2
    assert one_line(capsys) == (f"mapreplay: error: --out {str(out)!r} lies under "
                                f"{str(tmp_path / 'note')!r}, which is a file, not a folder\n")  # fmt: skip
    assert listing(tmp_path) == before


def test_an_out_that_is_a_folder_is_one_line(fifo, tmp_path, capsys):
    (tmp_path / "o.png").mkdir()
    before = listing(tmp_path)
    assert main(["show", str(fifo), "--out", str(tmp_path / "o.png")]) == 2
    assert one_line(capsys) == (f"mapreplay: error: --out {str(tmp_path / 'o.png')!r} is a folder; name "
                                "the .png file to write\n")  # fmt: skip
    assert listing(tmp_path) == before


def test_an_out_in_a_read_only_folder_is_one_line(fifo, tmp_path, capsys):
    folder = tmp_path / "ro"
    folder.mkdir()
    with read_only(folder):
        assert main(["show", str(fifo), "--out", str(folder / "o.png")]) == 2
        err = one_line(capsys)
        assert err in (f"mapreplay: error: {str(folder / 'o.png')!r}: Operation not permitted\n",  # chattr
                       f"mapreplay: error: {str(folder / 'o.png')!r}: Permission denied\n")  # fmt: skip
        assert list(folder.iterdir()) == []


def test_a_tilde_in_out_is_the_home_folder(fifo, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.chdir(tmp_path)
    assert main(["show", str(fifo), "--out", "~/o.png"]) == 0
    out = tmp_path / "home" / "o.png"
    assert capsys.readouterr().out == f"wrote {out}\n"
    head = out.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and struct.unpack(">II", head[16:24]) == (800, 600)
    assert not (tmp_path / "~").exists()
    assert [p.name for p in out.parent.iterdir()] == ["o.png"]  # no temporary file left


@pytest.mark.parametrize("cls", [FIFOReplay, ReservoirReplay])
def test_an_empty_memory_says_so(cls, tmp_path, capsys):
    cls(3, 1, capacity=10).save(tmp_path / "e.npz")
    out = tmp_path / "o.png"
    assert main(["show", str(tmp_path / "e.npz"), "--out", str(out)]) == 2
    assert one_line(capsys) == (f"mapreplay: error: {str(tmp_path / 'e.npz')!r} holds an empty "
                                f"{cls.__name__} (no transitions): nothing to draw\n")  # fmt: skip
    assert not out.exists()


def test_an_existing_png_is_replaced_whole(fifo, tmp_path, capsys):
    out = tmp_path / "o.png"
    out.write_bytes(b"old")
    assert main(["show", str(fifo), "--out", str(out)]) == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.npz", "o.png"]
