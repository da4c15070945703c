"""Replay memories: the map (GWR-R) and the FIFO baseline, behind one small protocol."""

from mapreplay.memory.base import Batch, MemoryFileError, ReplayMemory
from mapreplay.memory.fifo import FIFOReplay
from mapreplay.memory.gwr import GWRReplay

__all__ = ["Batch", "FIFOReplay", "GWRReplay", "MemoryFileError", "ReplayMemory"]
