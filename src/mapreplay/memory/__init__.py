"""Replay memories: the map (GWR-R), the FIFO baseline, reservoir replay and the coverage memory
(real transitions chosen by a map), behind one small protocol."""

from mapreplay.memory.base import Batch, MemoryFileError, ReplayMemory
from mapreplay.memory.budget import parse_bytes
from mapreplay.memory.coverage import CoverageReplay
from mapreplay.memory.fifo import FIFOReplay
from mapreplay.memory.gwr import GWRReplay
from mapreplay.memory.map.params import GWRParams
from mapreplay.memory.reservoir import ReservoirReplay

__all__ = [
    "Batch",
    "CoverageReplay",
    "FIFOReplay",
    "GWRParams",
    "GWRReplay",
    "MemoryFileError",
    "ReplayMemory",
    "ReservoirReplay",
    "parse_bytes",
]
