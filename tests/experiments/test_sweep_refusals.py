"""``mapreplay sweep`` (issue 25, items 1, 3 and 4): what used to pass ``--dry-run`` and go wrong
later, or fail in a traceback, is one line and exit 2 at ``--dry-run``, and nothing is written:
two settings plotted under one label, damaged finished source runs, ``--num-cpus -1`` (which
hung), matches that can never be met, capacities of 2**62."""

from __future__ import annotations

from pathlib import Path

import pytest

from mapreplay.cli import main as cli_main
from mapreplay.experiments import sweep as sw

FAKE = "run_fixtures:fake_train"
IP = "InvertedPendulum-v5"
HEAD = (
    'name = "t"\nseeds = 2\n[base]\nenv = "InvertedPendulum-v5"\nmax_timesteps = 100\n'
    "habituation_threshold = 1.0\n"
)


def toml(tmp_path: Path, settings: str) -> Path:
    cfg = tmp_path / "s.toml"
    cfg.write_text(HEAD + settings)
    return cfg


def dry_run(cfg: Path, storage: Path, *extra: str) -> int:
    return cli_main(["sweep", str(cfg), "--storage", str(storage), "--dry-run", *extra])


def one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


GIVEN_A = '[[settings]]\nname = "fifo_a"\ncapacity_per_seed = [200, 300]\ncapacity_label = "a_T = 0.92"\n'
GIVEN_B = '[[settings]]\nname = "fifo_b"\ncapacity_per_seed = [600, 700]\ncapacity_label = "a_T = 0.92"\n'
SOURCE = '[[settings]]\nname = "aT0.92"\nactivation_threshold = 0.92\n'
MATCH = '[[settings]]\nname = "fifo_match"\ncapacity = "match:aT0.92"\n'


@pytest.mark.parametrize(
    "settings, first, second",
    [(GIVEN_A + GIVEN_B, "fifo_a", "fifo_b"), (SOURCE + MATCH + GIVEN_B, "fifo_match", "fifo_b")],
    ids=["two capacity_labels", "a capacity_label and a match"],
)
def test_two_settings_plotted_under_one_label_are_refused(tmp_path, capsys, settings, first, second):
    cfg = toml(tmp_path, settings)
    assert dry_run(cfg, tmp_path / "sweeps") == 2
    assert one_line(capsys) == (
        f"mapreplay sweep: {cfg}: settings {first!r} and {second!r} would both be plotted as 'FIFO ≡ a_T = "
        "0.92' (InvertedPendulum-v5); give each its own capacity_label\n"
    )
    assert not (tmp_path / "sweeps").exists()


def test_two_matches_of_one_source_pass_and_plot_apart(tmp_path, capsys):
    """A mean-matched and a per-seed-matched FIFO of one setting: one label, two sweep settings
    (plot tells them apart: tests/plots/test_plot_refusals.py)."""
    cfg = toml(
        tmp_path, SOURCE + MATCH + '[[settings]]\nname = "seeded"\ncapacity = "match:aT0.92:per-seed"\n'
    )
    assert dry_run(cfg, tmp_path / "sweeps") == 0


@pytest.mark.parametrize(
    "settings, message",
    [
        (
            '[[settings]]\nname = "aT0.9"\nenv = "Reacher-v5"\nactivation_threshold = 0.9\n'
            '[[settings]]\nname = "fifo_bytes"\ncapacity = "match-bytes:aT0.9"\n',
            "fifo_bytes: capacity = 'match-bytes:aT0.9' matches aT0.9, which runs no InvertedPendulum-v5 "
            "(only "
            "Reacher-v5): give them the same env",
        ),
        (
            '[[settings]]\nname = "aT0.9"\nseeds = [0]\nactivation_threshold = 0.9\n'
            '[[settings]]\nname = "seeded"\ncapacity = "match:aT0.9:per-seed"\n',
            "seeded: capacity = 'match:aT0.9:per-seed' matches aT0.9 seed by seed, and it has no seed 1 of "
            "InvertedPendulum-v5 (its seeds: [0])",
        ),
        (
            '[[settings]]\nname = "aT0.9"\nseeds = [0]\nactivation_threshold = 0.9\n'
            '[[settings]]\nname = "bytes"\nmemory = "reservoir"\ncapacity = "match-bytes:aT0.9"\n',
            "bytes: capacity = 'match-bytes:aT0.9' matches aT0.9 seed by seed, and it has no seed 1 of "
            "InvertedPendulum-v5 (its seeds: [0])",
        ),
        (
            '[[settings]]\nname = "big"\nmemory = "fifo"\ncapacity = 4611686018427387904\n',
            "settings[0] (big): capacity must be below 2**62; got 4611686018427387904",
        ),
        (
            '[[settings]]\nname = "big"\ncapacity_per_seed = [4611686018427387904, 5]\n',
            "settings[0] (big): capacity_per_seed must list one positive integer for each of the seeds "
            "[0, 1], "
            "each below 2**62; got [4611686018427387904, 5]",
        ),
    ],
    ids=[
        "match-bytes of another env",
        "per-seed match of a seed not run",
        "match-bytes of a seed not run",
        "capacity 2**62",
        "capacity_per_seed 2**62",
    ],
)
def test_what_can_never_run_is_refused_at_the_dry_run(tmp_path, capsys, settings, message):
    cfg = toml(tmp_path, settings)
    assert dry_run(cfg, tmp_path / "sweeps") == 2
    assert one_line(capsys) == f"mapreplay sweep: {cfg}: {message}\n"
    assert not (tmp_path / "sweeps").exists()


@pytest.mark.parametrize("cpus", ["-1", "0"])
def test_num_cpus_below_one_is_refused(tmp_path, capsys, cpus):
    """--local --num-cpus -1 waited forever without starting a trial."""
    cfg = toml(tmp_path, SOURCE)
    assert cli_main(["sweep", str(cfg), "--storage", str(tmp_path / "s"), "--local", "--num-cpus", cpus]) == 2
    assert (
        one_line(capsys)
        == f"mapreplay: error: --num-cpus must be a positive integer (trials at a time); got {cpus}\n"
    )
    assert not (tmp_path / "s").exists()


# ---------------------------------------------------------------------------------------------
# damaged finished source runs: IndexError, RunFolderError and JSONDecodeError tracebacks


def cut_rows(run: Path) -> str:
    text = (run / "metrics.csv").read_text()
    (run / "metrics.csv").write_text(text.splitlines(keepends=True)[0])
    return f"{run / 'metrics.csv'}: no rows, so no final memory bytes to match"


def cut_mid_row(run: Path) -> str:
    (run / "metrics.csv").write_text((run / "metrics.csv").read_text()[:-5])
    file = run / "metrics.csv"
    why = "ends in the middle of a row (a truncated file?)"
    return f"cannot read the final memory bytes of {run}: {file}: {why}"


def cut_config(run: Path) -> str:
    (run / "config.json").write_text('{"config": {"env": "Inv')
    return (
        f"aT0.9/{run.name} is finished, but {run / 'config.json'}: not readable JSON (JSONDecodeError: "
        f"Unterminated string starting at: line 1 column 20 (char 19)); repair or remove {run}"
    )


@pytest.mark.parametrize(
    "damage", [cut_rows, cut_mid_row, cut_config], ids=["header only", "truncated", "config"]
)
def test_a_damaged_finished_source_is_one_line_at_the_dry_run(tmp_path, capsys, damage):
    cfg = toml(
        tmp_path,
        '[[settings]]\nname = "aT0.9"\nactivation_threshold = 0.9\n'
        '[[settings]]\nname = "fifo_bytes"\ncapacity = "match-bytes:aT0.9"\n',
    )
    storage = tmp_path / "sweeps"
    s = sw.load_sweep(cfg, storage)
    report = sw.run_sweep(s, sw.LocalBackend(1), runner=FAKE, only=["aT0.9"], log=lambda m: None)
    assert report.ok and len(report.ran) == 2
    message = damage(s.results / "aT0.9" / f"{IP}__gwr__0")
    before = snapshot(storage)
    assert dry_run(cfg, storage) == 2
    assert one_line(capsys) == f"mapreplay sweep: {message}\n"
    assert snapshot(storage) == before
