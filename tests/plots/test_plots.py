"""``mapreplay plot`` on hand-made run folders: every file, and exact numbers."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib
import pandas as pd
import pytest

from mapreplay import plots
from mapreplay.cli import main as cli_main
from mapreplay.experiments.results import is_complete, load_run, setting_of
from mapreplay.plots import figures
from run_fixtures import at_run, fifo_run, ht_run, make_run

matplotlib.use("Agg")

IP, RE = "InvertedPendulum-v5", "Reacher-v5"


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A sweep folder plus single runs elsewhere, two environments, 100 steps, evaluations at
    0/50/100. The numbers are chosen so that every aggregate is easy to compute by hand."""
    root = tmp_path_factory.mktemp("results")
    sw = root / "sweep"
    # InvertedPendulum: baseline, a_T = 0.9 (one seed from the sweep, one single run), h_T = 0.5,
    # a FIFO matched to a_T = 0.9
    for seed, ret, wall in ((0, [10, 20, 30], [0, 1, 2]), (1, [20, 40, 50], [0, 1, 4])):
        fifo_run(sw / "baseline" / f"{IP}__fifo__{seed}", seed=seed, returns=ret,
                 sizes=[0, 50, 100], wall_s=wall, meta={"setting": "baseline"})  # fmt: skip
    at_run(sw / "aT0.9" / f"{IP}__gwr__0", 0.9, seed=0, returns=[5, 10, 15], sizes=[2, 20, 40],
           wall_s=[0, 5, 10], bytes_per_item=100, meta={"setting": "aT0.9"})  # fmt: skip
    at_run(root / "runs" / f"{IP}__gwr__1__20250101", 0.9, seed=1, returns=[15, 20, 25],
           sizes=[2, 30, 60], wall_s=[0, 10, 20], bytes_per_item=100)  # fmt: skip
    ht_run(root / "runs" / f"{IP}__gwr__0__20250102", 0.5, seed=0, returns=[1, 2, 3],
           sizes=[2, 10, 25], wall_s=[0, 2, 6], bytes_per_item=100)  # fmt: skip
    fifo_run(
        sw / "fifo_match" / f"{IP}__fifo__0",
        capacity=50,
        returns=[10, 10, 10],
        sizes=[0, 50, 50],
        wall_s=[0, 1, 3],
        meta={"setting": "fifo_match", "match": {"setting": "aT0.9", "label": "a_T = 0.9"}},
    )
    # Reacher: baseline, a_T = 0.55 with one finished and one unfinished seed
    fifo_run(sw / "baseline" / f"{RE}__fifo__0", env=RE, returns=[-10, -5, -4],
             sizes=[0, 50, 100], wall_s=[0, 1, 2])  # fmt: skip
    at_run(sw / "aT0.55" / f"{RE}__gwr__0", 0.55, env=RE, returns=[-10, -6, -5],
           sizes=[2, 10, 20], wall_s=[0, 4, 8], bytes_per_item=100)  # fmt: skip
    at_run(sw / "aT0.55" / f"{RE}__gwr__1", 0.55, env=RE, seed=1, returns=[-20, -10],
           sizes=[2, 8], wall_s=[0, 4], timesteps=[0, 50], bytes_per_item=100)  # fmt: skip
    return root


@pytest.fixture(scope="module")
def out(results: Path) -> Path:
    assert cli_main(["plot", str(results), "--out", str(results / "report")]) == 0
    return results / "report"


def test_every_file_is_written(out: Path) -> None:
    for stem in ("fig2_activation", "fig3_habituation", "fig4_tradeoff"):
        for ext in ("png", "pdf"):
            f = out / f"{stem}.{ext}"
            assert f.is_file() and f.stat().st_size > 1000, f
    for name in ("runs.csv", "summary.csv", "curves.csv", "report.md"):
        assert (out / name).is_file()


def test_runs_table(out: Path) -> None:
    runs = pd.read_csv(out / "runs.csv")
    assert len(runs) == 9
    assert list(runs["setting"][runs["env"] == IP]) == [
        "baseline", "baseline", "a_T = 0.9", "a_T = 0.9", "h_T = 0.5", "FIFO ≡ a_T = 0.9"
    ]  # fmt: skip
    unfinished = runs[~runs["complete"]]
    assert list(unfinished["path"]) == [f"sweep/aT0.55/{RE}__gwr__1"]


def _row(summary: pd.DataFrame, env: str, setting: str) -> pd.Series:
    rows = summary[(summary["env"] == env) & (summary["setting"] == setting)]
    assert len(rows) == 1, (env, setting)
    return rows.iloc[0]


def test_summary_numbers(out: Path) -> None:
    s = pd.read_csv(out / "summary.csv")
    assert list(s["setting"]) == [
        "baseline", "a_T = 0.9", "h_T = 0.5", "FIFO ≡ a_T = 0.9", "baseline", "a_T = 0.55"
    ]  # fmt: skip
    b = _row(s, IP, "baseline")
    assert (b["seeds"], b["complete"]) == (2, 2)
    assert b["final_nodes_mean"] == 100 and b["final_nodes_std"] == 0
    assert b["final_bytes_mean"] == 4000
    assert b["mean_return_mean"] == pytest.approx((20 + 110 / 3) / 2)
    assert b["mean_return_std"] == pytest.approx((110 / 3 - 20) / 2)  # population std
    assert (b["final_return_mean"], b["final_return_std"]) == (40, 10)
    assert (b["runtime_s_mean"], b["runtime_s_std"]) == (3, 1)
    assert b["memory_pct_of_baseline"] == 100 and b["runtime_ratio"] == 1

    a = _row(s, IP, "a_T = 0.9")  # one sweep seed + one single run, grouped together
    assert (a["seeds"], a["final_nodes_mean"], a["final_nodes_std"]) == (2, 50, 10)
    assert a["memory_pct_of_baseline"] == 50
    assert a["bytes_pct_of_baseline"] == 125  # 5000 B against 4000 B
    assert (a["mean_return_mean"], a["mean_return_std"]) == (15, 5)
    assert (a["final_return_mean"], a["final_return_std"]) == (20, 5)
    assert (a["runtime_s_mean"], a["runtime_ratio"]) == (15, 5)

    h = _row(s, IP, "h_T = 0.5")
    assert (h["group"], h["value"], h["memory_pct_of_baseline"], h["runtime_ratio"]) == (
        "h_T",
        0.5,
        25,
        2,
    )
    f = _row(s, IP, "FIFO ≡ a_T = 0.9")
    assert (f["group"], f["memory_pct_of_baseline"], f["runtime_ratio"]) == ("fifo", 50, 1)

    r = _row(s, RE, "a_T = 0.55")  # the unfinished seed counts with what it logged
    assert (r["seeds"], r["complete"]) == (2, 1)
    assert (r["final_nodes_mean"], r["final_nodes_std"]) == (14, 6)
    assert r["memory_pct_of_baseline"] == 14
    assert (r["mean_return_mean"], r["mean_return_std"]) == (-11, 4)
    assert (r["runtime_s_mean"], r["runtime_ratio"]) == (6, 3)


def test_curves(out: Path) -> None:
    c = pd.read_csv(out / "curves.csv")
    b = c[(c["env"] == IP) & (c["setting"] == "baseline")]
    assert list(b["timestep"]) == [0, 50, 100]
    assert list(b["return_mean"]) == [15, 30, 40]
    assert list(b["return_std"]) == [5, 10, 10]
    assert list(b["memory_mean"]) == [0, 50, 100]
    r = c[(c["env"] == RE) & (c["setting"] == "a_T = 0.55")]
    assert list(r["n"]) == [2, 2, 1]
    assert list(r["memory_mean"]) == [2, 9, 20]
    assert set(c["setting"][c["env"] == IP]) == {
        "baseline", "a_T = 0.9", "h_T = 0.5", "FIFO ≡ a_T = 0.9"
    }  # fmt: skip


def test_last_steps_mean_takes_the_evaluations_after_the_last_20k_steps_began() -> None:
    assert plots.LAST_STEPS == 20_000
    m = pd.DataFrame({"timestep": [0, 77_500, 80_000, 82_500, 100_000],
                      "eval_return_mean": [100.0, 1.0, 2.0, 4.0, 8.0]})  # fmt: skip
    assert plots.last_steps_mean(m, 100_000) == 6.0  # 82.5k and 100k; not the one at 80k
    assert plots.last_steps_mean(m, 100_000, steps=20_001) == 14 / 3  # 80k too
    assert plots.last_steps_mean(m, 110_000) == 8.0  # only 100k is after 90k
    assert math.isnan(plots.last_steps_mean(m.iloc[:2], 100_000))
    curves = m.rename(columns={"eval_return_mean": "return_mean"})
    assert plots.last_steps_mean(curves, 100_000, column="return_mean") == 6.0
    # a 100k-step run evaluated every 2,500 steps (41 evaluations): the 8 from 82.5k to 100k
    run = pd.DataFrame({"timestep": range(0, 100_001, 2_500), "eval_return_mean": range(41)})
    assert plots.last_steps_mean(run, 100_000) == (33 + 34 + 35 + 36 + 37 + 38 + 39 + 40) / 8 == 36.5


def test_report_tables(out: Path) -> None:
    md = (out / "report.md").read_text()
    assert "Table 2: mean total runtime, InvertedPendulum-v5." in md
    assert "Table 3: mean total runtime, Reacher-v5." in md
    assert "| a_T | baseline | 3.0s | 1.00× |" in md
    assert "|  | a_T = 0.9 | 15.0s | 5.00× |" in md
    assert "| h_T | h_T = 0.5 | 6.0s | 2.00× |" in md
    assert "| a_T = 0.9 | 2 | 50 | 4.88 KiB | 50.0 % | 125.0 % | 15.0 ± 5.0 | 20.0 ± 5.0 | 5.00× |" in md
    assert "| a_T = 0.55 | 2 (1 done) | 14 |" in md
    assert "**1 unfinished run**, counted" in md
    assert "![fig2_activation.png](fig2_activation.png)" in md


def test_figure_series(out: Path) -> None:
    c = pd.read_csv(out / "curves.csv")
    fig = figures.curve_figure(c, {"baseline", "a_T", "gwr", "fifo"}, "t")
    (ret_ip, mem_ip), (_, mem_re) = fig.axes[0:2], fig.axes[2:4]
    assert [ln.get_label() for ln in ret_ip.lines] == ["baseline", "a_T = 0.9", "FIFO ≡ a_T = 0.9"]
    # the comparison beside the sweep: a colour of its own and a dotted line
    assert [ln.get_linestyle() for ln in ret_ip.lines] == ["--", "-", ":"]
    assert ret_ip.lines[2].get_color() == "tab:red"
    assert list(mem_ip.lines[1].get_ydata()) == [2, 25, 50]
    assert [ln.get_label() for ln in mem_re.lines] == ["baseline", "a_T = 0.55"]
    fig3 = figures.curve_figure(c, {"baseline", "h_T"}, "t")
    assert len(fig3.axes) == 2  # Reacher has no h_T trial, yet its baseline alone is not shown
    assert [ln.get_label() for ln in fig3.axes[0].lines] == ["baseline", "h_T = 0.5"]


def test_settings_that_differ_elsewhere_are_not_merged(tmp_path: Path) -> None:
    kw = {"returns": [1, 2], "sizes": [2, 4], "wall_s": [0, 1]}
    at_run(tmp_path / "a", 0.9, **kw)
    at_run(tmp_path / "b", 0.9, sampling="edge", **kw)
    plots.make_report(tmp_path, tmp_path / "out")
    s = pd.read_csv(tmp_path / "out" / "summary.csv")
    assert sorted(s["setting"]) == [
        "a_T = 0.9 [sampling=edge]",
        "a_T = 0.9 [sampling=uniform-node]",
    ]
    assert math.isnan(s["memory_pct_of_baseline"][0])  # no baseline: no ratio


def test_setting_labels() -> None:
    assert setting_of({"memory": "fifo", "capacity": 10**6, "max_timesteps": 10**5}).label == "baseline"
    assert setting_of({"memory": "fifo", "capacity": 500, "max_timesteps": 10**5}).label == "FIFO 500"
    s = setting_of({"memory": "gwr", "activation_threshold": 0.95, "habituation_threshold": 0.8})
    assert (s.group, s.label) == ("gwr", "a_T = 0.95, h_T = 0.8")


def test_completion(tmp_path: Path) -> None:
    kw = {"returns": [1, 2], "sizes": [1, 2], "wall_s": [0, 1]}
    assert is_complete(make_run(tmp_path / "a", **kw))  # state.json: finished
    assert not is_complete(make_run(tmp_path / "b", timesteps=[0, 50], **kw))
    assert not is_complete(make_run(tmp_path / "c", finished=False, **kw))  # crashed at the end
    # a folder not written by train: finished when its metrics reach max_timesteps
    assert is_complete(make_run(tmp_path / "d", flat=True, **kw))
    assert not is_complete(make_run(tmp_path / "e", flat=True, timesteps=[0, 50], **kw))
    assert load_run(tmp_path / "d").config["max_timesteps"] == 100


def test_empty_dir_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["plot", str(tmp_path)]) == 1
    assert "no run folders" in capsys.readouterr().err


HEADER = "timestep,eval_return_mean,eval_return_std,memory_size,memory_bytes,wall_s,steps_per_s\r\n"


def test_an_unreadable_run_folder_is_left_out_with_a_warning(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Item 10: one damaged folder used to abort the whole report, and a half-written last row
    was read as data (its memory_bytes 12, the rest NaN)."""
    root = tmp_path / "runs"
    kw = {"returns": [1, 3], "sizes": [2, 4], "wall_s": [0, 1], "bytes_per_item": 100}
    at_run(root / "a", 0.9, seed=0, **kw)
    broken = {
        "cut_in_a_field": HEADER + "0,1,1.0,2,200,0,0.0\r\n100,5,1.0,30,12",
        "cut_in_the_last_field": HEADER + "0,1,1.0,2,200,0,0.0\r\n100,5,1.0,30,3000,2,5",
        "short_row": HEADER + "0,1,1.0,2,200,0,0.0\r\n100,5,1.0\r\n",
        "not_a_number": HEADER + "0,1,1.0,2,200,0,0.0\r\n100,5,1.0,30,3000,2,abc\r\n",
        "no_header": "0,1,1.0,2,200,0,0.0\r\n",
    }
    for i, (name, text) in enumerate(broken.items(), start=1):
        at_run(root / name, 0.9, seed=i, **kw)
        (root / name / "metrics.csv").write_text(text, newline="")
    at_run(root / "config_cut", 0.9, seed=7, **kw)
    (root / "config_cut" / "config.json").write_text('{"config": {"env": "Inv')
    at_run(root / "config_list", 0.9, seed=8, **kw)
    (root / "config_list" / "config.json").write_text("[]")
    at_run(root / "config_seed", 0.9, seed="x", **kw)

    assert cli_main(["plot", str(root), "--out", str(tmp_path / "out")]) == 0
    err = capsys.readouterr().err.splitlines()

    def left_out(name: str, why: str) -> str:
        return f"mapreplay plot: warning: left out {root / name}: {why}"

    m, c = "metrics.csv", "config.json"
    assert err == [
        left_out(
            "config_cut",
            f"{root / 'config_cut' / c}: not readable JSON (JSONDecodeError: "
            "Unterminated string starting at: line 1 column 20 (char 19))",
        ),
        left_out("config_list", f"{root / 'config_list' / c}: expected a JSON object; got list"),
        left_out(
            "config_seed",
            f"{root / 'config_seed' / c}: not a readable run config (ValueError: "
            "invalid literal for int() with base 10: 'x')",
        ),
        left_out(
            "cut_in_a_field",
            f"{root / 'cut_in_a_field' / m}: ends in the middle of a row (a truncated file?)",
        ),
        left_out(
            "cut_in_the_last_field",
            f"{root / 'cut_in_the_last_field' / m}: ends in the middle of a row (a truncated file?)",
        ),
        left_out(
            "no_header",
            f"{root / 'no_header' / m}: the header lacks the column(s) timestep, "
            "eval_return_mean, eval_return_std, memory_size, memory_bytes, wall_s, "
            "steps_per_s",
        ),
        left_out("not_a_number", f"{root / 'not_a_number' / m}: line 3: steps_per_s = 'abc' is not a number"),
        left_out(
            "short_row", f"{root / 'short_row' / m}: line 3 has 3 values for the 7 columns of the header"
        ),
    ]
    runs = pd.read_csv(tmp_path / "out" / "runs.csv")
    assert list(runs["path"]) == ["a"] and list(runs["final_bytes"]) == [400]
    md = (tmp_path / "out" / "report.md").read_text()
    assert "**Left out, unreadable (8):** `config_cut` (" in md

    # nothing readable at all: the error says so
    (root / "a" / "metrics.csv").write_text(HEADER + "0,1")
    assert cli_main(["plot", str(root), "--out", str(tmp_path / "out2")]) == 1
    assert capsys.readouterr().err.splitlines()[-1] == (
        f"mapreplay plot: no readable run folders under {root} (9 left out)"
    )


def test_a_finished_run_whose_metrics_stop_early_is_unfinished(tmp_path: Path) -> None:
    """Item 10: state.json says finished but metrics.csv stops at step 50 of 100: reported as
    unfinished (it was counted as finished)."""
    kw = {"returns": [1, 2], "sizes": [1, 2], "wall_s": [0, 1]}
    at_run(tmp_path / "whole", 0.9, seed=0, **kw)
    early = at_run(tmp_path / "early", 0.9, seed=1, timesteps=[0, 50], finished=True, **kw)
    assert is_complete(early) and not load_run(early).complete
    warnings: list[str] = []
    plots.make_report(tmp_path, tmp_path / "out", warn=warnings.append)
    assert warnings == [
        f"{early}: state.json says finished, but metrics.csv stops at step 50 of 100; counted as unfinished"
    ]
    runs = pd.read_csv(tmp_path / "out" / "runs.csv")
    assert dict(zip(runs["path"], runs["complete"], strict=True)) == {"whole": True, "early": False}
    s = pd.read_csv(tmp_path / "out" / "summary.csv")
    assert (s["seeds"][0], s["complete"][0]) == (2, 1)
    assert "**1 unfinished run**" in (tmp_path / "out" / "report.md").read_text()


def test_labels_keep_clear_of_points_labels_and_the_frame():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mapreplay.plots.figures import label_points as _label_points

    fig, ax = plt.subplots(figsize=(6, 4))
    ax.set_xlim(0, 10)
    ax.set_ylim(0, 10)
    fig.canvas.draw()
    # alpha's label, right and above, would run over beta's point half a unit (about 25 px) to
    # its right: it goes right and below. beta's is then free where it is first tried. gamma sits
    # at the right edge: its label goes left. The empty label only keeps its point clear.
    _label_points(ax, [5.0, 5.5, 9.95, 1.0], [5.0, 5.0, 2.0, 1.0], ["alpha", "beta", "gamma", ""])
    placed = [(t.get_text(), tuple(t.xyann), t.get_horizontalalignment()) for t in ax.texts]
    assert placed == [("alpha", (4, -11), "left"), ("beta", (4, 3), "left"), ("gamma", (-4, 3), "right")]
    plt.close(fig)


def test_reacher_labels_do_not_overlap(tmp_path: Path):
    """Figure 4's Reacher panel, whose labels ran into each other: the a_T and h_T sweeps' final
    points as measured (nodes, mean return), a legend, and not one label box overlapping
    another, or leaving the axes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mapreplay.plots.figures import label_points as _label_points
    from mapreplay.plots.figures import overlap as _overlap

    pts = {"a_T=0.91": (101_796, -12.4), "a_T=0.83": (97_228, -12.3), "a_T=0.68": (54_633, -12.0),
           "a_T=0.55": (33_214, -12.9), "h_T=0.9": (67_190, -12.5), "h_T=0.65": (52_713, -12.5),
           "FIFO ≡ a_T=0.55": (33_214, -14.5), "a_T=0.55 (authors')": (24_390, -13.9),
           "": (100_000, -12.6)}  # fmt: skip
    fig, ax = plt.subplots(figsize=(4.6, 3.7))
    xs, ys = zip(*pts.values(), strict=True)
    ax.plot(xs, ys, "o", label="points")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.canvas.draw()
    _label_points(ax, xs, ys, list(pts))
    r = fig.canvas.get_renderer()
    frame = ax.get_window_extent(r)
    boxes = [(b.x0, b.y0, b.x1, b.y1) for b in (t.get_window_extent(r) for t in ax.texts)]
    assert sorted(t.get_text() for t in ax.texts) == sorted(k for k in pts if k)
    for i, a in enumerate(boxes):
        assert frame.x0 <= a[0] and a[2] <= frame.x1 and frame.y0 <= a[1] and a[3] <= frame.y1
        assert not any(_overlap(a, b) for b in boxes[i + 1 :])
    plt.close(fig)


def test_point_labels_are_short() -> None:
    from mapreplay.plots.figures import point_label as _point_label

    assert _point_label("a_T = 0.96") == "a_T=0.96"
    assert _point_label("a_T = 0.96, h_T = 1, authors' code") == "a_T=0.96 (authors')"
    assert _point_label("FIFO ≡ a_T = 0.92") == "FIFO ≡ a_T=0.92"


def test_figure_4_has_a_bytes_row():
    import pandas as pd

    from mapreplay.plots.figures import tradeoff_figure as _tradeoff_figure

    summary = pd.DataFrame(
        {"env": ["E", "E"], "group": ["baseline", "a_T"], "setting": ["baseline", "a_T = 0.9"],
         "final_nodes_mean": [100.0, 50.0], "final_bytes_mean": [2.0**20, 3 * 2.0**20],
         "mean_return_mean": [1.0, 2.0], "mean_return_std": [0.0, 0.0]}
    )  # fmt: skip
    fig = _tradeoff_figure(summary)
    top, bottom = fig.axes[0], fig.axes[1]
    assert top.get_xlabel() == "final memory size (nodes / rows)"
    assert bottom.get_xlabel() == "final memory (MiB)"
    xs = sorted(x for line in bottom.get_lines() for x in line.get_xdata())
    assert xs[0] == 1.0 and xs[-1] == 3.0  # bytes in MiB


def test_figure_4_gives_each_group_one_colour_in_every_panel():
    """The authors'-code points were red beside an h_T sweep and orange without one: the
    colour came from the order the groups were drawn in."""
    import pandas as pd
    from matplotlib.colors import to_hex

    from mapreplay.plots.figures import tradeoff_figure as _tradeoff_figure

    rows = [("A", "a_T", "a_T = 0.9"), ("A", "h_T", "h_T = 0.5"), ("A", "authors", "x"),
            ("B", "a_T", "a_T = 0.9"), ("B", "authors", "x")]  # fmt: skip
    summary = pd.DataFrame(
        {"env": [r[0] for r in rows], "group": [r[1] for r in rows], "setting": [r[2] for r in rows],
         "final_nodes_mean": [50.0, 60.0, 70.0, 50.0, 70.0], "final_bytes_mean": [2.0**20] * 5,
         "mean_return_mean": [1.0, 2.0, 3.0, 1.0, 3.0], "mean_return_std": [0.0] * 5}
    )  # fmt: skip
    fig = _tradeoff_figure(summary)
    for ax in fig.axes:
        colours = {to_hex(line.get_color()) for line in ax.get_lines() if 3.0 in line.get_ydata()}
        assert colours == {to_hex("C3")}


# ---------------------------------------------------------------------------------------------
# --archive: the tables of runs whose folders are gone


def test_archived_runs_join_the_run_folders(out: Path, tmp_path: Path) -> None:
    """The module's report is the archive; a new folder holds a new Reacher h_T run and a new
    Reacher baseline, which replaces the archive's (the folders win); the archive's other settings
    join every table."""
    new = tmp_path / "new"
    fifo_run(new / "baseline" / f"{RE}__fifo__0", env=RE, returns=[-8, -4, -2],
             sizes=[0, 50, 100], wall_s=[0, 2, 4])  # fmt: skip
    ht_run(new / "hT0.3" / f"{RE}__gwr__0", 0.3, env=RE, returns=[-9, -7, -3],
           sizes=[2, 5, 10], wall_s=[0, 1, 2], bytes_per_item=100)  # fmt: skip
    assert cli_main(["plot", str(new), "--out", str(tmp_path / "rep"), "--archive", str(out)]) == 0
    runs = pd.read_csv(tmp_path / "rep" / "runs.csv")
    assert list(zip(runs["env"], runs["setting"], runs["path"], strict=True)) == [
        (IP, "baseline", f"archive:sweep/baseline/{IP}__fifo__0"),
        (IP, "baseline", f"archive:sweep/baseline/{IP}__fifo__1"),
        (IP, "a_T = 0.9", f"archive:sweep/aT0.9/{IP}__gwr__0"),
        (IP, "a_T = 0.9", f"archive:runs/{IP}__gwr__1__20250101"),
        (IP, "h_T = 0.5", f"archive:runs/{IP}__gwr__0__20250102"),
        (IP, "FIFO ≡ a_T = 0.9", f"archive:sweep/fifo_match/{IP}__fifo__0"),
        (RE, "baseline", f"baseline/{RE}__fifo__0"),  # the folder's, not the archive's
        (RE, "a_T = 0.55", f"archive:sweep/aT0.55/{RE}__gwr__0"),
        (RE, "a_T = 0.55", f"archive:sweep/aT0.55/{RE}__gwr__1"),
        (RE, "h_T = 0.3", f"hT0.3/{RE}__gwr__0"),
    ]
    assert list(runs["complete"]) == [True] * 8 + [False, True]
    summary = pd.read_csv(tmp_path / "rep" / "summary.csv").set_index(["env", "setting"])
    # Reacher's ratios are to the new baseline: final 100 rows, 4 s
    assert summary.loc[(RE, "h_T = 0.3"), "memory_pct_of_baseline"] == pytest.approx(10.0)
    assert summary.loc[(RE, "a_T = 0.55"), "runtime_ratio"] == pytest.approx(6 / 4)  # (8 + 4) / 2
    assert summary.loc[(IP, "a_T = 0.9"), "mean_return_mean"] == pytest.approx(15.0)
    curves = pd.read_csv(tmp_path / "rep" / "curves.csv")
    re_base = curves[(curves["env"] == RE) & (curves["setting"] == "baseline")]
    assert list(re_base["return_mean"]) == [-8, -4, -2]  # the archive's Reacher baseline is dropped
    ip_at = curves[(curves["env"] == IP) & (curves["setting"] == "a_T = 0.9")]
    assert list(ip_at["return_mean"]) == [10, 15, 20]
    for stem in ("fig2_activation", "fig3_habituation", "fig4_tradeoff"):
        assert (tmp_path / "rep" / f"{stem}.png").stat().st_size > 1000
    report = (tmp_path / "rep" / "report.md").read_text()
    assert f"Of these, 8 runs come from the tables in `{out}`" in report


@pytest.mark.parametrize(
    "damage, message",
    [
        (lambda a: (a / "curves.csv").unlink(), "no curves.csv there"),
        (lambda a: (a / "runs.csv").write_text("env,setting\nA,b\n"), "runs.csv lacks the columns"),
    ],
)
def test_a_bad_archive_is_refused_and_nothing_is_written(
    out: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: Any, message: str
) -> None:
    archive = tmp_path / "archive"
    archive.mkdir()
    for name in ("runs.csv", "curves.csv"):
        (archive / name).write_bytes((out / name).read_bytes())
    damage(archive)
    new = tmp_path / "new"
    fifo_run(new / "baseline" / f"{RE}__fifo__0", env=RE, returns=[-8, -4, -2],
             sizes=[0, 50, 100], wall_s=[0, 2, 4])  # fmt: skip
    # exit 2 (issue 25): what plot was given, as for a bad argument
    assert cli_main(["plot", str(new), "--out", str(tmp_path / "rep"), "--archive", str(archive)]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "rep").exists()


def test_the_report_names_its_folder_relative_to_the_working_directory(
    out: Path, results: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert f"From `{results}`: 9 runs" in (out / "report.md").read_text()  # tmp is not under cwd
    monkeypatch.chdir(results.parent)
    plots.make_report(results, results / "report_rel")
    assert f"From `{results.name}`: 9 runs" in (results / "report_rel" / "report.md").read_text()


def test_an_output_folder_above_the_results_leaves_out_no_run(results: Path, tmp_path: Path) -> None:
    """plot docs/results/runs --out docs/results: the runs lie inside the output folder."""
    top = tmp_path / "docs"
    runs = top / "runs"
    fifo_run(runs / "baseline" / f"{RE}__fifo__0", env=RE, returns=[-8, -4, -2],
             sizes=[0, 50, 100], wall_s=[0, 2, 4])  # fmt: skip
    plots.make_report(runs, top)
    assert list(pd.read_csv(top / "runs.csv")["path"]) == [f"baseline/{RE}__fifo__0"]


def test_a_run_folder_inside_an_output_folder_within_the_results_is_left_out(tmp_path: Path) -> None:
    root = tmp_path / "res"
    fifo_run(root / "baseline" / f"{RE}__fifo__0", env=RE, returns=[-8, -4, -2],
             sizes=[0, 50, 100], wall_s=[0, 2, 4])  # fmt: skip
    fifo_run(root / "plots" / "copy" / f"{RE}__fifo__1", env=RE, seed=1, returns=[-8, -4, -2],
             sizes=[0, 50, 100], wall_s=[0, 2, 4])  # fmt: skip
    plots.make_report(root)
    assert list(pd.read_csv(root / "plots" / "runs.csv")["path"]) == [f"baseline/{RE}__fifo__0"]
