"""``capacity = "match-bytes:<setting>"``: a FIFO or reservoir holding, per seed, as many bytes as
that setting's final memory (fixture runs and the fake runner; no training)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from mapreplay.experiments import sweep as sw
from mapreplay.experiments.results import load_run, read_json, setting_of
from run_fixtures import at_run

FAKE = "run_fixtures:fake_train"
IP = "InvertedPendulum-v5"  # a row of (4 + 1 + 4 + 1 + 1) float32: 44 bytes


def grid(*settings: dict[str, Any]) -> dict[str, Any]:
    return {
        "name": "t",
        "seeds": 2,
        "base": {"env": IP, "max_timesteps": 100, "habituation_threshold": 1.0},
        "settings": [
            {"name": "aT0.9", "activation_threshold": 0.9},
            {"name": "fifo_bytes", "capacity": "match-bytes:aT0.9"},
            {"name": "res_bytes", "memory": "reservoir", "capacity": "match-bytes:aT0.9"},
            *settings,
        ],
    }


def test_match_bytes_resolves_per_seed_from_the_final_bytes(tmp_path: Path) -> None:
    s = sw.build_sweep(grid(), tmp_path)
    assert s.trials[2].match == sw.Match("aT0.9", per_seed=True, bytes=True)
    assert [t.config["memory"] for t in s.trials[2:]] == ["fifo", "fifo", "reservoir", "reservoir"]
    ready, waiting = sw.resolve_matches(s)
    assert ready == [] and [why for _, why in waiting][:2] == [
        "waits for aT0.9/InvertedPendulum-v5__gwr__0",
        "waits for aT0.9/InvertedPendulum-v5__gwr__1",
    ]
    # finished maps of 40 and 61 nodes at 1000 bytes a node: 40,000 and 61,000 bytes
    for seed, size in ((0, 40), (1, 61)):
        at_run(s.results / "aT0.9" / f"{IP}__gwr__{seed}", 0.9, seed=seed, returns=[0, 1],
               sizes=[2, size], wall_s=[0, 1], bytes_per_item=1000)  # fmt: skip
    ready, waiting = sw.resolve_matches(s)
    assert waiting == []
    assert [(t.id, t.config["capacity"], t.matched_bytes) for t in ready] == [
        ("fifo_bytes/InvertedPendulum-v5__fifo__0", 909, 40_000),  # 909 * 44 = 39,996; 910 rows: 40,040
        ("fifo_bytes/InvertedPendulum-v5__fifo__1", 1386, 61_000),  # 1386 * 44 = 60,984
        ("res_bytes/InvertedPendulum-v5__reservoir__0", 909, 40_000),
        ("res_bytes/InvertedPendulum-v5__reservoir__1", 1386, 61_000),
    ]
    meta = sw.trial_meta(s, ready[1])
    assert meta["match"] == {"setting": "aT0.9", "label": "a_T = 0.9", "per_seed": True,
                             "capacity": 1386, "bytes": 61_000}  # fmt: skip
    assert setting_of(ready[1].config, meta).label == "FIFO ≡ bytes of a_T = 0.9"
    assert setting_of(ready[2].config, sw.trial_meta(s, ready[2])).label == "reservoir ≡ bytes of a_T = 0.9"
    # these 100-step runs never fill 909 rows: the log says so
    assert sw.capacity_note(ready[0]) == (
        " capacity 909 (from 40000 bytes); holds all 100 steps: an unbounded buffer's run"
    )


def test_match_bytes_through_a_sweep(tmp_path: Path) -> None:
    """The fake runner's maps end at 100 + 10 * seed nodes of 40 bytes: 4,000 and 4,400 bytes."""
    s = sw.build_sweep(grid(), tmp_path)
    log: list[str] = []
    report = sw.run_sweep(s, sw.LocalBackend(1), runner=FAKE, log=log.append)
    assert report.ok and len(report.ran) == 6
    run = s.results / "fifo_bytes" / f"{IP}__fifo__1"
    assert load_run(run).config["capacity"] == 100  # 100 * 44 = 4,400
    assert read_json(run / "sweep.json")["match"]["bytes"] == 4400
    assert load_run(s.results / "res_bytes" / f"{IP}__reservoir__0").config["capacity"] == 90  # 3,960
    assert "  phase 2: fifo_bytes/InvertedPendulum-v5__fifo__0 (new) capacity 90 (from 4000 bytes)" in log
    assert ("  phase 2: fifo_bytes/InvertedPendulum-v5__fifo__1 (new) capacity 100 (from 4400 bytes); "
            "holds all 100 steps: an unbounded buffer's run") in log  # fmt: skip


@pytest.mark.parametrize(
    "setting, message",
    [
        ({"name": "m", "capacity": "match-bytes:aT0.9:per-seed"},
         r"capacity = 'match-bytes:aT0.9:per-seed'; expected 'match-bytes:<setting>' \(always per seed\)"),
        ({"name": "m", "memory": "gwr", "capacity": "match-bytes:aT0.9"},
         r"capacity = 'match-bytes:aT0.9' is for memory = 'fifo' or 'reservoir'; got 'gwr'"),
        ({"name": "m", "memory": "reservoir", "capacity": "match:aT0.9"},
         r"capacity = 'match:aT0.9' is for memory = 'fifo'; got 'reservoir'"),
        ({"name": "m", "capacity": "match-bytes:nope"}, "matches 'nope', not a setting"),
    ],
)  # fmt: skip
def test_bad_match_bytes_settings_are_refused(tmp_path: Path, setting: dict[str, Any], message: str) -> None:
    with pytest.raises(sw.SweepError, match=message):
        sw.build_sweep(grid(setting), tmp_path)
