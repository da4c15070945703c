"""``variant``: the paper's GWR-R, or the behaviour of the authors' published code where the two differ.

``"paper"`` (the default) is the algorithm as the paper states it (Sections 3-4, Algorithm 2).
``"authors-code"`` reproduces what the authors' code (TilmanImmisch/GWRR) does instead:

- its neighbourhood-edge bookkeeping (a sparse matrix in which ``-1``, meant as "no edge", is
  a stored entry and ``0``, meant as "a fresh edge", is none): inserting ``r`` leaves ``r``
  without neighbourhood edges and *creates* the edge ``b - s`` that GWR drops; a BMU update
  *removes* ``b - s``, moves the remaining neighbours of ``b``, and removes each of those edges
  as it goes. Edges never age and no node is ever removed;
- edge-count sampling;
- its ``train.py``'s "reset row" at every episode end: the new episode's first state is learned
  from the row (final state, action 0, next = reset state, reward 0, done 0), so it gets the
  done estimate update (Eq. 1) with done 0, and after an episode that ended without
  termination it is linked from the final state with action 0 and reward 0.

``docs/algorithm.md`` ("variant='authors-code'") says where in their code each of these is.
"""

from __future__ import annotations

from typing import Any, Literal

Variant = Literal["paper", "authors-code"]
VARIANTS = ("paper", "authors-code")
# the sampling each variant uses when ``sampling`` is not given
SAMPLING = {"paper": "uniform-node", "authors-code": "edge-count"}


def resolve_variant(p: dict[str, Any]) -> tuple[str, str]:
    """``(variant, sampling)`` from the keywords ``variant``, ``sampling`` (``None``: the
    variant's own), ``remove_isolated_nodes`` and ``strict_habituation`` (already checked to be
    booleans); ``ValueError`` for a keyword that contradicts the authors' code."""
    variant = p["variant"]
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {VARIANTS}; got {variant!r}")
    sampling = SAMPLING[variant] if p["sampling"] is None else p["sampling"]
    if variant == "authors-code":
        if sampling != "edge-count":
            raise ValueError(
                f"sampling={sampling!r} contradicts variant='authors-code' (the authors' code samples "
                "by edge count); leave sampling unset or use 'edge-count'"
            )
        if p["remove_isolated_nodes"]:
            raise ValueError(
                "remove_isolated_nodes=True contradicts variant='authors-code' (the authors' code never "
                "removes a node); use variant='paper'"
            )
        if p["strict_habituation"]:
            raise ValueError(
                "strict_habituation=True contradicts variant='authors-code' (the authors' code tests "
                "h_b <= h_T); use variant='paper'"
            )
    return variant, sampling
