"""How fast the map is on *your* states: a recorded stream fed into GWR-R, beside a FIFO.

The stream is a FIFO or reservoir memory file (``memory.npz`` of a ``--memory fifo`` run folder,
which holds the run's transitions in order while the buffer has not wrapped) or a recorded stream
(``states, actions, next_states, rewards, terminated``, as ``../shared/data`` and
``tests/memory/data`` hold them). Its transitions go into a GWR-R map in order (``add`` itself
starts an episode where a state is not the previous ``next_state``), twice:

1. **add, GWR-R against the FIFO**: each transition goes to the map and then to a FIFO, each
   ``add`` timed on its own, so both see the same load; every ``--every`` inputs a row: the map's
   nodes and search cells, the mean ``add`` of each and their ratio. With ``--evict-mb N``, N MB
   are written before each ``add`` (of either memory), so each starts with cold caches, as in a
   training loop, where a gradient step runs between two ``add`` calls (the map's search reads
   scattered boxes, keys and nodes, which back to back stay in the caches).
2. **where the time goes**, a second map fed the same transitions (so the same map): the compiled
   calls inside ``add`` timed (the input kernel ``step``; the input checks' kernel), and the Python
   left (an ``add``'s time minus its compiled parts, the timer's own cost taken off); and, every
   ``--sample``-th input that continues its episode once the map has ``--brute-from`` nodes, that
   input's search alone (the very kernel ``add`` runs) and a compiled brute-force pass over the
   nodes' stored values (positions and contexts, every distance, then the two best), the two
   answers checked equal.

    python benchmarks/bench_stream.py /work/streams/InvertedPendulum-v5__fifo__0/memory.npz \\
        --activation-threshold 0.96 [--steps 100000] [--every 10000]
    mapreplay bench stream tests/memory/data/stream_HalfCheetah.npz --activation-threshold 0.55

It runs the version of the map that ``PYTHONPATH`` gives, older ones too (those without the input
kernel: the search is then ``CellIndex.search``, and pass 2 prints no compiled split), so two
versions can be compared side by side on one machine. The machine may be shared: read the
ratios of each row, measured in the same run.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numba
import numpy as np

import mapreplay.memory.checks as checks
from mapreplay import FIFOReplay, GWRReplay
from mapreplay.common.threads import limit_threads
from mapreplay.memory.map.params import GWRParams

try:  # the input kernel (since issue 26)
    import mapreplay.memory.map.inputs as inputs
    from mapreplay.memory.map.step import bmus
except ImportError:
    inputs, bmus = None, None  # type: ignore[assignment]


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


@numba.njit
def brute(T, w, ctx32, ctx16, half, alpha, n):
    """Every node's distance to ``T`` (float64 sums, as the map's), then the two best."""
    K1, d = T.shape
    dist = np.empty(n)
    for j in range(n):
        s = 0.0
        for i in range(d):
            diff = T[0, i] - w[j, i]
            s += diff * diff
        total = alpha[0] * math.sqrt(s)
        for k in range(1, K1):
            s = 0.0
            for i in range(d):
                if half:
                    h = np.int64(ctx16[j, k - 1, i])  # an IEEE float16 given by its bits
                    e, m = (h >> 10) & 0x1F, h & 0x3FF
                    v = m * 2.0**-24 if e == 0 else (1.0 + m / 1024.0) * 2.0 ** (e - 15)
                    v = -v if h & 0x8000 else v
                else:
                    v = np.float64(ctx32[j, k - 1, i])
                diff = T[k, i] - v
                s += diff * diff
            total += alpha[k] * math.sqrt(s)
        dist[j] = total
    b1, b2, d1, d2 = -1, -1, math.inf, math.inf
    for j in range(n):
        x = dist[j]
        if x < d1:
            b1, b2, d1, d2 = j, b1, x, d1
        elif x < d2:
            b2, d2 = j, x
    return b1, b2, d1


class Timed:
    """A module's function replaced by itself timed: ``seconds`` and ``calls`` add up."""

    def __init__(self, module: object, name: str):
        self.module, self.name, self.fn = module, name, getattr(module, name)
        self.seconds, self.calls = 0.0, 0
        fn, clock = self.fn, time.perf_counter

        def timed(*a):
            t = clock()
            out = fn(*a)
            self.seconds += clock() - t
            self.calls += 1
            return out

        setattr(module, name, timed)

    def undo(self) -> None:
        setattr(self.module, self.name, self.fn)


def timer_cost() -> float:
    """Seconds a :class:`Timed` call adds beside its function (taken off the Python left)."""
    import types

    box = types.SimpleNamespace(f=lambda: None)
    t = Timed(box, "f")
    calls = 20_000
    t0 = time.perf_counter()
    for _ in range(calls):
        box.f()
    wrapped = time.perf_counter() - t0
    t.undo()
    t0 = time.perf_counter()
    for _ in range(calls):
        box.f()
    return max(0.0, (wrapped - (time.perf_counter() - t0)) / calls)


def new_map(S: np.ndarray, A: np.ndarray, args: argparse.Namespace) -> GWRReplay:
    return GWRReplay(S.shape[1], A.shape[1], seed=0, activation_threshold=args.activation_threshold,
                     habituation_threshold=args.habituation_threshold,
                     context_dtype=args.context_dtype)  # fmt: skip


def add_vs_fifo(stream: tuple[np.ndarray, ...], n: int, args: argparse.Namespace) -> tuple[float, float]:
    """Pass 1: the map's and the FIFO's ``add`` on each transition, one after the other."""
    S, A, S2, R, D = stream
    m, fifo = new_map(S, A, args), FIFOReplay(S.shape[1], A.shape[1], max(n, 1))
    clock = time.perf_counter
    junk = np.zeros(args.evict_mb * (1 << 20) // 8) if args.evict_mb else None
    cold = f"; {args.evict_mb} MB written before each add" if args.evict_mb else ""
    print(f"\n1. add, GWR-R against the FIFO (µs, mean over each block of {args.every} transitions{cold})")
    print(f"{'inputs':>8} {'nodes':>8} {'cells':>6} {'GWR-R add':>10} {'FIFO add':>9} {'ratio':>6}")
    tg = tf = bg = bf = 0.0
    for i in range(n):
        s, a, s2, r, d = S[i], A[i], S2[i], float(R[i]), float(D[i])
        if junk is not None:  # the caches taken from the map, as a training step would
            np.add(junk, 1.0, out=junk)
        t0 = clock()
        m.add(s, a, s2, r, d)
        bg += clock() - t0
        if junk is not None:
            np.add(junk, 1.0, out=junk)
        t1 = clock()
        fifo.add(s, a, s2, r, d)
        bf += clock() - t1
        if (i + 1) % args.every == 0 or i + 1 == n:
            k = (i % args.every) + 1
            print(f"{i + 1:>8} {len(m):>8} {m.cells.n_cells:>6} {1e6 * bg / k:>10.1f} {1e6 * bf / k:>9.1f} "
                  f"{bg / max(bf, 1e-12):>6.2f}", flush=True)  # fmt: skip
            tg, tf, bg, bf = tg + bg, tf + bf, 0.0, 0.0
    print(f"all {n}: GWR-R add {1e6 * tg / n:.1f} µs, FIFO add {1e6 * tf / n:.1f} µs: "
          f"ratio {tg / max(tf, 1e-12):.2f}; map {len(m)} nodes, {m.nbytes / len(m):.0f} B a node, "
          f"search index {search_index_bytes(m):.1f} B a node")  # fmt: skip
    return tg, tf


def search_index_bytes(m: GWRReplay) -> float:
    """The search's own bytes a node: the cells' and the node tree's (or projections')."""
    return m.cells.used_nbytes(len(m)) / len(m)


def where_time_goes(stream: tuple[np.ndarray, ...], n: int, args: argparse.Namespace) -> None:
    """Pass 2: the compiled parts of ``add``, the Python left, and sampled searches against brute force."""
    S, A, S2, R, D = stream
    m = new_map(S, A, args)
    cost = timer_cost()
    parts = [Timed(checks, "_to_float32_within")]
    if inputs is not None:
        parts.append(Timed(inputs, "step"))
    clock = time.perf_counter
    print(
        f"\n2. where the time goes (µs; searches: every {args.sample}th input from {args.brute_from} nodes)"
    )
    print(f"{'inputs':>8} {'nodes':>8} {'add':>7} {'step':>7} {'checks':>7} {'Python':>7} | "
          f"{'searches':>8} {'search':>7} {'brute':>8} {'ratio':>6}")  # fmt: skip
    blk_add, calls_before = 0.0, [0 for _ in parts]
    secs_before = [0.0 for _ in parts]
    srch, brut, count = 0.0, 0.0, 0
    all_srch = all_brut = 0.0
    all_count = 0
    for i in range(n):
        s, a, s2, r, d = S[i], A[i], S2[i], float(R[i]), float(D[i])
        ch = m._chains.get(0)
        if (i % args.sample == 0 and len(m) >= args.brute_from and ch is not None and ch.last is not None
                and np.array_equal(ch.last, s)):  # fmt: skip
            T = np.concatenate([s2[None], ch.context]).astype(np.float64)
            nodes, alpha = m._nodes(), m.alpha
            if bmus is not None:
                kargs = m._kernel_args()
                t0 = clock()
                got = bmus(T, *nodes, alpha, len(m), False, kargs[3], kargs[4])
            else:
                t0 = clock()
                got = m.cells.search(T, nodes, alpha)
            t1 = clock()
            want = brute(T, *nodes, alpha, len(m))
            t2 = clock()
            if tuple(got[:2]) != tuple(want[:2]):
                raise AssertionError(f"input {i}: the search gave {got[:3]}, brute force {want}")
            srch, brut, count = srch + t1 - t0, brut + t2 - t1, count + 1
        t0 = clock()
        m.add(s, a, s2, r, d)
        blk_add += clock() - t0
        if (i + 1) % args.every == 0 or i + 1 == n:
            k = (i % args.every) + 1
            secs = [p.seconds - b for p, b in zip(parts, secs_before)]
            calls = [p.calls - c for p, c in zip(parts, calls_before)]
            python = blk_add - sum(secs) - cost * sum(calls)
            step_s = secs[1] if len(secs) > 1 else math.nan
            ratio = srch / brut if count else math.nan
            print(f"{i + 1:>8} {len(m):>8} {1e6 * blk_add / k:>7.1f} {1e6 * step_s / k:>7.1f} "
                  f"{1e6 * secs[0] / k:>7.1f} {1e6 * python / k:>7.1f} | {count:>8} "
                  f"{1e6 * srch / max(count, 1):>7.1f} {1e6 * brut / max(count, 1):>8.1f} {ratio:>6.2f}",
                  flush=True)  # fmt: skip
            secs_before, calls_before = [p.seconds for p in parts], [p.calls for p in parts]
            all_srch, all_brut, all_count = all_srch + srch, all_brut + brut, all_count + count
            blk_add, srch, brut, count = 0.0, 0.0, 0.0, 0
    for p in parts:
        p.undo()
    if all_count:
        each = 1e6 * all_srch / all_count
        print(f"searches from {args.brute_from} nodes: {all_count}, search {each:.1f} µs "
              f"against brute force {1e6 * all_brut / all_count:.1f} µs: {all_srch / all_brut:.3f}; "
              "every answer equal")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("path", type=Path, help="a FIFO/reservoir memory .npz or a recorded stream .npz")
    p.add_argument("--activation-threshold", type=float, default=0.55)
    p.add_argument("--habituation-threshold", type=float, default=GWRParams.habituation_threshold,
                   help="h_T (default: the map's, as in bench_overhead.py and mapreplay train)")  # fmt: skip
    p.add_argument("--context-dtype", default="float32", choices=["float32", "float16"])
    p.add_argument("--steps", type=int, default=0, help="transitions to feed (default: all)")
    p.add_argument("--every", type=int, default=10_000, help="print every this many transitions")
    p.add_argument("--sample", type=int, default=16, help="time the search alone on every this-th input")
    p.add_argument("--brute-from", type=int, default=10_000, help="nodes from which searches are timed")
    p.add_argument("--passes", default="12", choices=["1", "2", "12"], help="which passes to run")
    p.add_argument(
        "--evict-mb",
        type=int,
        default=0,
        help="pass 1: MB written before each add: cold caches, as in training (0: off)",
    )
    args = p.parse_args(argv)
    if not args.path.is_file():
        p.error(f"{args.path} is not a file")
    if args.every < 1 or args.steps < 0 or args.sample < 1:
        p.error("--every and --sample must be at least 1 and --steps non-negative")
    if not 0 <= args.evict_mb <= 4096:
        p.error(f"--evict-mb must be 0 (off) to 4096 MB, not {args.evict_mb}")
    limit_threads(1)
    try:
        stream = load_stream(args.path)
    except (ValueError, OSError) as exc:  # not an npz, or not a stream
        p.error(str(exc))
    n = len(stream[0]) if args.steps == 0 else min(args.steps, len(stream[0]))
    print(f"{args.path}: {n} transitions, d={stream[0].shape[1]}, A={stream[1].shape[1]}, "
          f"a_T={args.activation_threshold}, h_T={args.habituation_threshold}, "
          f"contexts {args.context_dtype}")  # fmt: skip
    warm = new_map(stream[0], stream[1], args)  # numba compiles (or loads) the kernels outside the timings
    if hasattr(warm.cells, "tree"):
        warm.cells.tree_from = 64
    for i in range(min(n, 300)):
        warm.add(stream[0][i], stream[1][i], stream[2][i], float(stream[3][i]), float(stream[4][i]))
    T0 = np.zeros((warm.K + 1, warm.state_dim))
    brute(T0, *warm._nodes(), warm.alpha, len(warm))
    if bmus is not None:  # (its own entry, called from here: compiled or loaded now, not timed)
        kargs = warm._kernel_args()
        bmus(T0, *warm._nodes(), warm.alpha, len(warm), False, kargs[3], kargs[4])
    if "1" in args.passes:
        add_vs_fifo(stream, n, args)
    if "2" in args.passes:
        where_time_goes(stream, n, args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
