"""What a saved memory holds, in words: ``mapreplay inspect PATH``.

``PATH`` is a memory file (``.npz``) or a run folder (its final ``memory.npz``, else the one of
its newest checkpoint). The file's header names its kind; the memory is loaded (an older format
migrated) and described: kind and parameters, sizes, and bytes by part.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from mapreplay.memory.base import MemoryFileError, load_npz_header
from mapreplay.memory.budget import format_bytes
from mapreplay.memory.coverage import CoverageReplay
from mapreplay.memory.fifo import FIFOReplay
from mapreplay.memory.gwr import GWRReplay
from mapreplay.memory.reservoir import ReservoirReplay

KINDS: dict[str, Any] = {k.KIND: k for k in (GWRReplay, FIFOReplay, ReservoirReplay, CoverageReplay)}


def memory_file(path: str | os.PathLike[str]) -> Path:
    """The memory file ``path`` names: itself, or a run folder's final or newest checkpoint's;
    ``FileNotFoundError`` (one line, naming ``path``) for anything else, a name the system
    refuses (over 255 characters, say) included."""
    path = Path(path).expanduser()
    try:
        is_file, is_dir = path.is_file(), path.is_dir()
    except OSError as exc:  # ENAMETOOLONG and the like: is_file() lets them through
        raise FileNotFoundError(f"{str(path)!r} cannot be read ({exc.strerror or exc})") from None
    if is_file:
        return path
    if not is_dir:
        raise FileNotFoundError(f"{str(path)!r} is neither a memory file nor a run folder")
    if (path / "memory.npz").is_file():
        return path / "memory.npz"
    checkpoints = sorted(p for p in path.glob("checkpoint-*") if (p / "memory.npz").is_file())
    if checkpoints:
        return checkpoints[-1] / "memory.npz"
    raise FileNotFoundError(
        f"{str(path)!r} holds no memory.npz (a run folder has one when it finishes or checkpoints)"
    )


def load_memory(path: str | os.PathLike[str]) -> Any:
    """The memory saved at ``path`` (a file or a run folder), whatever its kind."""
    file = memory_file(path)
    kind = load_npz_header(file).get("kind")
    cls = KINDS.get(str(kind))
    if cls is None:
        raise MemoryFileError(f"{str(file)!r} holds a {kind!r}; known kinds: {', '.join(KINDS)}")
    return cls.load(file)


def describe(path: str | os.PathLike[str], held: tuple[int, int] | None = None) -> str:
    """The text ``mapreplay inspect`` prints. ``held``: for a run folder's memory, the bytes its
    run logged for it and the step it logged them at (``metrics.csv``), shown beside the bytes
    the memory takes loaded: a loaded memory holds what its contents need (a map's search
    index is rebuilt when first used, capacities a removal left behind are not kept)."""
    file = memory_file(path)
    version = load_npz_header(file).get("version")
    mem = load_memory(file)
    n = len(mem)
    lines = [
        f"{file} (format version {version})",
        f"kind: {type(mem).__name__} (state_dim {mem.state_dim}, action_dim {mem.action_dim})",
    ]
    if isinstance(mem, GWRReplay):
        lines.append("parameters: " + ", ".join(f"{k}={v}" for k, v in mem.params.items()))
        lines.append(
            f"nodes: {n:,}; temporal edges: {mem.num_edges:,}; neighbourhood edges: "
            f"{mem.neighbours.count:,}; linked transitions: {mem.num_transitions:,}"
        )
        unit = "node"
    else:
        params = {"capacity": mem.capacity, "storage_dtype": mem.storage_dtype}
        params.update(
            {k: getattr(mem, k) for k in ("compact", "sampling", "max_nodes", "seen") if hasattr(mem, k)}
        )
        lines.append("parameters: " + ", ".join(f"{k}={v}" for k, v in params.items()))
        lines.append(f"rows: {n:,}")
        if isinstance(mem, CoverageReplay):
            lines.append(f"map: {mem.num_nodes:,} nodes of at most {mem.max_nodes:,}; {mem.merges:,} merges; "
                         f"insertion threshold a_T now {mem.activation_threshold:.3g}")  # fmt: skip
        unit = "row"
    total = mem.nbytes
    label = "bytes" if held is None else "bytes loaded"
    lines.append(f"{label}: {total:,} ({total / 2**20:.2f} MiB), {total / max(n, 1):.1f} per {unit}")
    if held is not None:
        lines.append(f"bytes the run held: {held[0]:,} ({held[0] / 2**20:.2f} MiB) at step {held[1]:,} "
                     "(its metrics.csv)")  # fmt: skip
    budget = getattr(mem, "capacity_bytes", None)
    if budget is not None:
        lines.append(f"budget: {format_bytes(budget)}; {100 * total / budget:.1f} % in use now, "
                     f"{100 * mem.full_nbytes_now() / budget:.1f} % when full")  # fmt: skip
    for part, b in mem.memory_report().items():
        share = 100 * b / max(total, 1)
        lines.append(f"  {part:<28} {b:>14,}  {share:5.1f} %  {b / max(n, 1):8.1f} per {unit}")
    return "\n".join(lines)
