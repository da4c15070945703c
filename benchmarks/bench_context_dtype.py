"""float16 against float32 contexts on recorded streams: does halving the contexts change the map?

For each environment's recorded stream (5,000 transitions under a uniform random policy:
``env.reset(seed=0)``, ``env.action_space.seed(0)``, reset on terminated or truncated) and every
a_T and h_T of the paper's grids, it grows one map with float32 and one with float16 contexts
from the same stream and seed and prints their node and temporal-edge counts and the relative
difference. InvertedPendulum's stream is the one in ``shared/data`` when it is there (the
project's recorded stream); every other stream is recorded here, the same way.

    python benchmarks/bench_context_dtype.py [--envs InvertedPendulum-v5 HalfCheetah-v5] [--steps 5000]

The float16 default needs every node count within 1 % of float32's (docs/algorithm.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mapreplay import GWRReplay
from mapreplay.common.threads import limit_threads

# the paper's grids (Section 5.2, Table 1): a_T at h_T = 1, then h_T at a_T = 1
A_T = {
    "InvertedPendulum-v5": (0.98, 0.96, 0.92, 0.88),
    "Reacher-v5": (0.91, 0.83, 0.68, 0.55),
    "HalfCheetah-v5": (0.55, 0.29, 0.15, 0.07),
    "Walker2d-v5": (0.55, 0.29, 0.15, 0.07),
}
H_T = (0.9, 0.65, 0.45, 0.3)
SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "stream_InvertedPendulum.npz"


def record(env_id: str, steps: int) -> dict[str, np.ndarray]:
    if env_id == "InvertedPendulum-v5" and SHARED.is_file() and steps <= 5000:
        with np.load(SHARED) as f:
            keys = ("states", "actions", "next_states", "rewards", "terminated")
            return {k: f[k][:steps].astype(np.float32) for k in keys}
    import gymnasium as gym

    env = gym.make(env_id)
    env.action_space.seed(0)
    s, _ = env.reset(seed=0)
    out: dict[str, list] = {k: [] for k in ("states", "actions", "next_states", "rewards", "terminated")}
    for _ in range(steps):
        a = env.action_space.sample()
        s2, r, term, trunc, _ = env.step(a)
        for k, v in zip(out, (s, a, s2, r, term)):
            out[k].append(v)
        s = env.reset()[0] if term or trunc else s2
    return {k: np.asarray(v, np.float32) for k, v in out.items()}


def grow(stream: dict[str, np.ndarray], dtype: str, a_t: float, h_t: float) -> GWRReplay:
    d, a = stream["states"].shape[1], stream["actions"].shape[1]
    mem = GWRReplay(d, a, activation_threshold=a_t, habituation_threshold=h_t, context_dtype=dtype, seed=0)
    for s, act, s2, r, term in zip(
        *(stream[k] for k in ("states", "actions", "next_states", "rewards", "terminated"))
    ):
        mem.add(s, act, s2, float(r), float(term))
    return mem


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--envs", nargs="+", default=["InvertedPendulum-v5", "HalfCheetah-v5"])
    ap.add_argument("--steps", type=int, default=5000)
    args = ap.parse_args(argv)
    limit_threads(1)
    worst = 0.0
    print(
        f"{'env':<20} {'setting':<10} {'nodes f32':>9} {'nodes f16':>9} {'diff':>7} | "
        f"{'edges f32':>9} {'edges f16':>9}"
    )
    for env_id in args.envs:
        stream = record(env_id, args.steps)
        grid = [(a, 1.0) for a in A_T[env_id]] + [(1.0, h) for h in H_T]
        for a_t, h_t in grid:
            m32, m16 = grow(stream, "float32", a_t, h_t), grow(stream, "float16", a_t, h_t)
            diff = (len(m16) - len(m32)) / len(m32)
            worst = max(worst, abs(diff))
            name = f"a_T {a_t}" if h_t == 1.0 else f"h_T {h_t}"
            print(
                f"{env_id:<20} {name:<10} {len(m32):>9} {len(m16):>9} {100 * diff:>+6.2f}% | "
                f"{m32.num_edges:>9} {m16.num_edges:>9}",
                flush=True,
            )
    print(f"\nlargest node-count difference: {100 * worst:.2f} % (the float16 default needs <= 1 %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
