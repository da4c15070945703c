"""Replay memories: the map (GWR-R), the FIFO baseline and reservoir replay, behind one small
protocol."""

from mapreplay.memory.base import Batch, MemoryFileError, ReplayMemory
from mapreplay.memory.fifo import FIFOReplay
from mapreplay.memory.gwr import GWRReplay
from mapreplay.memory.params import GWRParams
from mapreplay.memory.reservoir import ReservoirReplay

__all__ = [
    "Batch",
    "FIFOReplay",
    "GWRParams",
    "GWRReplay",
    "MemoryFileError",
    "ReplayMemory",
    "ReservoirReplay",
]
