"""``mapreplay sweep --address`` on a real multi-node Ray cluster (a head and a worker node, one
CPU each, on this machine), with the worker node killed while its trial trains: Tune retries the
trial (``--max-failures``), ``train`` resumes it from its run folder's checkpoint, and every
metrics file equals an uninterrupted run's but for the wall-clock columns."""

from __future__ import annotations

import csv
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mapreplay import GWRReplay
from mapreplay.experiments import sweep as sw
from mapreplay.experiments.results import is_complete, read_json
from mapreplay.training.loop import CSV_COLUMNS, WALL_CLOCK_COLUMNS
from mapreplay.training.runlock import LOCK_FILE

# two trials, one per node; long enough (several seconds each) to be killed after a checkpoint
CLUSTER_SWEEP = """
name = "cluster"
seeds = [0, 1]

[base]
env = "InvertedPendulum-v5"
max_timesteps = 800
start_timesteps = 100
eval_freq = 200
eval_episodes = 1
batch_size = 16
checkpoint_every = 200
activation_threshold = 0.9
habituation_threshold = 1.0

[[settings]]
name = "g"
"""
RAY_NICE = "RAY_worker_niceness"  # 0: normal priority, as in test_sweep.py
RESULT_COLUMNS = [c for c in CSV_COLUMNS if c not in WALL_CLOCK_COLUMNS]


def _parent(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("PPid:"))
    except (OSError, StopIteration):
        return None


def _alive(pid: int) -> bool:
    """Running (a zombie waiting for its reaper is not)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            return not any(line.startswith("State:") and "Z" in line.split()[1] for line in f)
    except OSError:
        return False


def _trainer(run: Path) -> int | None:
    """The pid that holds (or last held) the run folder's lock: ``pid N on host``."""
    try:
        return int((run / LOCK_FILE).read_text().split()[1])
    except (OSError, IndexError, ValueError):
        return None


def _checkpointed(run: Path) -> bool:
    try:
        return bool(read_json(run / "state.json").get("checkpoint"))
    except (OSError, ValueError):
        return False


def _same(a: Any, b: Any) -> bool:
    """Equal nested state dicts (tensors bit for bit)."""
    import torch

    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and torch.equal(a, b)
    return bool(a == b)


def _metrics(run: Path) -> list[list[str]]:
    with open(run / "metrics.csv", newline="") as f:
        return [[row[c] for c in RESULT_COLUMNS] for row in csv.DictReader(f)]


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds each trial's node through /proc")
def test_a_sweep_on_a_cluster_survives_losing_a_node(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    cfg = tmp_path / "cluster.toml"
    cfg.write_text(CLUSTER_SWEEP)
    storage = tmp_path / "sweeps"
    runs = [storage / "cluster" / "g" / f"InvertedPendulum-v5__gwr__{s}" for s in (0, 1)]
    monkeypatch.setenv(RAY_NICE, "0")  # the nodes' raylets start their workers with it
    temp = sw.ray_temp_dir(Path(f"test-cluster-{os.getpid()}"))
    # Cluster() writes the head's address to {RAY_TMPDIR or TMPDIR}/ray/ray_current_cluster even
    # when the nodes have a temp_dir of their own, and does not make that folder: point it into
    # this test's own temp dir and make it, so that nothing an earlier Ray left is needed
    (temp / "ray").mkdir(parents=True, exist_ok=True)
    monkeypatch.setenv("RAY_TMPDIR", str(temp))
    nodes = {"num_cpus": 1, "temp_dir": str(temp)}
    cluster = Cluster(initialize_head=True, head_node_args=nodes, enable_token_auth=False)
    log = tmp_path / "sweep.log"  # a file, not a pipe: nothing can block the sweep's output
    proc = None
    try:
        worker = cluster.add_node(**nodes)
        cluster.wait_for_nodes()
        raylet = worker.all_processes["raylet"][0].process.pid  # the worker node's trials are its children
        cmd = [sys.executable, "-m", "mapreplay.cli", "sweep", str(cfg), "--storage", str(storage),
               "--address", cluster.address, "--quiet"]  # fmt: skip
        with open(log, "wb") as f:
            # the sweep as on a machine where nothing ran before: HOME and TMPDIR new and empty
            home, tmp = tmp_path / "home", tmp_path / "tmp"
            home.mkdir(), tmp.mkdir()
            env = os.environ | {RAY_NICE: "0", "HOME": str(home), "TMPDIR": str(tmp)}
            env.pop("RAY_TMPDIR")
            proc = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, start_new_session=True, env=env)

        def on_worker() -> list[Path]:  # the trial training on the worker node, once it has a checkpoint
            return [r for r in runs if _checkpointed(r) and _parent(_trainer(r) or 0) == raylet]

        end = time.monotonic() + 180
        while not on_worker():
            if proc.poll() is not None or time.monotonic() > end:
                tail = log.read_text(errors="replace")[-3000:]
                pytest.fail(f"no trial checkpointed on the worker node (sweep rc {proc.poll()}):\n{tail}")
            time.sleep(0.1)
        (killed,) = on_worker()
        pid, started = _trainer(killed), (killed / "config.json").read_text()
        assert pid is not None
        assert not is_complete(killed)
        cluster.remove_node(worker, allow_graceful=False)  # SIGKILL: the node dies, no checkpoint
        gone = time.monotonic() + 30
        while _alive(pid) and time.monotonic() < gone:
            time.sleep(0.1)
        assert not _alive(pid), "the killed node's trial went on training"
        proc.wait(timeout=300)
    finally:
        if proc is not None and proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        cluster.shutdown()
        shutil.rmtree(temp, ignore_errors=True)
    text = log.read_text(errors="replace")
    assert proc.returncode == 0, text[-3000:]
    assert "2 trials; 0 were finished, 2 ran now, 0 failed" in text
    assert all(is_complete(r) for r in runs)
    # the trial was retried in another process (on the head), which continued the run folder
    # from its checkpoint rather than starting it again
    assert _trainer(killed) != pid and (killed / "config.json").read_text() == started

    # the same trials uninterrupted, without Ray: the same metrics but for the wall clock, and
    # the same agent and map
    import torch

    ref = sw.run_sweep(sw.load_sweep(cfg, tmp_path / "ref"), sw.LocalBackend(1), log=lambda _: None)
    assert ref.ok
    for r in runs:
        whole = tmp_path / "ref" / r.relative_to(storage)
        assert _metrics(r) == _metrics(whole), r.name
        assert [int(row[0]) for row in _metrics(r)] == list(range(0, 801, 200))
        agents = [torch.load(d / "agent.pt", weights_only=True) for d in (r, whole)]
        assert _same(*agents), r.name
        m1, m2 = (GWRReplay.load(d / "memory.npz") for d in (r, whole))
        assert np.array_equal(m1.positions, m2.positions) and m1.num_edges == m2.num_edges
        assert all(np.array_equal(x, y) for x, y in zip(m1.sample(256), m2.sample(256)))
