"""mapreplay: map-based experience replay (GWR-R) for off-policy reinforcement learning."""

from mapreplay import envs as _envs
from mapreplay.common import moved as _moved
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

_moved.install()  # the module paths of 0.1 (mapreplay.train, mapreplay.sweep, ...) still import

__version__ = "0.2.0"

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
