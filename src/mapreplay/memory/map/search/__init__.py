"""The exact best-matching-unit search of the map: the Gamma-GWR distance (:mod:`.distance`), the
cells with stored radii that prune it (:mod:`.cells`, kernels; :mod:`.index`, the cells of a map),
and the projection pass taken where the cells prune little (:mod:`.scan`, kernels;
:mod:`.projection`, its state). :mod:`.cells` says why every pass is exact."""

from mapreplay.memory.map.search.cells import MIN_SPLIT, OPEN_SHARE, PROJECT_SHARE
from mapreplay.memory.map.search.index import CellIndex

__all__ = ["MIN_SPLIT", "OPEN_SHARE", "PROJECT_SHARE", "CellIndex"]
