"""What float16 rows do to the values a task records: each stream's states and actions rounded
to float16 (as ``storage_dtype="float16"`` stores them) and back, against the float32 values.

    python benchmarks/float16_rounding.py /work/streams/*__fifo__0/memory.npz

Prints per stream and field: rows, the largest magnitude (float16 holds up to 65,504), the largest
and the mean absolute error, and the largest relative error (of non-zero values; float16 keeps
11 significant bits, 2**-11 ≈ 0.00049 relative, coarser below 6.1e-5 where it is subnormal).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from mapreplay import FIFOReplay


def rounding(x: np.ndarray) -> tuple[float, float, float, float]:
    """(max |x|, max abs error, mean abs error, max relative error of non-zero values)."""
    x = x.astype(np.float32)
    err = np.abs(x.astype(np.float16).astype(np.float32) - x)
    nz = x != 0
    rel = float((err[nz] / np.abs(x[nz])).max()) if nz.any() else 0.0
    return float(np.abs(x).max()), float(err.max()), float(err.mean()), rel


def main(paths: list[str]) -> int:
    head = ("stream", "field", "rows", "max |x|", "max err", "mean err", "max rel")
    print(f"{head[0]:<30} {head[1]:<8} " + " ".join(f"{h:>9}" for h in head[2:]))
    for p in paths:
        mem = FIFOReplay.load(p)
        n = len(mem)
        for name, x in (("states", mem.states[:n]), ("actions", mem.actions[:n])):
            big, worst, mean, rel = rounding(x)
            cells = " ".join(f"{v:>9.3g}" for v in (big, worst, mean, rel))
            print(f"{Path(p).parent.name:<30} {name:<8} {n:>9} {cells}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
