"""CoverageReplay: real transitions, the row to overwrite chosen by a map (:mod:`.replay`); the choice
alone, which TorchRL's writer drives too (:mod:`.choice`); the map and its fixed sizes
(:mod:`.sizes`); which rows each node holds (:mod:`.node_rows`)."""

from mapreplay.memory.coverage.choice import CoverageChoice
from mapreplay.memory.coverage.replay import CoverageReplay

__all__ = ["CoverageChoice", "CoverageReplay"]
