"""How fast the map is on *your* states: a recorded stream fed into GWR-R, beside a FIFO.

The stream is a FIFO or reservoir memory file (``memory.npz`` of a ``--memory fifo`` run folder,
which holds the run's transitions in order while the buffer has not wrapped) or the recorded
stream of ``../shared/data`` (``states, actions, next_states, rewards, terminated``). Its
transitions go into a GWR-R map in order (``add`` itself starts an episode where a state is not
the previous ``next_state``), and every ``--every`` inputs it prints the map's nodes and search cells, the
mean time of an ``add`` and of the BMU searches in it (an episode's first state is a search
too), and the share of searches that took the projection bound (docs/algorithm.md), then the
FIFO's ``add`` on the same transitions.

    python benchmarks/bench_stream.py runs/HalfCheetah-v5__fifo__0__<time>/memory.npz \\
        --activation-threshold 0.55 [--steps 100000] [--every 10000]
    mapreplay bench stream ../shared/data/stream_InvertedPendulum.npz --activation-threshold 0.96

The machine may be shared: read the GWR-R / FIFO ratio, and compare two versions of the code by
running them at the same time.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from mapreplay import FIFOReplay, GWRReplay
from mapreplay.common.threads import limit_threads
from mapreplay.memory.map.params import GWRParams


def load_stream(path: Path) -> tuple[np.ndarray, ...]:
    """(states, actions, next_states, rewards, dones) from a FIFO/reservoir file or a recorded stream."""
    with np.load(path, allow_pickle=False) as z:
        keys = set(z.files)
        if {"states", "actions", "next_states", "rewards"} <= keys:
            done = z["dones"] if "dones" in keys else z["terminated"]
            arrays = (z["states"], z["actions"], z["next_states"], z["rewards"], done)
        else:
            raise ValueError(f"{path}: expected the arrays states, actions, next_states, rewards and "
                             f"dones (or terminated); it has {sorted(keys)}")  # fmt: skip
    s, a, s2, r, d = (np.asarray(x, np.float32) for x in arrays)
    return s.reshape(len(s), -1), a.reshape(len(a), -1), s2.reshape(len(s2), -1), r.reshape(-1), d.reshape(-1)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("path", type=Path, help="a FIFO/reservoir memory .npz or a recorded stream .npz")
    p.add_argument("--activation-threshold", type=float, default=0.55)
    p.add_argument(
        "--habituation-threshold",
        type=float,
        default=GWRParams.habituation_threshold,
        help="h_T (default: the map's, as in bench_overhead.py and mapreplay train)",
    )
    p.add_argument("--steps", type=int, default=0, help="transitions to feed (default: all)")
    p.add_argument("--every", type=int, default=10_000, help="print every this many transitions")
    args = p.parse_args(argv)
    if not args.path.is_file():
        p.error(f"{args.path} is not a file")
    if args.every < 1 or args.steps < 0:
        p.error("--every must be at least 1 and --steps non-negative")
    limit_threads(1)
    try:
        S, A, S2, R, D = load_stream(args.path)
    except (ValueError, OSError) as exc:  # not an npz, or not a stream
        p.error(str(exc))
    n = len(S) if args.steps == 0 else min(args.steps, len(S))
    m = GWRReplay(S.shape[1], A.shape[1], seed=0, activation_threshold=args.activation_threshold,
                  habituation_threshold=args.habituation_threshold)  # fmt: skip
    searched, searches = [0.0], [0]
    search = m.cells.search

    def timed_search(*a):  # the BMU search's own time, inside add
        t = time.perf_counter()
        out = search(*a)
        searched[0] += time.perf_counter() - t
        searches[0] += 1
        return out

    m.cells.search = timed_search  # type: ignore[method-assign]
    print(f"{args.path}: {n} transitions, d={S.shape[1]}, A={A.shape[1]}, "
          f"a_T={args.activation_threshold}, h_T={args.habituation_threshold}")  # fmt: skip
    print(f"{'inputs':>8} {'nodes':>8} {'cells':>6} {'add µs':>8} {'search µs':>10} {'projection':>10}")
    t0 = last = time.perf_counter()
    s0, f0, c0 = 0.0, 0, 0
    for i in range(n):
        m.add(S[i], A[i], S2[i], float(R[i]), float(D[i]))
        if (i + 1) % args.every == 0 or i + 1 == n:
            now, k = time.perf_counter(), (i % args.every) + 1
            f, c = m.cells.fallbacks, searches[0]
            print(f"{i + 1:>8} {len(m):>8} {m.cells.n_cells:>6} {1e6 * (now - last) / k:>8.1f} "
                  f"{1e6 * (searched[0] - s0) / k:>10.1f} {(f - f0) / max(c - c0, 1):>10.0%}")  # fmt: skip
            last, s0, f0, c0 = now, searched[0], f, c
    gwr_s = time.perf_counter() - t0
    fifo = FIFOReplay(S.shape[1], A.shape[1], max(n, 1))
    t = time.perf_counter()
    for i in range(n):
        fifo.add(S[i], A[i], S2[i], float(R[i]), float(D[i]))
    fifo_s = time.perf_counter() - t
    each = 1e6 * gwr_s / max(n, 1)
    print(f"GWR-R add {gwr_s:.1f} s in all ({each:.0f} µs each; search {searched[0]:.1f} s), "
          f"FIFO {fifo_s:.2f} s ({1e6 * fifo_s / max(n, 1):.1f} µs): ratio {gwr_s / max(fifo_s, 1e-9):.0f}x; "
          f"final map {len(m)} nodes, {m.nbytes / 2**20:.1f} MiB")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
