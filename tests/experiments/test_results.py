"""results: which config entries make a setting, and what older run folders meant."""

import math

import pytest

from mapreplay.experiments.results import GWR_ONLY, run_config, setting_of, signature
from mapreplay.training.config import GWR_KEYS, TrainConfig


def _fifo(**kw):
    return {**TrainConfig(memory="fifo").to_dict(), **kw}


def test_fifo_baselines_differing_only_in_gwr_settings_are_one_setting():
    base = _fifo()
    assert set(GWR_KEYS) <= GWR_ONLY  # every GWR-R keyword, strict_habituation included
    for key, other in (
        ("strict_habituation", True),
        ("context_dtype", "float16"),
        ("sampling", "edge-count"),
        ("variant", "authors-code"),
    ):
        assert signature(_fifo(**{key: other})) == signature(base), key


def test_gwr_runs_differing_in_a_gwr_setting_are_two_settings():
    gwr = TrainConfig(memory="gwr").to_dict()
    assert signature({**gwr, "strict_habituation": True}) != signature(gwr)
    assert signature({**gwr, "context_dtype": "float16"}) != signature({**gwr, "context_dtype": "float32"})
    authors = TrainConfig(memory="gwr", variant="authors-code").to_dict()
    assert signature(authors) != signature({**authors, "variant": "paper"})


def test_a_run_recorded_before_variant_existed_was_the_papers():
    old = TrainConfig(memory="gwr").to_dict()
    del old["variant"]
    assert run_config({"config": old})["variant"] == "paper"
    assert signature(run_config(old)) == signature(TrainConfig(memory="gwr").to_dict())


def test_a_run_recorded_before_context_dtype_existed_held_float32_contexts():
    old = TrainConfig(memory="gwr").to_dict()
    del old["context_dtype"]
    assert run_config({"config": old})["context_dtype"] == "float32"
    assert signature(run_config(old)) == signature({**old, "context_dtype": "float32"})


def test_reservoir_runs_are_their_own_setting_and_ignore_gwr_settings():
    from mapreplay.experiments.results import setting_of

    res = {**TrainConfig(memory="reservoir", capacity=5000).to_dict()}
    assert setting_of(res).group == "reservoir" and setting_of(res).label == "reservoir 5000"
    assert signature({**res, "activation_threshold": 0.5}) == signature(res)


def test_authors_code_runs_are_a_group_of_their_own():
    from mapreplay.experiments.results import setting_of

    cfg = TrainConfig(memory="gwr", activation_threshold=0.96, habituation_threshold=1.0)
    paper = setting_of(cfg.to_dict())
    authors = setting_of({**cfg.to_dict(), "variant": "authors-code", "sampling": "edge-count"})
    assert (paper.group, paper.label) == ("a_T", "a_T = 0.96")
    assert (authors.group, authors.label) == ("authors", "a_T = 0.96, h_T = 1, authors' code")


@pytest.mark.parametrize(("config", "group", "label", "value"), [
    ({"memory": "fifo", "capacity_bytes": 3_520_000}, "fifo", "FIFO 3.52 MB", 3_520_000),
    ({"memory": "fifo", "capacity_bytes": "3.52MB", "storage_dtype": "float16"}, "fifo",
     "FIFO 3.52 MB float16", 3_520_000),
    ({"memory": "fifo", "storage_dtype": "float16"}, "fifo", "baseline float16", math.nan),  # never fills
    ({"memory": "fifo"}, "baseline", "baseline", math.nan),
    ({"memory": "reservoir", "capacity": 20_000}, "reservoir", "reservoir 20000", 20_000),
    ({"memory": "reservoir", "capacity_bytes": 1_864_212, "storage_dtype": "float16"}, "reservoir",
     "reservoir 1.86 MB float16", 1_864_212),
    ({"memory": "coverage", "capacity_bytes": 3_520_000}, "coverage", "coverage 3.52 MB", 3_520_000),
    ({"memory": "coverage", "capacity_bytes": 3_520_000, "storage_dtype": "float16",
      "coverage_sampling": "node"}, "coverage", "coverage 3.52 MB float16, node sampling", 3_520_000),
])  # fmt: skip
def test_the_row_memories_settings(config, group, label, value):
    s = setting_of({"max_timesteps": 130_000, **config})
    assert (s.group, s.label) == (group, label)
    assert s.value == value or (math.isnan(s.value) and math.isnan(value))
