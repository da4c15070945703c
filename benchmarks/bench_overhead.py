"""What GWR-R costs a whole training run: the same DDPG run with FIFO and then with GWR-R, in
one process, one torch thread, and the wall time of each with the ratio GWR-R / FIFO and the
time split (environment, action selection, agent update, memory add, memory sample, evaluation).

The default is the paper's slowest setting: HalfCheetah-v5 at activation_threshold=0.55 (the
paper: GWR-R 6 h 31 min against the baseline's 18 min, 21.7x). Target: ratio <= 1.03 at the
full 100k steps. Shorter runs keep the paper's 15 % of random start steps and its evaluation
every 2,500 steps (6 episodes, 6,000 HalfCheetah steps each time, the same for both memories).

    python benchmarks/bench_overhead.py [--env HalfCheetah-v5] [--activation-threshold 0.55]
                                        [--steps 100000] [--seed 0] [--side-by-side] [--keep]
    mapreplay bench overhead --steps 20000
    python benchmarks/bench_overhead.py --env InvertedPendulum-v5 --activation-threshold 0.98 \
        --steps 300000            # nearly every state becomes a node

The machine may be shared: the two runs are timed one after the other, so read the ratio, and
rerun when another job's load changed in between; or run them at the same time, one process
each, with ``--side-by-side`` (two cores), so that both see the same load. Beside the wall-time
ratio it prints the memory's own share, from the time split: (GWR-R's add + sample seconds -
the FIFO's) / the FIFO's wall time, which another job's load changes far less.
"""

from __future__ import annotations

import argparse
import multiprocessing
import shutil
import signal
import sys
import tempfile
import time
from pathlib import Path

from mapreplay.cli import print_comparison
from mapreplay.memory.warm import compile_kernels
from mapreplay.training.config import TrainConfig
from mapreplay.training.loop import train
from mapreplay.training.rundir import read_summary


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--env", default="HalfCheetah-v5")
    p.add_argument("--activation-threshold", type=float, default=0.55)
    p.add_argument("--steps", type=int, default=100_000, help="environment steps per run")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--progress", action="store_true", help="show each run's progress bar")
    p.add_argument("--keep", action="store_true", help="keep the run folders (printed)")
    p.add_argument(
        "--side-by-side",
        action="store_true",
        help="run both at once, one process each (both see the same load)",
    )
    args = p.parse_args()
    if args.steps < 40:
        p.error("--steps must be at least 40")

    out = Path(tempfile.mkdtemp(prefix="bench_overhead_"))
    common = dict(
        env=args.env,
        seed=args.seed,
        max_timesteps=args.steps,
        start_timesteps=round(0.15 * args.steps),
        eval_freq=2_500,
        activation_threshold=args.activation_threshold,
        runs_dir=str(out),
        progress=args.progress,
    )
    # numba compiles the map's kernels once and caches them: not inside the first timed `add`
    print(f"the map's kernels ready ({compile_kernels():.0f} s)", flush=True)
    cfgs = {memory: TrainConfig(memory=memory, run_name=memory, **common) for memory in ("fifo", "gwr")}
    runs = {}
    if args.side_by_side:
        # a SIGTERM to this process ends the pool's block, which ends both runs: they do not go on alone
        signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(2) as pool:
            done = {m: pool.apply_async(train, (cfg,)) for m, cfg in cfgs.items()}
            runs = {m: r.get() for m, r in done.items()}
        print("both done, side by side", flush=True)
    else:
        for memory, cfg in cfgs.items():
            t0 = time.perf_counter()
            runs[memory] = train(cfg)
            print(f"{memory:4s} done in {time.perf_counter() - t0:7.1f} s", flush=True)

    print(f"\n{common['start_timesteps']} of the steps random; GWR-R a_T {args.activation_threshold}")
    print_comparison(runs["gwr"], runs["fifo"], time_split=True)  # mapreplay compare's table
    f, g = read_summary(runs["fifo"]), read_summary(runs["gwr"])
    print(
        f"\nratio GWR-R / FIFO wall time: {g['wall_s'] / f['wall_s']:.3f} (target <= 1.03 at 100k "
        "steps; paper: 21.7x)"
    )
    split = {"f": f["time_split_s"], "g": g["time_split_s"]}
    mem = {k: v["mem_add_s"] + v["mem_sample_s"] for k, v in split.items()}
    print(
        f"the memory's own share: (GWR-R add + sample {mem['g']:.1f} s - FIFO's {mem['f']:.1f} s) / FIFO "
        f"wall {f['wall_s']:.1f} s = {(mem['g'] - mem['f']) / f['wall_s']:.4f}; GWR-R ended with "
        f"{g['memory_size']:,} nodes"
    )
    if args.keep:
        print(f"run folders: {out}/fifo {out}/gwr")
    else:
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
