"""The exact best-matching-unit search of the map: the Gamma-GWR distance (:mod:`.distance`), the
cells with stored radii (:mod:`.cells`, kernels; :mod:`.index`, the cells of a map), which search
small and reserved maps, and the node tree that searches the others (:mod:`.tree`, kernels;
:mod:`.nodetree`, its state). :mod:`.cells` and :mod:`.tree` say why each is exact."""

from mapreplay.memory.map.search.cells import MIN_SPLIT, SCAN_SHARE
from mapreplay.memory.map.search.index import TREE_FROM, CellIndex

__all__ = ["MIN_SPLIT", "SCAN_SHARE", "TREE_FROM", "CellIndex"]
