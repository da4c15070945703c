"""mapreplay: map-based experience replay (GWR-R) for off-policy reinforcement learning."""

from mapreplay import envs as _envs
from mapreplay.memory import (
    Batch,
    CoverageReplay,
    FIFOReplay,
    GWRParams,
    GWRReplay,
    MemoryFileError,
    ReplayMemory,
    ReservoirReplay,
)

try:  # the task-switching environments (mapreplay.envs), for gymnasium.make("mapreplay/...")
    _envs.register()
except ImportError:  # no gymnasium: the memories need only numpy
    pass

__version__ = "0.1.0"

__all__ = [
    "Batch",
    "CoverageReplay",
    "FIFOReplay",
    "GWRParams",
    "GWRReplay",
    "MemoryFileError",
    "ReplayMemory",
    "ReservoirReplay",
    "__version__",
]
