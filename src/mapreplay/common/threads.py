"""One thread per run for every numeric library a run uses.

Two runs side by side on a 2-core machine beat one 2-thread run, and a multi-threaded BLAS call
collapses when the other core is busy: numpy's OpenBLAS, left to itself, spreads the GWR-R
pre-filter's matrix-vector product over every core and then waits for the busiest one.
"""

from __future__ import annotations


def limit_threads(n: int = 1) -> None:
    """Run torch (if imported) and numpy's BLAS with ``n`` threads each, for this process."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=n, user_api="blas")
    try:
        import torch
    except ImportError:  # the core memory needs only numpy
        return
    torch.set_num_threads(n)
