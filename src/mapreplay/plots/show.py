"""Draw what a memory holds: ``mapreplay show PATH --out FILE.png``.

``PATH`` is a memory file (``.npz``) or a run folder (its ``memory.npz``, else its newest
checkpoint's; a forgetting run's ``memory_at_switch.npz`` is named as a file). The states are
projected to 2-D by PCA (the two directions of largest variance), or onto two named state
coordinates (``dims``, e.g. ``(4, 5)``: Reacher-v5's target x and y).

- A map (GWR-R): its nodes, each sized by its visits, and its temporal edges as thin arrows from
  node to successor, coloured by the edge's reward. A node's visits are the larger of the counts
  on its incoming and on its outgoing edges: each pass of a chain through a node adds one to
  both, except where an episode begins or ends.
- A FIFO or a reservoir: its stored states as points, coloured by their reward.

The image is exactly ``width`` x ``height`` pixels.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mapreplay.memory.coverage import CoverageReplay
from mapreplay.memory.gwr import GWRReplay
from mapreplay.memory.report import load_memory, memory_file
from mapreplay.plots.style import savefig_atomic

WIDTH, HEIGHT, DPI = 800, 600, 100
MAX_EDGES = 20_000  # arrows drawn at most (the most visited); more only hide each other


def project(states: np.ndarray, dims: Sequence[int] | None = None) -> tuple[np.ndarray, list[str]]:
    """``(n, 2)`` coordinates of ``states`` ``(n, d)`` and the two axis labels: the named
    coordinates, or the centred states on their first two principal axes (each axis's sign
    chosen so its largest entry is positive, so the picture does not flip between runs)."""
    x = np.asarray(states, dtype=np.float64)
    n, d = x.shape
    if dims is not None:
        i, j = dims
        return x[:, [i, j]], [f"state[{i}]", f"state[{j}]"]
    xy = np.zeros((n, 2))
    labels = ["PC1", "PC2"]
    if n == 0:
        return xy, labels
    centred = x - x.mean(axis=0)
    var, vecs = np.linalg.eigh(centred.T @ centred / n)  # ascending
    order = np.argsort(var)[::-1][:2]
    total = var.sum()
    for k, col in enumerate(order):
        v = vecs[:, col]
        v = v * np.sign(v[np.argmax(np.abs(v))])
        xy[:, k] = centred @ v
        share = 100 * var[col] / total if total > 0 else 0.0
        labels[k] = f"PC{k + 1} ({share:.0f} % of variance)"
    return xy, labels


def node_visits(src: np.ndarray, dst: np.ndarray, count: np.ndarray, n: int) -> np.ndarray:
    """Per node: the larger of the summed counts of its incoming and of its outgoing edges."""
    incoming = np.bincount(dst, weights=count, minlength=n)[:n]
    outgoing = np.bincount(src, weights=count, minlength=n)[:n]
    return np.maximum(incoming, outgoing)


def temporal_edges(mem: GWRReplay) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every temporal edge of a map: source, target, reward ``T^R``, count ``T^C``."""
    T = mem.temporal
    slots, _ = T.live_slots()
    return T.sources(), T.nbr[slots].astype(np.int64), T.data["reward"][slots], T.data["count"][slots]


def check_dims(dims: Sequence[int] | None, state_dim: int) -> tuple[int, int] | None:
    if dims is None:
        return None
    if len(dims) != 2 or not all(0 <= int(k) < state_dim for k in dims) or dims[0] == dims[1]:
        raise ValueError(
            f"--dims {' '.join(map(str, dims))}: expected two different state coordinates in "
            f"0..{state_dim - 1} (the memory's states have {state_dim})"
        )
    return int(dims[0]), int(dims[1])


def draw(
    path: str | os.PathLike[str],
    out: str | os.PathLike[str],
    dims: Sequence[int] | None = None,
    width: int = WIDTH,
    height: int = HEIGHT,
    max_edges: int = MAX_EDGES,
) -> Path:
    """Draw the memory at ``path`` (a file or a run folder) into the PNG ``out`` (``~`` is the
    home folder), written atomically: ``ValueError`` (one line, naming the file) for an ``out``
    that is a folder or lies under a file, or a memory with nothing to draw; an ``OSError``
    names ``out`` (a read-only folder). Nothing is written then."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out).expanduser()
    if out.suffix.lower() != ".png":
        raise ValueError(f"--out must name a .png file; got {str(out)!r}")
    if out.is_dir():
        raise ValueError(f"--out {str(out)!r} is a folder; name the .png file to write")
    above = next((p for p in out.parents if p.exists()), None)
    if above is not None and not above.is_dir():
        raise ValueError(f"--out {str(out)!r} lies under {str(above)!r}, which is a file, not a folder")
    if width < 100 or height < 100:
        raise ValueError(f"the image must be at least 100 x 100 pixels; got {width} x {height}")
    if max_edges < 0:
        raise ValueError(f"--max-edges must be a non-negative integer; got {max_edges}")
    file = memory_file(path)
    mem = load_memory(file)
    if len(mem) == 0:  # a map always has 2 nodes; rows may be none
        kind = type(mem).__name__
        raise ValueError(f"{str(file)!r} holds an empty {kind} (no transitions): nothing to draw")
    pair = check_dims(dims, mem.state_dim)
    fig = plt.figure(figsize=(width / DPI, height / DPI), dpi=DPI)
    ax = fig.add_subplot()
    try:
        what = _draw_map(fig, ax, mem, pair, max_edges) if isinstance(mem, GWRReplay) else _draw_rows(
            fig, ax, mem, pair)  # fmt: skip
        ax.grid(alpha=0.2)
        widen_flat_axes(ax)
        ax.set_title(f"{file.parent.name}/{file.name}\n{what}", fontsize=9, loc="left")
        out.parent.mkdir(parents=True, exist_ok=True)
        savefig_atomic(fig, out, "png", DPI)  # no tight bounding box: the size stays width x height
    finally:
        plt.close(fig)
    return out


def widen_flat_axes(ax: Any) -> None:
    """Give an axis whose data span is only rounding noise (a task flag of 0 in every state but
    one node's 2e-31) the fixed span matplotlib gives constant data, not a zoom into the noise."""
    box = ax.dataLim
    for (lo, hi), set_lim in (((box.x0, box.x1), ax.set_xlim), ((box.y0, box.y1), ax.set_ylim)):
        scale = max(1.0, abs(lo), abs(hi))
        if hi - lo <= 1e-9 * scale:
            mid = (lo + hi) / 2
            set_lim(mid - 0.05 * scale, mid + 0.05 * scale)


def _draw_map(fig: Any, ax: Any, mem: GWRReplay, pair: tuple[int, int] | None, max_edges: int) -> str:
    n = len(mem)
    xy, labels = project(mem.positions, pair)
    src, dst, reward, count = temporal_edges(mem)
    visits = node_visits(src, dst, count, n)
    moving = np.flatnonzero(src != dst)  # a self-loop has no arrow
    if len(moving) > max_edges:  # the most visited (stable: ties keep their order)
        moving = moving[np.argsort(-count[moving], kind="stable")[:max_edges]]
    if len(moving):
        s, t = src[moving], dst[moving]
        arrows = ax.quiver(xy[s, 0], xy[s, 1], xy[t, 0] - xy[s, 0], xy[t, 1] - xy[s, 1], reward[moving],
                           cmap="coolwarm", angles="xy", scale_units="xy", scale=1, width=0.0015,
                           headwidth=4, headlength=5, alpha=0.75)  # fmt: skip
        fig.colorbar(arrows, ax=ax, label="temporal edge reward")
    size = 2 + 40 * visits / visits.max() if n and visits.max() > 0 else np.full(n, 2.0)
    ax.scatter(xy[:, 0], xy[:, 1], s=size, c="black", alpha=0.5, linewidths=0, zorder=3)
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    return f"GWR-R map: {n:,} nodes (size: visits), {len(src):,} temporal edges ({len(moving):,} drawn)"


def _draw_rows(fig: Any, ax: Any, mem: Any, pair: tuple[int, int] | None) -> str:
    n = len(mem)
    states, rewards = mem.rows.states[:n].astype(np.float32), mem.rows.rewards[:n, 0]
    if isinstance(mem, CoverageReplay):  # each stored state in its node's colour, the nodes on top
        both, labels = project(np.concatenate([states, mem.map.positions]), pair)  # one projection
        xy, centres = both[:n], both[n:]
        ax.set_xlabel(labels[0])
        ax.set_ylabel(labels[1])
        nodes = mem.node_of_rows()
        ax.scatter(xy[:, 0], xy[:, 1], s=5, c=nodes % 20, cmap="tab20", vmin=0, vmax=19, linewidths=0)
        ax.scatter(centres[:, 0], centres[:, 1], s=8, c="black", marker="x", linewidths=0.6, zorder=3)
        return (f"CoverageReplay: {n:,} stored states, coloured by their node (x: the {mem.num_nodes:,} "
                f"nodes; 20 colours, repeated)")  # fmt: skip
    xy, labels = project(states, pair)
    ax.set_xlabel(labels[0])
    ax.set_ylabel(labels[1])
    points = ax.scatter(xy[:, 0], xy[:, 1], s=5, c=rewards, cmap="coolwarm", linewidths=0)
    if n:
        fig.colorbar(points, ax=ax, label="reward")
    return f"{type(mem).__name__}: {n:,} stored states"
