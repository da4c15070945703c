"""mapreplay: map-based experience replay (GWR-R) for off-policy reinforcement learning."""

from mapreplay.memory import Batch, FIFOReplay, GWRReplay, MemoryFileError, ReplayMemory, ReservoirReplay

__version__ = "0.1.0"

__all__ = [
    "Batch",
    "FIFOReplay",
    "GWRReplay",
    "MemoryFileError",
    "ReplayMemory",
    "ReservoirReplay",
    "__version__",
]
