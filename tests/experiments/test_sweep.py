"""``mapreplay sweep``: the grid a file expands to, skip-finished resume, the memory-matched FIFO
(with a fake runner, no Ray), and a real two-trial sweep on Ray that is stopped and resumed."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from mapreplay.cli import main as cli_main
from mapreplay.experiments import sweep as sw
from mapreplay.experiments.results import is_complete, load_run, read_json
from run_fixtures import at_run

FAKE = "run_fixtures:fake_train"
TESTS = Path(__file__).parents[1]  # tests/


def grid(**top: Any) -> dict[str, Any]:
    data: dict[str, Any] = {
        "name": "t",
        "seeds": 2,
        "base": {"env": "InvertedPendulum-v5", "max_timesteps": 100, "habituation_threshold": 1.0},
        "settings": [
            {"name": "baseline", "memory": "fifo"},
            {"name": "aT0.9", "activation_threshold": 0.9},
            {"name": "match", "capacity": "match:aT0.9"},
            {"name": "match_seed", "capacity": "match:aT0.9:per-seed", "seeds": [1]},
        ],
    }
    data.update(top)
    return data


def calls(results: Path) -> list[str]:
    f = results / "calls.txt"
    return f.read_text().split() if f.exists() else []


# ---------------------------------------------------------------------------------------------
# the grid


def test_grid_expands_settings_envs_and_seeds(tmp_path: Path) -> None:
    s = sw.build_sweep(grid(), tmp_path)
    assert s.results == (tmp_path / "t").resolve()
    assert [t.id for t in s.trials] == [
        "baseline/InvertedPendulum-v5__fifo__0", "baseline/InvertedPendulum-v5__fifo__1",
        "aT0.9/InvertedPendulum-v5__gwr__0", "aT0.9/InvertedPendulum-v5__gwr__1",
        "match/InvertedPendulum-v5__fifo__0", "match/InvertedPendulum-v5__fifo__1",
        "match_seed/InvertedPendulum-v5__fifo__1",
    ]  # fmt: skip
    t = s.trials[3]
    assert t.run_dir == s.results / "aT0.9" / "InvertedPendulum-v5__gwr__1"
    assert t.config["activation_threshold"] == 0.9 and t.config["habituation_threshold"] == 1.0
    assert (t.config["seed"], t.config["torch_threads"], t.config["progress"]) == (1, 1, False)
    assert t.config["runs_dir"] == str(s.results / "aT0.9")
    assert t.config["eval_freq"] == 2_500  # TrainConfig's default where the file says nothing
    assert [len(p) for p in s.phases()] == [4, 3]
    assert s.trials[4].match == sw.Match("aT0.9") and s.trials[4].config["memory"] == "fifo"
    assert s.trials[6].match == sw.Match("aT0.9", per_seed=True)

    two = sw.build_sweep(
        {"seeds": [3], "settings": [{"name": "b", "memory": "fifo", "env": ["A-v5", "B-v5"]}]},
        tmp_path,
    )
    assert [t.id for t in two.trials] == ["b/A-v5__fifo__3", "b/B-v5__fifo__3"]


@pytest.mark.parametrize(
    "change, message",
    [
        ({"base": {"activation_treshold": 0.9}}, "not TrainConfig settings"),
        ({"base": {"seed": 3}}, "set by the sweep"),
        ({"seeds": 0}, "at least one"),
        ({"settings": [{"name": "a b"}]}, "needs a name"),
        ({"settings": [{"name": "a"}, {"name": "a", "seeds": [5]}]}, "used twice"),
        ({"settings": [{"name": "m", "capacity": "match:nope"}]}, "not a setting"),
        ({"settings": [{"name": "m", "memory": "gwr", "capacity": "match:m"}]}, "for memory"),
        ({"oops": 1}, "unknown top-level"),
    ],
)
def test_bad_sweep_files_are_refused(tmp_path: Path, change: dict[str, Any], message: str) -> None:
    with pytest.raises(sw.SweepError, match=message):
        sw.build_sweep(grid(**change), tmp_path)


SMALL_TOML = """
seeds = 2

[base]
env = "InvertedPendulum-v5"
max_timesteps = 600
habituation_threshold = 1.0
{base}

[[settings]]
name = "baseline"
memory = "fifo"

[[settings]]
name = "aT0.9"
activation_threshold = 0.9
{setting}
"""


@pytest.mark.parametrize(
    "base, setting, message",
    [
        (
            "",
            "habituation_threshold = 1.5",
            "settings[1] (aT0.9): habituation_threshold must be in (0, 1]; got 1.5",
        ),
        (
            "",
            'habituation_threshold = "high"',
            "settings[1] (aT0.9): habituation_threshold must be a real number (an int or a float); got "
            "'high'",
        ),
        (
            'max_timesteps = "600"',
            "",
            "settings[0] (baseline): max_timesteps must be a positive integer; got '600'",
        ),
        ("", "env = []", "settings[1] (aT0.9): env = [] names no environment; give an id or a list of ids"),
        (
            "",
            'env = ["Reacher-v5", 3]',
            "settings[1] (aT0.9): env must be an environment id or a list of ids; got ['Reacher-v5', 3]",
        ),
    ],
)
def test_every_trial_is_checked_before_anything_runs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], base: str, setting: str, message: str
) -> None:
    """Item 9: these used to pass the dry run and fail in every trial (env = [] gave 0 trials
    and exit 0); now the dry run shows the error, in one line, and nothing is written."""
    cfg = tmp_path / "s.toml"
    text = SMALL_TOML.replace("{base}", base).replace("{setting}", setting)
    if base.startswith("max_timesteps"):
        text = text.replace("max_timesteps = 600\n", "")
    cfg.write_text(text)
    storage = tmp_path / "sweeps"
    for extra in (["--dry-run"], ["--local"]):
        assert cli_main(["sweep", str(cfg), "--storage", str(storage), *extra]) == 2
        assert capsys.readouterr().err == f"mapreplay sweep: {cfg}: {message}\n"
    assert not storage.exists()


@pytest.mark.parametrize(
    "write, message",
    [
        (None, "cannot read the sweep file {cfg}: No such file or directory"),
        (lambda p: p.mkdir(), "cannot read the sweep file {cfg}: Is a directory"),
        (
            lambda p: p.write_bytes(b'name = "caf\xe9"\n'),
            "{cfg}: not a text file in UTF-8, as TOML must be ('utf-8' codec can't decode byte 0xe9 in "
            "position 11: invalid continuation byte)",
        ),
        (
            lambda p: p.write_text("base = 3\n[[settings]]\nname = 'a'\n"),
            "{cfg}: base must be a table of TrainConfig settings ([base]); got 3",
        ),
        (
            lambda p: p.write_text("settings = [3]\n"),
            "{cfg}: settings[0] must be a table ([[settings]]); got 3",
        ),
    ],
)
def test_an_unreadable_sweep_file_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], write: Any, message: str
) -> None:
    """Item 9: each of these was a traceback (FileNotFoundError, UnicodeDecodeError, TypeError)."""
    cfg = tmp_path / "s.toml"
    if write is not None:
        write(cfg)
    assert cli_main(["sweep", str(cfg), "--storage", str(tmp_path / "sweeps"), "--dry-run"]) == 2
    assert capsys.readouterr().err == f"mapreplay sweep: {message.format(cfg=cfg)}\n"


def test_load_sweep_reads_toml_and_the_shipped_configs_parse(tmp_path: Path) -> None:
    configs = sorted((TESTS.parent / "configs").glob("*.toml"))
    assert len(configs) >= 10
    for path in configs:
        s = sw.load_sweep(path, tmp_path)
        assert s.trials, path
    ip = sw.load_sweep(TESTS.parent / "configs" / "invertedpendulum_at.toml", tmp_path)
    assert sorted({t.setting for t in ip.trials}) == [
        "aT0.88", "aT0.92", "aT0.96", "aT0.98", "baseline"
    ]  # fmt: skip
    assert len(ip.trials) == 50 and {t.config["max_timesteps"] for t in ip.trials} == {100_000}


# ---------------------------------------------------------------------------------------------
# resume and the matched FIFO, with a fake runner and no Ray


def test_matched_capacity_is_read_from_the_matching_runs(tmp_path: Path) -> None:
    s = sw.build_sweep(grid(), tmp_path)
    ready, waiting = sw.resolve_matches(s)
    assert ready == [] and len(waiting) == 3
    assert "waits for aT0.9/InvertedPendulum-v5__gwr__0" in waiting[0][1]
    # hand-made finished runs of aT0.9: final sizes 40 (seed 0) and 61 (seed 1)
    for seed, size in ((0, 40), (1, 61)):
        at_run(s.results / "aT0.9" / f"InvertedPendulum-v5__gwr__{seed}", 0.9, seed=seed,
               returns=[0, 1], sizes=[2, size], wall_s=[0, 1])  # fmt: skip
    ready, waiting = sw.resolve_matches(s)
    assert waiting == []
    assert [(t.id, t.config["capacity"]) for t in ready] == [
        ("match/InvertedPendulum-v5__fifo__0", 50),  # round(mean(40, 61)) = round(50.5) = 50
        ("match/InvertedPendulum-v5__fifo__1", 50),
        ("match_seed/InvertedPendulum-v5__fifo__1", 61),  # the same seed's size
    ]
    meta = sw.trial_meta(s, ready[0])
    assert meta["match"] == {"setting": "aT0.9", "label": "a_T = 0.9", "per_seed": False,
                             "capacity": 50}  # fmt: skip


def test_given_capacities_size_each_seed_and_label_the_setting(tmp_path: Path) -> None:
    data = {"seeds": [0, 2], "base": {"env": "InvertedPendulum-v5", "max_timesteps": 100},
            "settings": [{"name": "fifo_nodes", "capacity_per_seed": [40, 61],
                          "capacity_label": "a_T = 0.92"},
                         {"name": "res", "memory": "reservoir", "capacity_per_seed": [7, 9]}]}  # fmt: skip
    s = sw.build_sweep(data, tmp_path)
    assert [(t.id, t.config["memory"], t.config["capacity"]) for t in s.trials] == [
        ("fifo_nodes/InvertedPendulum-v5__fifo__0", "fifo", 40),
        ("fifo_nodes/InvertedPendulum-v5__fifo__2", "fifo", 61),
        ("res/InvertedPendulum-v5__reservoir__0", "reservoir", 7),
        ("res/InvertedPendulum-v5__reservoir__2", "reservoir", 9),
    ]
    assert [len(p) for p in s.phases()] == [4]  # nothing to wait for
    assert sw.trial_meta(s, s.trials[1])["match"] == {
        "label": "a_T = 0.92", "per_seed": True, "capacity": 61, "given": True}  # fmt: skip
    assert sw.trial_meta(s, s.trials[3])["match"]["label"] == "res"  # no label: the setting's name
    # a capacity (or a match) in [base] is replaced, not matched
    based = sw.build_sweep({**data, "base": {**data["base"], "capacity": "match:x"}}, tmp_path)
    assert [t.config["capacity"] for t in based.trials] == [40, 61, 7, 9]
    assert all(t.match is None for t in based.trials)
    report = sw.run_sweep(s, sw.LocalBackend(1), runner=FAKE, log=lambda _: None)
    assert report.ok and len(report.ran) == 4
    run = load_run(s.results / "fifo_nodes" / "InvertedPendulum-v5__fifo__2")
    assert run.config["capacity"] == 61 and run.setting.label == "FIFO ≡ a_T = 0.92"


@pytest.mark.parametrize(
    "setting, message",
    [
        ({"capacity_per_seed": [40]}, r"one positive integer for each of the seeds \[0, 1\]"),
        ({"capacity_per_seed": [40, 0]}, "one positive integer"),
        ({"capacity_per_seed": [40, True]}, "one positive integer"),
        ({"capacity_per_seed": "40"}, "one positive integer"),
        ({"capacity_per_seed": [4, 5], "capacity": 9}, "not both"),
        ({"capacity_per_seed": [4, 5], "memory": "gwr"}, "for memory = 'fifo' or 'reservoir'"),
        ({"capacity_per_seed": [4, 5], "env": ["A-v5", "B-v5"]}, "names 2"),
        ({"capacity_label": "x"}, "beside capacity_per_seed"),
        ({"capacity_per_seed": [4, 5], "capacity_label": ""}, "non-empty string"),
    ],
)
def test_bad_given_capacities_are_refused(tmp_path: Path, setting: dict[str, Any], message: str) -> None:
    data = {"seeds": 2, "base": {"env": "InvertedPendulum-v5"}, "settings": [{"name": "b", **setting}]}
    with pytest.raises(sw.SweepError, match=message):
        sw.build_sweep(data, tmp_path)


def test_local_sweep_runs_phases_and_skips_finished_trials(tmp_path: Path) -> None:
    s = sw.build_sweep(grid(), tmp_path)
    report = sw.run_sweep(s, sw.LocalBackend(1), runner=FAKE, log=lambda _: None)
    assert report.ok and len(report.ran) == 7 and report.done_before == []
    assert len(calls(s.results)) == 7
    # phase 2 ran after phase 1, with capacities from the fake sizes 100 and 110
    assert load_run(s.results / "match" / "InvertedPendulum-v5__fifo__0").config["capacity"] == 105
    seeded = s.results / "match_seed" / "InvertedPendulum-v5__fifo__1"
    assert load_run(seeded).config["capacity"] == 110
    assert read_json(seeded / "sweep.json")["match"]["capacity"] == 110

    # stop in the middle: one aT0.9 run and one matched run lose their finish
    for name in ("aT0.9/InvertedPendulum-v5__gwr__1", "match/InvertedPendulum-v5__fifo__0"):
        (s.results / name / "state.json").write_text('{"status": "interrupted"}')
    s = sw.build_sweep(grid(), tmp_path)
    report = sw.run_sweep(s, sw.LocalBackend(1), runner=FAKE, log=lambda _: None)
    assert report.ok and len(report.done_before) == 5
    assert report.ran == ["aT0.9/InvertedPendulum-v5__gwr__1", "match/InvertedPendulum-v5__fifo__0"]
    assert len(calls(s.results)) == 9  # nothing finished ran twice

    # a third time: nothing to do
    report = sw.run_sweep(sw.build_sweep(grid(), tmp_path), sw.LocalBackend(1), runner=FAKE,
                          log=lambda _: None)  # fmt: skip
    assert report.ok and report.ran == [] and len(report.done_before) == 7


def test_a_finished_run_with_other_settings_is_an_error(tmp_path: Path) -> None:
    sw.run_sweep(sw.build_sweep(grid(), tmp_path), sw.LocalBackend(1), runner=FAKE,
                 only=["aT0.9"], log=lambda _: None)  # fmt: skip
    changed = grid()
    changed["settings"][1]["activation_threshold"] = 0.8
    with pytest.raises(sw.SweepError, match="activation_threshold: 0.9 there, 0.8 here"):
        sw.run_sweep(sw.build_sweep(changed, tmp_path), sw.LocalBackend(1), runner=FAKE)


def test_the_variant_sets_each_trials_sampling(tmp_path: Path) -> None:
    from mapreplay.training.config import TrainConfig

    data = {"seeds": [0], "settings": [
        {"name": "paper"}, {"name": "authors", "variant": "authors-code"},
        {"name": "edge", "sampling": "edge-count"}, {"name": "fifo", "memory": "fifo"},
    ]}  # fmt: skip
    s = sw.build_sweep(data, tmp_path)
    assert [(t.config["variant"], t.config["sampling"]) for t in s.trials] == [
        ("paper", "uniform-node"), ("authors-code", "edge-count"), ("paper", "edge-count"),
        ("paper", "uniform-node"),
    ]  # fmt: skip
    for t in s.trials:  # exactly what the run will record, so a finished one is recognised
        assert TrainConfig.from_dict(t.config).to_dict() == t.config


def test_ray_temp_dir_is_short(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    d = sw.ray_temp_dir(Path("/some/very/long/path" * 10))
    assert len(str(d)) <= sw.MAX_RAY_TEMP_LEN and d.name.startswith("mr-") and len(d.name) == 11
    short = tmp_path.root + "tmp"  # /tmp: the temporary folder when it is short enough
    monkeypatch.setattr(tempfile, "tempdir", short)
    assert sw.ray_temp_dir(Path("r")).parent == Path(short)
    monkeypatch.setattr(tempfile, "tempdir", "/tmp/" + "x" * 40)  # too long for Ray's sockets
    assert sw.ray_temp_dir(Path("r")).parent == Path("/tmp")


# ---------------------------------------------------------------------------------------------
# Ray, with the real trainer

TINY = """
name = "tiny"
seeds = [0]

[base]
env = "InvertedPendulum-v5"
max_timesteps = 300
start_timesteps = 100
eval_freq = 100
eval_episodes = 1
batch_size = 16
checkpoint_every = 100
habituation_threshold = 1.0

[[settings]]
name = "first"
memory = "fifo"

[[settings]]
name = "second"
activation_threshold = 0.9
max_timesteps = 2000
eval_freq = 500
checkpoint_every = 250
"""


@pytest.fixture(scope="module")
def ray_session() -> Iterator[None]:
    """One local Ray for the module (start-up is slow), with a short temp dir of its own."""
    ray = pytest.importorskip("ray")
    temp = sw.ray_temp_dir(Path(f"test-sweep-{os.getpid()}"))
    old = os.environ.get(RAY_NICE)
    os.environ[RAY_NICE] = "0"
    ray.init(address="local", num_cpus=2, _temp_dir=str(temp), include_dashboard=False,
             log_to_driver=False)  # fmt: skip
    yield
    ray.shutdown()
    if old is None:
        os.environ.pop(RAY_NICE)
    else:
        os.environ[RAY_NICE] = old
    shutil.rmtree(temp, ignore_errors=True)


# Ray runs its workers at niceness 15; on a machine busy with anything else the trials would then
# crawl (9 minutes instead of seconds for this module's tiny sweep)
RAY_NICE = "RAY_worker_niceness"


def _wait_for(cond: Any, timeout: float, proc: subprocess.Popen[bytes]) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        if proc.poll() is not None:
            out = proc.stdout.read().decode() if proc.stdout else ""
            pytest.fail(f"the sweep ended early ({proc.returncode}):\n{out[-3000:]}")
        time.sleep(0.2)
    pytest.fail("timed out")


def _empty_home_and_tmp(tmp_path: Path) -> dict[str, str]:
    """An environment whose HOME and TMPDIR are new empty folders: a machine where nothing ran.
    TMPDIR is made in the temporary folder with a short name, so Ray's temp dir fits in it."""
    home = tmp_path / "home"
    home.mkdir()
    tmp = tempfile.mkdtemp(prefix="", dir=tempfile.gettempdir())
    env = {k: v for k, v in os.environ.items() if not k.startswith(("XDG_", "RAY_TMPDIR", "MPLCONFIGDIR"))}
    return env | {"HOME": str(home), "TMPDIR": tmp, RAY_NICE: "0"}


def test_a_ray_sweep_needs_nothing_an_earlier_run_left(tmp_path: Path) -> None:
    """``mapreplay sweep`` on a Ray of its own, from an empty HOME and TMPDIR: it runs, keeps its
    Ray inside TMPDIR, and leaves no Ray folder behind."""
    pytest.importorskip("ray")
    cfg = tmp_path / "one.toml"
    cfg.write_text(TINY.split("[[settings]]")[0] + '[[settings]]\nname = "first"\nmemory = "fifo"\n')
    env = _empty_home_and_tmp(tmp_path)
    storage = tmp_path / "sweeps"
    cmd = [sys.executable, "-m", "mapreplay.cli", "sweep", str(cfg), "--storage", str(storage),
           "--num-cpus", "1", "--quiet"]  # fmt: skip
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
        assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
        assert "1 trials; 0 were finished, 1 ran now, 0 failed" in out.stdout + out.stderr
        assert is_complete(storage / "tiny" / "first" / "InvertedPendulum-v5__fifo__0")
        left = [p.name for p in Path(env["TMPDIR"]).iterdir()]
        assert not any("ray" in n or n.startswith("mr-") for n in left), left  # its Ray dir is gone
    finally:
        shutil.rmtree(env["TMPDIR"], ignore_errors=True)


def test_ray_sweep_stopped_and_resumed(tmp_path: Path, ray_session: None) -> None:
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    storage = tmp_path / "sweeps"
    first = storage / "tiny" / "first" / "InvertedPendulum-v5__fifo__0"
    second = storage / "tiny" / "second" / "InvertedPendulum-v5__gwr__0"
    # the sweep on a Ray of its own, one trial at a time; killed (the driver and its Ray) once
    # the first trial is done and the second has saved a checkpoint
    cmd = [sys.executable, "-m", "mapreplay.cli", "sweep", str(cfg), "--storage", str(storage),
           "--num-cpus", "1", "--quiet"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True, env=os.environ | {RAY_NICE: "0"})  # fmt: skip

    def checkpointed() -> bool:
        try:
            return bool(read_json(second / "state.json").get("checkpoint"))
        except (OSError, ValueError):
            return False

    try:
        _wait_for(lambda: is_complete(first), 120, proc)
        _wait_for(checkpointed, 60, proc)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # its own session: the driver and Ray's processes
        proc.wait()
        # a killed sweep leaves its Ray temp dir behind (for a post-mortem); this one is not needed
        shutil.rmtree(sw.ray_temp_dir((storage / "tiny").resolve(), proc.pid), ignore_errors=True)
    assert is_complete(first)
    assert not is_complete(second), "stopped too late to test a resume"
    started = (second / "config.json").read_text()
    stamp = (first / "metrics.csv").stat().st_mtime_ns, (first / "agent.pt").stat().st_mtime_ns
    # the same command again (here on the module's Ray): only the unfinished trial runs
    s = sw.load_sweep(cfg, storage)
    backend = sw.RayBackend(None, None, sw.ray_temp_dir(s.results), max_failures=0, verbose=0)
    report = sw.run_sweep(s, backend, log=lambda _: None)
    assert report.ok, report
    assert report.done_before == ["first/InvertedPendulum-v5__fifo__0"]
    assert report.ran == ["second/InvertedPendulum-v5__gwr__0"]
    assert is_complete(second)
    assert ((first / "metrics.csv").stat().st_mtime_ns, (first / "agent.pt").stat().st_mtime_ns) == stamp
    rows = load_run(second).rows
    assert [r["timestep"] for r in rows] == [0, 500, 1000, 1500, 2000]
    assert (second / "config.json").read_text() == started  # continued, not started again
    assert read_json(second / "sweep.json")["setting"] == "second"
    assert cli_main(["sweep", str(cfg), "--storage", str(storage), "--dry-run"]) == 0


def test_without_ray_the_error_says_what_to_install(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    cfg = tmp_path / "t.toml"
    cfg.write_text(TINY)
    assert cli_main(["sweep", str(cfg), "--storage", str(tmp_path)]) == 2
    assert "pip install 'mapreplay[sweep]'" in capsys.readouterr().err


LONG = """
name = "long"
seeds = [0, 1]

[base]
env = "InvertedPendulum-v5"
max_timesteps = 50_000
start_timesteps = 100
eval_freq = 10_000
eval_episodes = 1
batch_size = 16
checkpoint_every = 200
habituation_threshold = 1.0

[[settings]]
name = "a"
activation_threshold = 0.9
"""


def _alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["sigterm", "sigkill"])
def test_a_stopped_local_sweep_leaves_no_worker_training(tmp_path: Path, sig: signal.Signals) -> None:
    """The signal goes to the sweep process alone (not, as a terminal's Ctrl-C, to its group): its
    worker processes must checkpoint and stop all the same, never train on unwatched (two
    processes on one run folder would interleave its rows)."""
    cfg = tmp_path / "long.toml"
    cfg.write_text(LONG)
    storage = tmp_path / "sweeps"
    runs = [storage / "long" / "a" / f"InvertedPendulum-v5__gwr__{s}" for s in (0, 1)]
    cmd = [sys.executable, "-m", "mapreplay.cli", "sweep", str(cfg), "--storage", str(storage),
           "--local", "--num-cpus", "2"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)  # fmt: skip

    def checkpointed() -> bool:
        try:
            return all(read_json(r / "state.json").get("checkpoint") for r in runs)
        except (OSError, ValueError):
            return False

    try:
        _wait_for(checkpointed, 120, proc)
        proc.send_signal(sig)
        rc = proc.wait(timeout=60)
        end = time.monotonic() + 60
        while _alive(proc.pid) and time.monotonic() < end:  # the workers, on their own
            time.sleep(0.2)
        assert not _alive(proc.pid), "a worker went on training after the sweep was stopped"
    finally:
        if _alive(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert rc == (130 if sig == signal.SIGTERM else -signal.SIGKILL)
    for r in runs:
        state = read_json(r / "state.json")
        assert state["status"] == "interrupted" and 0 < state["timestep"] < 50_000, state
    # the same command picks them up (shown by a dry run; the Ray test runs a resume through)
    dry = subprocess.run([*cmd, "--dry-run"], capture_output=True, text=True, timeout=120)
    assert dry.returncode == 0, dry.stderr
    assert dry.stdout.count("continues from checkpoint-") == 2, dry.stdout
