"""``GWRParams``: every GWR-R keyword with its Table 1 default and one line of help, in one place.

It is the single source of the keywords for :class:`~mapreplay.memory.gwr.GWRReplay`, the
training config (whose flags stay flat: ``--activation-threshold``), the SB3 buffer, sweep files
and the grouping of results. ``check_params`` judges a set of values; ``GWRParams.validated()``
returns the checked, normalised copy.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from mapreplay.memory.base import check_scalar
from mapreplay.memory.map.variant import resolve_variant

Sampling = Literal["uniform-node", "edge-count"]
SAMPLING_MODES = ("uniform-node", "edge-count")
ContextDtype = Literal["float16", "float32"]
CONTEXT_DTYPES = ("float16", "float32")
Variant = Literal["paper", "authors-code"]


@dataclass(frozen=True)
class GWRParams:
    """The GWR-R parameters (Table 1 of Hafez et al. 2023, and this project's options)."""

    activation_threshold: float = 0.95
    """a_T: insert a node when the BMU's activation is below this (GWR-R only)."""
    habituation_threshold: float = 0.8
    """h_T: ...and the BMU's habituation is at most this (GWR-R only)."""
    tau_b: float = 0.3
    """Habituation rate of the BMU."""
    tau_n: float = 0.1
    """Habituation rate of the BMU's neighbours."""
    kappa: float = 1.05
    """Habituation shape; h converges to 1 - 1/kappa."""
    phi: float = 0.7
    """Averaging weight of new action / reward / done values (Eqs. 1, 4, 5)."""
    context_depth: int = 4
    """K: temporal context vectors per node (0 = plain GWR)."""
    beta: float = 0.7
    """Context blending factor of the global context."""
    max_edge_age: int = 10
    """Neighbourhood edges older than this are removed."""
    eps_b: float = 0.1
    """Learning rate of the BMU."""
    eps_n: float = 0.001
    """Learning rate of the BMU's neighbours."""
    remove_isolated_nodes: bool = False
    """Remove nodes left without neighbourhood edges (Algorithm 2 l. 14; off as published)."""
    sampling: Sampling | None = None
    """GWR-R sampling: uniform-node (paper text) or edge-count (authors' code); unset: the variant's."""
    strict_habituation: bool = False
    """Insert only when h_b < h_T (the paper's text) instead of <= (Algorithm 2)."""
    context_dtype: ContextDtype = "float32"
    """Storage of the node contexts: float16 halves them (positions etc. stay float32)."""
    variant: Variant = "paper"
    """GWR-R as the paper states it, or as the authors' published code behaves (docs/algorithm.md)."""

    def validated(self) -> GWRParams:
        """A checked copy: plain Python values, ``sampling`` resolved from the variant;
        ``ValueError`` naming the first bad keyword."""
        return GWRParams(**check_params(**self.to_dict()))

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> GWRParams:
        """The parameters among ``data``'s entries (other entries are ignored)."""
        return cls(**{k: data[k] for k in GWR_KEYS if k in data})


# the keyword names, in GWRReplay's signature order
GWR_KEYS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(GWRParams))
# every keyword GWRReplay takes (the plug-ins' buffers take the same): GWR_KEYS and the seed
GWR_KEYWORDS: tuple[str, ...] = (*GWR_KEYS, "seed")
# each keyword's one-line help (the field's docstring above; tyro reads the same text)
GWR_HELP: dict[str, str] = {
    "activation_threshold": "a_T: insert a node when the BMU's activation is below this",
    "habituation_threshold": "h_T: ...and the BMU's habituation is at most this",
    "tau_b": "habituation rate of the BMU",
    "tau_n": "habituation rate of the BMU's neighbours",
    "kappa": "habituation shape; h converges to 1 - 1/kappa",
    "phi": "averaging weight of new action / reward / done values (Eqs. 1, 4, 5)",
    "context_depth": "K: temporal context vectors per node (0 = plain GWR)",
    "beta": "context blending factor of the global context",
    "max_edge_age": "neighbourhood edges older than this are removed",
    "eps_b": "learning rate of the BMU",
    "eps_n": "learning rate of the BMU's neighbours",
    "remove_isolated_nodes": "remove nodes left without neighbourhood edges (Algorithm 2 l. 14)",
    "sampling": "uniform-node (paper text) or edge-count (authors' code); unset: the variant's",
    "strict_habituation": "insert only when h_b < h_T (the paper's text) instead of <=",
    "context_dtype": "storage of the node contexts: float16 halves them",
    "variant": "GWR-R as the paper states it, or as the authors' published code behaves",
}
DEFAULTS: dict[str, Any] = GWRParams().to_dict()


def check_params(**p: Any) -> dict[str, Any]:
    """Validate the Table 1 parameters; return them as plain Python values."""
    out: dict[str, Any] = {}
    for name in ("activation_threshold", "habituation_threshold"):
        v = check_scalar(name, p[name])
        if not 0.0 < v <= 1.0:
            raise ValueError(f"{name} must be in (0, 1]; got {v}")
        out[name] = v
    for name in ("tau_b", "tau_n", "phi"):
        v = check_scalar(name, p[name])
        if not 0.0 < v <= 1.0:
            raise ValueError(f"{name} must be in (0, 1]; got {v}")
        out[name] = v
    for name in ("beta", "eps_b", "eps_n"):
        v = check_scalar(name, p[name])
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"{name} must be in [0, 1]; got {v}")
        out[name] = v
    # habituation h <- h + tau kappa (1 - h) - tau maps [0, 1] into [0, 1] (so the steps eps h of
    # every update are in [0, 1], and positions stay between their inputs) exactly when
    # kappa >= 1 and tau (kappa - 1) <= 1: it is affine, with h = 1 -> 1 - tau and h = 0 -> tau (kappa - 1)
    kappa = check_scalar("kappa", p["kappa"])
    if kappa < 1.0:
        raise ValueError(f"kappa must be at least 1 (h tends to 1 - 1/kappa, < 0 if kappa < 1); got {kappa}")
    for name in ("tau_b", "tau_n"):
        if out[name] * (kappa - 1.0) > 1.0:
            raise ValueError(
                f"{name} * (kappa - 1) must be at most 1, or habituation leaves [0, 1]; got "
                f"{name} = {out[name]}, kappa = {kappa}"
            )
    out["kappa"] = kappa
    for name, low, high in (("context_depth", 0, 64), ("max_edge_age", 1, 2**31 - 2)):
        v = p[name]
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < low:
            raise ValueError(f"{name} must be an integer >= {low}; got {v!r}")
        if v > high:
            raise ValueError(f"{name} must be at most {high:,}; got {v!r}")
        out[name] = int(v)
    for name in ("remove_isolated_nodes", "strict_habituation"):
        if not isinstance(p[name], (bool, np.bool_)):
            raise ValueError(f"{name} must be True or False; got {p[name]!r}")
        out[name] = bool(p[name])
    if p["sampling"] is not None and p["sampling"] not in SAMPLING_MODES:
        raise ValueError(
            f"sampling must be one of {SAMPLING_MODES} (or None: the variant's); got {p['sampling']!r}"
        )
    out["sampling"] = p["sampling"]  # (resolved below, keeping its place in params)
    if p["context_dtype"] not in CONTEXT_DTYPES:
        raise ValueError(f"context_dtype must be one of {CONTEXT_DTYPES}; got {p['context_dtype']!r}")
    out["context_dtype"] = p["context_dtype"]
    out["variant"], out["sampling"] = resolve_variant(p)  # sampling None: uniform-node or edge-count
    return out


# float16 holds +-65504; a context is a convex combination of inputs (and of the first two
# nodes, in [0, 1)), so inputs within this bound keep every context finite
FLOAT16_STATE_LIMIT = 65000.0
F16_WHY = ", which float16 contexts cannot hold; scale the observations or use context_dtype='float32'"
# The map's updates take differences of two stored float32 values (x - w_b, C_k - c_b,k), which
# overflow float32 (+-3.4e38) beyond +-1.7e38. Within +-1e38 every update is a convex
# combination of stored values and inputs (steps eps * h are in [0, 1]: see check_params), so
# no stored value leaves +-1e38 by more than rounding, and distances are float64 sums: every
# value add accepts is handled exactly as a small one is. Files may hold up to STORED_LIMIT.
MAP_VALUE_LIMIT = 1e38
MAP_WHY = (", the largest value a map takes: its updates subtract two stored float32 values, which "
           "overflows float32 beyond +-1.7e38")  # fmt: skip
