"""Import paths that moved when the tree took its layers (0.2): each old module path still
imports, for one version, as the module that now holds it, with a ``DeprecationWarning`` that
names the new path. ``import mapreplay.train`` is ``mapreplay.training.loop``."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import sys
import warnings
from types import ModuleType
from typing import Any

MOVED = {
    "mapreplay.threads": "mapreplay.common.threads",
    "mapreplay.config": "mapreplay.training.config",
    "mapreplay.train": "mapreplay.training.loop",
    "mapreplay.checkpoint": "mapreplay.training.checkpoint",
    "mapreplay.evaluation": "mapreplay.training.evaluation",
    "mapreplay.rundir": "mapreplay.training.rundir",
    "mapreplay.runlock": "mapreplay.training.runlock",
    "mapreplay.tensorboard_log": "mapreplay.training.tensorboard_log",
    "mapreplay.diversity": "mapreplay.training.diversity",
    "mapreplay.sweep": "mapreplay.experiments.sweep",
    "mapreplay.sweep_grid": "mapreplay.experiments.grid",
    "mapreplay.sweep_local": "mapreplay.experiments.local_backend",
    "mapreplay.sweep_ray": "mapreplay.experiments.ray_backend",
    "mapreplay.results": "mapreplay.experiments.results",
    "mapreplay.plots_report": "mapreplay.plots.report",
    "mapreplay.plots_forgetting": "mapreplay.plots.forgetting",
    "mapreplay.plots_diversity": "mapreplay.plots.diversity",
    "mapreplay.plot_curves": "mapreplay.plots.curves",
    "mapreplay.show": "mapreplay.plots.show",
    **{f"mapreplay.memory.{m}": f"mapreplay.memory.map.{m}" for m in (
        "search", "adapt", "neighbours", "edges", "nodes", "chains", "samplers", "params", "variant",
        "gwr_file")},
    "mapreplay.memory.projection": "mapreplay.memory.map.search.nodetree",  # (the projections: the node tree)
    "mapreplay.memory.distance": "mapreplay.memory.map.search.distance",
}  # fmt: skip


class _Alias(importlib.abc.Loader):
    def __init__(self, new: str):
        self.new = new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        warnings.warn(f"{spec.name} moved to {self.new}; import it from there (the old path goes in the "
                      "next version)", DeprecationWarning, stacklevel=2)  # fmt: skip
        return importlib.import_module(self.new)

    def exec_module(self, module: ModuleType) -> None:
        """The module is the new one, already run."""


class MovedFinder(importlib.abc.MetaPathFinder):
    """Finds the old paths of :data:`MOVED`."""

    def find_spec(
        self, fullname: str, path: Any = None, target: Any = None
    ) -> importlib.machinery.ModuleSpec | None:
        new = MOVED.get(fullname)
        if new is None:
            return None
        return importlib.machinery.ModuleSpec(fullname, _Alias(new))


def install() -> None:
    """Put the finder on ``sys.meta_path`` (once)."""
    if not any(isinstance(f, MovedFinder) for f in sys.meta_path):
        sys.meta_path.append(MovedFinder())
