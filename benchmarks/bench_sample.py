"""GWR-R's ``sample(64)`` on *your* states: the compiled draws against numpy's, beside a FIFO.

The stream (as for ``bench_stream.py``: a FIFO memory file or a recorded stream) goes into a GWR-R
map and a FIFO of as many rows. Then, on that one map, ``sample(64)`` is timed with the sampler's
compiled draws (``Sampler.draw_edges``, memory/draws.py) and with the numpy calls they replace
(``Sampler._draw_edges_numpy``), alternating round by round so both see the same load, and the
FIFO's ``sample(64)`` beside them. It first checks that both paths give the same batches from the
same generator state.

    python benchmarks/bench_sample.py /work/streams/InvertedPendulum-v5__fifo__0/memory.npz \\
        --activation-threshold 0.96 --steps 50000

Prints each path's median and least time of a batch over the rounds, and the ratios.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from bench_stream import load_stream
from mapreplay import FIFOReplay, GWRReplay


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("path", type=Path)
    p.add_argument("--activation-threshold", type=float, default=0.96)
    p.add_argument("--habituation-threshold", type=float, default=0.8)
    p.add_argument("--steps", type=int, default=50_000, help="transitions to feed")
    p.add_argument("--batches", type=int, default=2000, help="batches a round")
    p.add_argument("--rounds", type=int, default=10)
    args = p.parse_args()
    S, A, S2, R, D = load_stream(args.path)
    n = min(args.steps, len(S))
    m = GWRReplay(S.shape[1], A.shape[1], activation_threshold=args.activation_threshold,
                  habituation_threshold=args.habituation_threshold, seed=0)  # fmt: skip
    f = FIFOReplay(S.shape[1], A.shape[1], capacity=n, seed=0)
    rewards, dones = R.tolist(), D.tolist()
    for i in range(n):
        m.add(S[i], A[i], S2[i], rewards[i], dones[i])
        f.add(S[i], A[i], S2[i], rewards[i], dones[i])
    print(f"{args.path}: {n} transitions, a_T {args.activation_threshold}: {len(m)} nodes")
    smp = m.sampler
    paths = {"compiled": smp.draw_edges, "numpy": smp._draw_edges_numpy}

    def batches(path: str) -> list:
        smp.draw_edges = paths[path]  # type: ignore[method-assign]
        return [m.sample(64) for _ in range(50)]

    state = m.rng.bit_generator.state
    ours = batches("compiled")
    m.rng.bit_generator.state = state
    theirs = batches("numpy")
    pairs = zip(ours, theirs, strict=True)
    same = all(np.array_equal(x, y) for a, b in pairs for x, y in zip(a, b, strict=True))
    print(f"the same batches from the same generator state: {same}")
    times: dict[str, list[float]] = {"numpy": [], "compiled": [], "fifo": []}
    for r in range(args.rounds):
        for name in ("numpy", "compiled", "fifo") if r % 2 else ("compiled", "numpy", "fifo"):
            draw = f.sample if name == "fifo" else m.sample
            if name != "fifo":
                smp.draw_edges = paths[name]  # type: ignore[method-assign]
            t0 = time.perf_counter()
            for _ in range(args.batches):
                draw(64)
            times[name].append((time.perf_counter() - t0) / args.batches * 1e6)
    smp.draw_edges = paths["compiled"]  # type: ignore[method-assign]
    med = {k: float(np.median(v)) for k, v in times.items()}
    for k, v in times.items():
        print(f"  {k:9s} sample(64): median {med[k]:7.1f} µs, least {min(v):7.1f} µs")
    print(f"compiled / numpy {med['compiled'] / med['numpy']:.3f}; GWR-R / FIFO: numpy "
          f"{med['numpy'] / med['fifo']:.2f}, compiled {med['compiled'] / med['fifo']:.2f}")  # fmt: skip
    if not same:
        raise SystemExit("the two paths gave different batches")


if __name__ == "__main__":
    main()
