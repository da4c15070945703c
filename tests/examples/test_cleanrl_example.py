"""examples/cleanrl_td3_continuous_action.py, CleanRL's TD3 script shape, runs a few hundred steps
with each memory: SB3's own ReplayBuffer and the project's three buffers, built by the same line."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

import mapreplay  # noqa: E402

SCRIPT = Path(__file__).resolve().parents[2] / "examples" / "cleanrl_td3_continuous_action.py"
ARGS = [
    "--env-id",
    "InvertedPendulum-v5",
    "--total-timesteps",
    "300",
    "--learning-starts",
    "100",
    "--buffer-size",
    "200",
    "--batch-size",
    "32",
    "--hidden",
    "32",
    "--no-cuda",
]


def run(*args: str) -> str:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(Path(mapreplay.__file__).parents[1])}
    out = subprocess.run(
        [sys.executable, str(SCRIPT), *args], capture_output=True, text=True, env=env, timeout=600
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


@pytest.mark.parametrize(
    "memory, buffer, size",
    [
        ("sb3", "ReplayBuffer", 200),  # full: 200 rows of the 300 steps
        ("gwr", "GWRReplayBuffer", 300),  # every step linked into the map (buffer_size is not used)
        ("reservoir", "ReservoirReplayBuffer", 200),
        ("coverage", "CoverageReplayBuffer", 200),
    ],
)
def test_a_short_run_with_each_memory(memory, buffer, size):
    out = run(*ARGS, "--memory", memory)
    # an update at each step after learning_starts (101 .. 299)
    assert out.strip().splitlines()[-1] == f"done: memory={memory} buffer={buffer} size={size} updates=199"


def test_an_unknown_memory_is_refused():
    env = {**os.environ, "PYTHONPATH": str(Path(mapreplay.__file__).parents[1])}
    out = subprocess.run(
        [sys.executable, str(SCRIPT), "--memory", "lifo"], capture_output=True, text=True, env=env
    )
    assert out.returncode != 0 and "lifo" in out.stderr
