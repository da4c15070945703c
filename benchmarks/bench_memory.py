"""Speed and size of GWR-R against the FIFO baseline, measured in the same run.

It grows one GWR-R map to N = 1k, 10k, 50k, 100k nodes (d=17, A=6, K=4 by default:
HalfCheetah's shapes) and, at each N, times ``add`` and ``sample(64)`` and reads ``nbytes`` per
node, beside a FIFO holding N rows: the paper's baseline (``compact=False``) and the compact
FIFO that stores each state once. The stream is a random walk (step 0.1 per dimension), so
almost every input becomes a node, as at a high activation threshold; a few states revisit old
ground so that the update path is timed too. It also prints the map's bytes by part and the
unused capacity averaged over the growth (sampled every 500 inputs). It does all this once with
float32 contexts (the default) and once with float16.

    python benchmarks/bench_memory.py [--sizes 1000 10000 50000 100000] [--reps 400]
        [--state-dim 17] [--action-dim 6] [--context-dtype float32 float16]
        [--rows 20000 40000 200000] [--parts map rows]

``--parts rows`` times the row memories instead (d=18, A=6 by default with it: the forgetting
test's shapes): CoverageReplay beside the FIFO and the reservoir of the same capacity, each filled
and then fed as many again (so that every add overwrites a row), on a stream that revisits its
ground as an agent's states do (an Ornstein-Uhlenbeck walk, x <- 0.99 x + 0.1 noise, stationary
std 0.7 per dimension). Targets: CoverageReplay's add <= 60 us at 40k rows, its sample(64) <= 2x
the FIFO's.

Targets on a 2-core machine: add <= 0.5 ms at 50k nodes and <= 1 ms at 100k; sample(64) <= 3x
the FIFO's and flat in N; bytes per node at 100k <= 388 (d=17, A=6) and <= 157 (d=4, A=1);
unused capacity <= 15 % of nbytes on average. Figures are medians; the machine is shared, so
read ratios, not ms.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mapreplay import CoverageReplay, FIFOReplay, GWRReplay, ReservoirReplay
from mapreplay.common.threads import limit_threads
from mapreplay.memory.gwr import CONTEXT_DTYPES


def median_us(fn, reps: int) -> float:
    times = np.empty(reps)
    for i in range(reps):
        t0 = time.perf_counter()
        fn(i)
        times[i] = time.perf_counter() - t0
    return float(np.median(times) * 1e6)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 50_000, 100_000])
    ap.add_argument("--reps", type=int, default=400, help="timed calls per figure")
    ap.add_argument("--state-dim", type=int, default=17, help="d (HalfCheetah: 17, InvertedPendulum: 4)")
    ap.add_argument("--action-dim", type=int, default=6, help="A (HalfCheetah: 6, InvertedPendulum: 1)")
    ap.add_argument(
        "--context-dtype",
        choices=CONTEXT_DTYPES,
        nargs="+",
        default=["float32", "float16"],
        help="one map per dtype, each timed beside the FIFOs (float32: GWRReplay's default)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rows", type=int, nargs="+", default=[20_000, 40_000, 200_000],
                    help="row memories' capacities (--parts rows)")  # fmt: skip
    ap.add_argument("--parts", choices=["map", "rows"], nargs="+", default=["map"])
    args = ap.parse_args(argv)
    limit_threads(1)  # as in training: one BLAS thread (see mapreplay/common/threads.py)
    if "rows" in args.parts:
        bench_rows(
            args.rows, args.reps, 18 if args.state_dim == 17 else args.state_dim, args.action_dim, args.seed
        )
        if "map" not in args.parts:
            return 0
        print()
    # the search kernels are compiled on first use and cached on disk (numba): time that once
    t0 = time.perf_counter()
    probe = GWRReplay(D := args.state_dim, args.action_dim, seed=0)
    probe.add(np.zeros(D), np.zeros(args.action_dim), np.ones(D), 0.0, False)
    probe.sample(1)
    print(
        f"first add and sample (numba compiles the kernels, or loads them from its cache): "
        f"{time.perf_counter() - t0:.2f} s\n"
    )
    for i, dtype in enumerate(args.context_dtype):
        if i:
            print()
        bench(args, dtype)
    return 0


def bench(args: argparse.Namespace, context_dtype: str) -> None:
    D, A = args.state_dim, args.action_dim

    rng = np.random.default_rng(args.seed)
    total = max(args.sizes) + args.reps * (len(args.sizes) + 2) + 10
    walk = np.cumsum(0.1 * rng.standard_normal((total + 1, D)), axis=0).astype(np.float32)
    actions = rng.uniform(-1, 1, (total, A)).astype(np.float32)
    rewards = rng.standard_normal(total).astype(np.float32)

    gwr = GWRReplay(
        D, A, activation_threshold=0.95, habituation_threshold=1.0, context_depth=4,
        context_dtype=context_dtype, seed=0,
    )  # fmt: skip
    fifo = FIFOReplay(D, A, seed=0)
    small = FIFOReplay(D, A, seed=0, compact=True)
    t = 0
    unused: list[float] = []

    def feed(i: int) -> None:
        nonlocal t
        gwr.add(walk[t], actions[t], walk[t + 1], rewards[t], False)
        t += 1

    def feed_fifo(i: int) -> None:
        for mem in (fifo, small):
            j = len(mem) % total
            mem.add(walk[j], actions[j], walk[j + 1], rewards[j], False)

    grow_s = 0.0
    print(
        f"GWR-R vs FIFO, d={D}, A={A}, K=4, a_T=0.95, h_T=1, contexts {gwr.params['context_dtype']}, "
        f"{args.reps} timed calls each"
    )
    header = (
        f"{'nodes':>8} | {'add GWR':>9} {'add FIFO':>9} {'ratio':>6} | {'sample GWR':>10} "
        f"{'sample FIFO':>11} {'ratio':>6} | {'B/node GWR':>10} {'B/row FIFO':>10} {'ratio':>6} "
        f"| {'B/row compact FIFO':>18} {'ratio':>6} | {'grow s':>7}"
    )
    print(header)
    print("-" * len(header))
    for n in sorted(args.sizes):
        t_grow = time.perf_counter()
        while len(gwr) < n:
            feed(0)
            if t % 500 == 0:
                unused.append(gwr.memory_report()["unused capacity"] / gwr.nbytes)
        grow_s += time.perf_counter() - t_grow
        while len(fifo) < len(gwr):
            feed_fifo(0)
        add_g = median_us(feed, args.reps)
        add_f = median_us(feed_fifo, args.reps) / 2  # feed_fifo feeds both FIFOs
        samp_g = median_us(lambda i: gwr.sample(64), args.reps)
        samp_f = median_us(lambda i: fifo.sample(64), args.reps)
        bg, bf, bc = gwr.nbytes / len(gwr), fifo.nbytes / len(fifo), small.nbytes / len(small)
        print(
            f"{len(gwr):>8} | {add_g:>7.1f}us {add_f:>7.1f}us {add_g / add_f:>6.1f} | "
            f"{samp_g:>8.1f}us {samp_f:>9.1f}us {samp_g / samp_f:>6.2f} | "
            f"{bg:>10.0f} {bf:>10.0f} {bg / bf:>6.2f} | {bc:>18.0f} {bg / bc:>6.2f} | {grow_s:>7.1f}",
            flush=True,
        )
    n = len(gwr)
    print(
        f"\nfinal map: {gwr!r}; {gwr.nbytes / 2**20:.2f} MiB against FIFO {fifo.nbytes / 2**20:.2f} MiB "
        f"(compact FIFO {small.nbytes / 2**20:.2f} MiB) for {len(fifo)} rows"
    )
    print("bytes by part, per node:")
    for part, b in gwr.memory_report().items():
        print(f"  {part:<28} {b / n:>8.1f} B  {100 * b / gwr.nbytes:>5.1f} %")
    print(
        f"unused capacity over the growth: mean {100 * np.mean(unused):.1f} %, "
        f"max {100 * np.max(unused):.1f} % of nbytes ({len(unused)} samples)"
    )


def bench_rows(sizes: list[int], reps: int, D: int, A: int, seed: int) -> None:
    """add and sample(64) of CoverageReplay beside the FIFO and the reservoir, full, same stream."""
    rng = np.random.default_rng(seed)
    total = 2 * max(sizes) + reps + 10
    walk = np.empty((total + 1, D), np.float32)
    x = np.zeros(D)
    for i in range(total + 1):  # an Ornstein-Uhlenbeck walk: it comes back to where it was
        x = 0.99 * x + 0.1 * rng.standard_normal(D)
        walk[i] = x
    actions = rng.uniform(-1, 1, (total, A)).astype(np.float32)
    print(
        f"row memories, d={D}, A={A}, float32 rows; each filled, then fed as many again; {reps} timed calls"
    )
    header = (
        f"{'rows':>8} | {'add cov':>8} {'add FIFO':>8} {'add res':>8} {'ratio':>6} | "
        f"{'sample cov':>10} {'FIFO':>7} {'res':>7} {'ratio':>6} | {'nodes':>6} {'merges':>7} | {'fill s':>7}"
    )
    print(header)
    print("-" * len(header))
    for n in sizes:
        mems = {"cov": CoverageReplay(D, A, capacity=n, seed=0), "fifo": FIFOReplay(D, A, capacity=n, seed=0),
                "res": ReservoirReplay(D, A, capacity=n, seed=0)}  # fmt: skip
        t0 = time.perf_counter()
        for t in range(2 * n):
            mems["cov"].add(walk[t], actions[t], walk[t + 1], 0.0, False)
        fill = time.perf_counter() - t0
        for key in ("fifo", "res"):
            for t in range(2 * n):
                mems[key].add(walk[t], actions[t], walk[t + 1], 0.0, False)
        adds, samples = {}, {}
        for key, mem in mems.items():

            def feed(i: int, mem: object = mem, start: int = 2 * n) -> None:
                t = start + i
                mem.add(walk[t], actions[t], walk[t + 1], 0.0, False)  # type: ignore[attr-defined]

            adds[key] = median_us(feed, reps)
            samples[key] = median_us(lambda i, mem=mem: mem.sample(64), reps)
        cov = mems["cov"]
        print(f"{n:>8} | {adds['cov']:>6.1f}us {adds['fifo']:>6.1f}us {adds['res']:>6.1f}us "
              f"{adds['cov'] / adds['fifo']:>6.1f} | {samples['cov']:>8.1f}us {samples['fifo']:>5.1f}us "
              f"{samples['res']:>5.1f}us {samples['cov'] / samples['fifo']:>6.2f} | {cov.num_nodes:>6} "
              f"{cov.merges:>7} | {fill:>7.1f}", flush=True)  # fmt: skip


if __name__ == "__main__":
    raise SystemExit(main())
