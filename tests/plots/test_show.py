"""``mapreplay show``: a PNG of the expected size from a memory file and from a run folder, the
projection and the node visits on hand-made input, bad arguments as one line."""

import struct

import numpy as np
import pytest

from mapreplay.cli import main
from mapreplay.memory import FIFOReplay, GWRReplay, ReservoirReplay
from mapreplay.plots.show import draw, node_visits, project, temporal_edges


def png_size(path):
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def walk(mem, steps=300, seed=0):
    rng = np.random.default_rng(seed)
    s = rng.random(mem.state_dim)
    for t in range(steps):
        s2 = s + 0.05 * rng.standard_normal(mem.state_dim)
        mem.add(s, rng.random(mem.action_dim), s2, float(t % 3), 0.0)
        s = s2
    return mem


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("show")
    walk(GWRReplay(4, 1, activation_threshold=0.9, seed=0)).save(tmp / "map.npz")
    run = tmp / "run"  # a run folder: its memory.npz (as train leaves it)
    walk(GWRReplay(4, 1, activation_threshold=0.8, seed=1)).save(run / "memory.npz")
    walk(FIFOReplay(4, 1, capacity=1000)).save(tmp / "fifo.npz")
    walk(ReservoirReplay(4, 1, capacity=100)).save(tmp / "reservoir.npz")
    return tmp


@pytest.mark.parametrize("name", ["map.npz", "run", "fifo.npz", "reservoir.npz"])
def test_show_writes_a_png_of_the_expected_size(files, tmp_path, name):
    out = draw(files / name, tmp_path / "a.png")
    assert png_size(out) == (800, 600)
    out = draw(files / name, tmp_path / "b.png", dims=(0, 3), width=640, height=480)
    assert png_size(out) == (640, 480)


def test_show_through_the_command_line(files, tmp_path, capsys):
    assert main(["show", str(files / "run"), "--out", str(tmp_path / "m.png"), "--dims", "1", "2"]) == 0
    assert png_size(tmp_path / "m.png") == (800, 600)
    assert capsys.readouterr().out == f"wrote {tmp_path / 'm.png'}\n"


@pytest.mark.parametrize(
    "args, message",
    [(["--dims", "0", "4"], "--dims 0 4: expected two different state coordinates in 0..3 (the "
      "memory's states have 4)"),
     (["--dims", "2", "2"], "--dims 2 2: expected two different state coordinates in 0..3"),
     (["--size", "50", "600"], "the image must be at least 100 x 100 pixels; got 50 x 600")],
)  # fmt: skip
def test_bad_arguments_are_one_line_and_exit_2(files, tmp_path, capsys, args, message):
    assert main(["show", str(files / "map.npz"), "--out", str(tmp_path / "x.png"), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"mapreplay: error: {message}") and err.count("\n") == 1
    assert not (tmp_path / "x.png").exists()


def test_bad_paths_are_one_line(tmp_path, capsys):
    assert main(["show", str(tmp_path / "none"), "--out", str(tmp_path / "x.png")]) == 2
    assert "is neither a memory file nor a run folder" in capsys.readouterr().err
    assert main(["show", str(tmp_path), "--out", str(tmp_path / "x.png")]) == 2
    assert "holds no memory.npz" in capsys.readouterr().err
    FIFOReplay(2, 1).save(tmp_path / "f.npz")
    assert main(["show", str(tmp_path / "f.npz"), "--out", str(tmp_path / "x.jpg")]) == 2
    bad = tmp_path / "x.jpg"
    assert capsys.readouterr().err == f"mapreplay: error: --out must name a .png file; got '{bad}'\n"


def test_project_on_named_dims_and_by_pca():
    x = np.array([[1, 10, 0], [2, 20, 0], [3, 30, 0]], np.float32)
    xy, labels = project(x, (2, 0))
    np.testing.assert_array_equal(xy, [[0, 1], [0, 2], [0, 3]])
    assert labels == ["state[2]", "state[0]"]
    # points on the line t * (1, 2): PC1 is (1, 2) / sqrt(5), all of the variance, PC2 nothing
    line = np.array([[-1, -2], [0, 0], [1, 2]], np.float64)
    xy, labels = project(line)
    np.testing.assert_allclose(xy[:, 0], [-np.sqrt(5), 0, np.sqrt(5)])
    np.testing.assert_allclose(xy[:, 1], 0, atol=1e-12)
    assert labels == ["PC1 (100 % of variance)", "PC2 (0 % of variance)"]


def test_node_visits_by_hand():
    # edges 0 -> 1 (3 times), 1 -> 2 (2), 2 -> 0 (1): in [1, 3, 2], out [3, 2, 1]
    src, dst, count = np.array([0, 1, 2]), np.array([1, 2, 0]), np.array([3, 2, 1])
    np.testing.assert_array_equal(node_visits(src, dst, count, 4), [3, 3, 2, 0])


def test_temporal_edges_of_a_real_map_sum_to_its_transitions(files):
    mem = GWRReplay.load(files / "map.npz")
    src, dst, reward, count = temporal_edges(mem)
    assert len(src) == mem.num_edges and int(count.sum()) == mem.num_transitions
    assert reward.min() >= 0 and reward.max() <= 2  # averages of the rewards 0, 1, 2 it was given


def test_an_axis_spanning_only_rounding_noise_is_drawn_as_constant():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mapreplay.plots.show import widen_flat_axes

    fig, ax = plt.subplots()
    ax.scatter([0.0, 1.0, 3.0], [0.0, 2e-31, 0.0])
    widen_flat_axes(ax)
    assert ax.get_ylim() == pytest.approx((-0.05, 0.05))
    assert ax.get_xlim()[0] < 0.0 and ax.get_xlim()[1] > 3.0  # a real span is left alone
    plt.close(fig)
