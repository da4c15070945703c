"""examples/torchrl_td3.py, TorchRL's sota TD3 cut to one file, runs a few hundred frames with
each memory: TorchRL's own buffer, its buffer with this project's writers, and the map."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torchrl")

import mapreplay  # noqa: E402

SCRIPT = Path(__file__).resolve().parents[2] / "examples" / "torchrl_td3.py"
ARGS = [
    "--env-name",
    "InvertedPendulum-v5",
    "--total-frames",
    "300",
    "--init-random-frames",
    "100",
    "--frames-per-batch",
    "50",
    "--size",
    "200",
    "--batch-size",
    "32",
    "--hidden-sizes",
    "32",
    "32",
    "--eval-iter",
    "300",
    "--max-episode-steps",
    "100",
]


@pytest.mark.parametrize(
    "memory, buffer, size",
    [
        ("tensordict", "TensorDictReplayBuffer", 200),  # a full storage of 200 rows
        ("reservoir", "TensorDictReplayBuffer", 200),
        ("coverage", "TensorDictReplayBuffer", 200),
        ("gwr", "GWRReplayBuffer", 300),  # every frame linked into the map
    ],
)
def test_a_short_run_with_each_memory(memory, buffer, size):
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "RL_WARNINGS": "0",
        "PYTHONPATH": str(Path(mapreplay.__file__).parents[1]),
    }
    out = subprocess.run(
        [sys.executable, str(SCRIPT), *ARGS, "--memory", memory],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    lines = out.stdout.strip().splitlines()
    # 250 updates: one a frame from the 100th (5 batches of 50); one evaluation, at 300 frames
    done, _, held = lines[-1].rpartition(" bytes=")
    assert done == f"done: memory={memory} buffer={buffer} len={size} frames=300 updates=250"
    if memory == "gwr":
        assert int(held) > 0  # the map's nbytes
    else:  # TorchRL's storage: 200 rows, each at least a transition's float32 fields (4 + 1 + 4 + 1)
        assert int(held) % 200 == 0 and int(held) // 200 >= 4 * (4 + 1 + 4 + 1)
    assert sum("eval/reward=" in line for line in lines) == 1


def _example_module():
    import importlib.util

    spec = importlib.util.spec_from_file_location("torchrl_td3_example", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # the dataclass looks its module up
    spec.loader.exec_module(module)
    return module


def test_the_map_gets_both_thresholds_and_h_t_defaults_to_1():
    """--habituation-threshold reaches the map; its default is 1, as in the paper's a_T sweeps
    (at GWRReplay's 0.8, TD3 on HalfCheetah did not learn: docs/torchrl.md)."""
    from torchrl_batches import batch

    example = _example_module()
    assert example.Config().habituation_threshold == 1.0
    cfg = example.Config(memory="gwr", activation_threshold=0.5, habituation_threshold=0.7, seed=3)
    rb = example.make_replay_buffer(cfg)
    td = batch([[0, 0], [1, 1]], [[1, 1], [2, 2]], [0, 0], [0, 0], [False, False])
    rb.extend(td)
    assert (rb.memory.a_T, rb.memory.h_T) == (0.5, 0.7)
